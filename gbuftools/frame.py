"""Frame and FrameMeta: one decoded frame of canonical channels, checked on construction."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from gbuftools._typing import AnyArray, BoolArray
from gbuftools.channels import CHANNELS, get_channel
from gbuftools.errors import ChannelMissingError


@dataclass(frozen=True, slots=True)
class FrameMeta:
    """Where a frame came from and how it was decoded.

    ``sources`` maps each render-target name to the file it was read from;
    ``profile_digest`` changes whenever the profile's content or options change.
    ``names`` maps an id channel (``object_id``) to its names → ids, from the
    file's Cryptomatte manifest; ``unnamed`` says why an id channel that should
    have names has none. ``absent`` says, per channel the profile decodes, why
    this frame lacks it (a pass or AOV the file does not hold).
    """

    frame_id: str
    profile_id: str
    profile_digest: str
    engine: str
    world_axes: str
    depth_units: str
    size: tuple[int, int]
    sources: Mapping[str, str] = field(default_factory=dict)
    camera: Mapping[str, float] = field(default_factory=dict)
    options: Mapping[str, str] = field(default_factory=dict)
    approximate: tuple[str, ...] = ()
    names: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    unnamed: Mapping[str, str] = field(default_factory=dict)
    absent: Mapping[str, str] = field(default_factory=dict)
    # Files besides the targets that decoding read (Cryptomatte sidecar manifests): inputs too.
    side_files: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "frame": self.frame_id,
            "profile": {"id": self.profile_id, "digest": self.profile_digest,
                        "options": dict(self.options)},
            "engine": self.engine,
            "world_axes": self.world_axes,
            "depth_units": self.depth_units,
            "size": {"height": self.size[0], "width": self.size[1]},
            "sources": dict(self.sources),
            "camera": dict(self.camera),
            "approximate_channels": list(self.approximate),
            "named_ids": {ch: len(m) for ch, m in self.names.items()},
            "absent_channels": dict(self.absent),
        }


@dataclass(frozen=True, slots=True)
class Coded:
    """A scalar channel held as its stored codes and the value of every code.

    ``table[codes]`` is the channel, exactly as the decoder computes it; keeping
    the codes lets classification test boxes through per-code tables without
    ever making the float array. ``gather`` computes ``table[codes]`` (decode
    passes its parallel kernel).

    ``flags`` marks, per code, values decoding must not accept (bit 0: the chain
    refuses the code, anywhere; bit 1: the value leaves the channel's range, on
    valid pixels); None when no code is marked. Whoever reads the codes checks
    them: ``Frame.channels`` when it makes the array, the table kernel in the same
    pass as the boxes. ``check(codes, flags, valid)`` counts marked pixels per bit
    (``valid`` None: bit 1 anywhere too),
    and ``fail(valid)`` decodes them by the array path, which raises its error if it
    has one (the marks are a superset: a NaN on a pixel that is not valid is allowed).
    """

    codes: AnyArray
    table: AnyArray
    gather: Callable[[AnyArray, AnyArray], AnyArray]
    dtype: np.dtype
    flags: AnyArray | None = None
    check: Callable[[AnyArray, AnyArray, AnyArray | None], tuple[int, int]] | None = None
    fail: Callable[[AnyArray], None] | None = None

    def verify(self, valid: AnyArray | Callable[[], AnyArray]) -> None:
        """Raise the decoding error, if there is one, when a marked code occurs (bit 0
        anywhere, bit 1 where valid). ``valid`` may be the function that gives it: a frame's
        validity may not be computed yet, and it is then computed only when a code carries a
        mark somewhere (a bit-1 mark counted anywhere is a superset of the valid ones)."""
        if self.flags is None or self.check is None or self.fail is None:
            return
        if callable(valid):
            if self.check(self.codes, self.flags, None) == (0, 0):
                return
            valid = valid()
        refused, breaking = self.check(self.codes, self.flags, valid)
        if refused or breaking:
            self.fail(valid)


class _Channels(Mapping[str, AnyArray]):
    """A frame's channels: decoded arrays, and coded or deferred ones made into arrays on
    first access."""

    __slots__ = ("_arrays", "_coded", "_deferred", "_frame_id", "_size", "_valid")

    def __init__(self, arrays: dict[str, AnyArray], coded: dict[str, Coded],
                 deferred: dict[str, Callable[[], AnyArray]], valid: Callable[[], AnyArray], size: tuple[int, int],
                 frame_id: str) -> None:
        self._arrays = arrays
        self._coded = coded
        self._deferred = deferred
        self._valid = valid
        self._size = size
        self._frame_id = frame_id

    def __getitem__(self, name: str) -> AnyArray:
        arr = self._arrays.get(name)
        if arr is not None:
            return arr
        if name in self._deferred:
            # A deferred channel defines validity, and its range check runs with the mask: the
            # mask first, so that reading the channel raises what decode would have.
            self._valid()
            arr = _frozen(name, self._deferred[name](), self._size, self._frame_id)
        else:
            c = self._coded[name]
            c.verify(self._valid)
            arr = np.ascontiguousarray(c.gather(c.table, c.codes).astype(c.dtype, copy=False))
            arr.flags.writeable = False
        self._arrays[name] = arr
        return arr

    def __iter__(self) -> Iterator[str]:
        yield from self._arrays
        yield from (n for n in (*self._coded, *self._deferred) if n not in self._arrays)

    def __len__(self) -> int:
        return len(self._arrays.keys() | self._coded.keys() | self._deferred.keys())

    def __contains__(self, name: object) -> bool:
        return name in self._arrays or name in self._coded or name in self._deferred

    def __repr__(self) -> str:
        return f"<channels {', '.join(self)}>"


# Codes each code type holds; np.iinfo would build its answer on every frame's every channel.
_CODES = {np.dtype(np.uint8): 256, np.dtype(np.uint16): 65536}


def _frozen(name: str, arr: AnyArray, size: tuple[int, int], frame_id: str) -> AnyArray:
    """A read-only view of a channel's array, checked against its canonical dtype and shape:
    the frame cannot be changed through its own arrays, and the caller's array keeps its flags."""
    spec = get_channel(name)
    expected = (*size, *spec.shape_suffix)
    if arr.shape != expected or arr.dtype != spec.dtype:
        raise ValueError(f"frame {frame_id}: channel {name!r} must be {spec.dtype} of shape "
                         f"{expected}, found {arr.dtype} of shape {arr.shape}")
    view = np.ascontiguousarray(arr).view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True, slots=True)
class ValidTests:
    """A frame's validity not computed yet: the tests that define it, in a form a pass over
    the frame can run itself (the table kernel, which then never reads a mask), and
    ``compute``, which makes the mask the way decode does and raises decode's errors.

    ``coded`` holds, per coded channel that defines validity, its codes and a table with an
    entry per code: bit 0 set where the code keeps a pixel valid, bit 1 where the code is
    marked (the channel's exact check must run if it occurs). ``plane`` is the stored float
    plane of the one channel tested by interval, ``(x, lo, hi, fine_lo, fine_hi)``: a pixel
    stays valid where ``lo < x < hi``, and where ``x`` lies outside ``[fine_lo, fine_hi]``
    (NaN included) the channel's exact checks must run. Inside those bounds the decoder has
    shown that nothing it checks can fail, so a pass that finds no marked code and no value
    outside them has the mask ``compute`` would make without any error."""

    coded: tuple[tuple[AnyArray, AnyArray], ...]
    plane: tuple[AnyArray, float, float, float, float] | None
    compute: Callable[[], BoolArray]


class Frame:
    """One frame of canonical channels.

    Every array is C-contiguous, read-only, of the channel's canonical dtype and
    of shape ``(H, W)`` or ``(H, W, k)``. ``valid`` is True where a pixel holds
    geometry with material data; classification leaves the other pixels unlabelled.
    It may be given as :class:`ValidTests`, computed on first access: the table
    kernel can then run the tests in its own pass (``pending_valid``). A frame is
    immutable.

    ``coded`` holds channels kept as codes; ``deferred`` channels decoded on first
    access, by a function the decoder checked already (a channel that only defines
    validity, whose test and range check ran on its stored values).
    """

    __slots__ = ("_validity", "channels", "coded", "deferred", "id", "meta")

    id: str
    channels: Mapping[str, AnyArray]
    meta: FrameMeta
    coded: Mapping[str, Coded]
    deferred: Mapping[str, Callable[[], AnyArray]]

    def __init__(self, id: str, channels: Mapping[str, AnyArray], valid: BoolArray | ValidTests,
                 meta: FrameMeta, coded: Mapping[str, Coded] | None = None,
                 deferred: Mapping[str, Callable[[], AnyArray]] | None = None) -> None:
        coded = dict(coded or {})
        deferred = dict(deferred or {})
        h, w = meta.size
        frozen: dict[str, AnyArray] = {}
        for name, c in coded.items():
            spec = get_channel(name)
            if name in channels or spec.components != 1 or c.dtype != spec.dtype:
                raise ValueError(f"frame {id}: coded channel {name!r} must be a scalar {spec.dtype} "
                                 "channel given once")
            n_codes = _CODES.get(c.codes.dtype)
            if c.codes.shape != (h, w) or n_codes is None:
                raise ValueError(f"frame {id}: codes of {name!r} must be uint8/uint16 of shape "
                                 f"{(h, w)}, found {c.codes.dtype} of shape {c.codes.shape}")
            if c.table.ndim != 1 or c.table.shape[0] < n_codes:
                raise ValueError(f"frame {id}: the code table of {name!r} must list every "
                                 f"{c.codes.dtype} code, found shape {c.table.shape}")
        for name in deferred:
            get_channel(name)
            if name in channels or name in coded:
                raise ValueError(f"frame {id}: deferred channel {name!r} must be given once")
        for name, arr in channels.items():
            frozen[name] = _frozen(name, arr, (h, w), id)
        validity = _Validity(valid, (h, w), id)
        set_ = object.__setattr__
        set_(self, "id", id)
        set_(self, "meta", meta)
        set_(self, "_validity", validity)
        set_(self, "channels", _Channels(frozen, coded, deferred, validity.mask, (h, w), id))
        set_(self, "coded", MappingProxyType(coded))
        set_(self, "deferred", MappingProxyType(deferred))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"Frame is immutable: cannot set {name!r}")

    # Immutable, so a copy is the frame itself (as for a tuple); the default copy would set
    # its slots one by one, which __setattr__ refuses.
    def __copy__(self) -> Frame:
        return self

    def __deepcopy__(self, memo: dict[int, object]) -> Frame:
        return self

    @property
    def valid(self) -> BoolArray:
        """Pixels with material data (read-only bool (H, W)); computed on first access when
        the frame was given its tests, raising the decoder's error for a bad value there."""
        return self._validity.mask()

    @property
    def pending_valid(self) -> ValidTests | None:
        """The tests that define ``valid`` while it has not been computed, else None."""
        return self._validity.pending()

    @property
    def size(self) -> tuple[int, int]:
        return self.meta.size

    def require(self, *names: str) -> None:
        """Raise ``ChannelMissingError`` unless every named channel is present."""
        missing = [n for n in names if n not in self.channels]
        if missing:
            why = "".join(f"; {n}: {self.meta.absent[n]}" for n in missing if n in self.meta.absent)
            raise ChannelMissingError(
                f"frame {self.id}: channel(s) {', '.join(missing)} not decoded by profile "
                f"{self.meta.profile_id}{why}; present: {', '.join(self.channels) or 'none'}"
            )

    def __getitem__(self, name: str) -> AnyArray:
        self.require(name)
        return self.channels[name]

    def __contains__(self, name: object) -> bool:
        return name in self.channels

    def __repr__(self) -> str:
        return f"<Frame {self.id} {self.meta.size[0]}x{self.meta.size[1]}: {', '.join(self.channels)}>"


class _Validity:
    """A frame's mask, or its tests until the mask is first asked for. The frame and its
    channels share it; it holds neither, so that a frame is freed by reference counting
    alone (a cycle would keep every frame's arrays until the garbage collector ran)."""

    __slots__ = ("_frame_id", "_mask", "_size", "_tests")

    def __init__(self, valid: BoolArray | ValidTests, size: tuple[int, int], frame_id: str) -> None:
        self._size = size
        self._frame_id = frame_id
        self._tests = valid if isinstance(valid, ValidTests) else None
        self._mask = None if self._tests is not None else _checked_mask(valid, size, frame_id)

    def mask(self) -> BoolArray:
        valid = self._mask
        if valid is None:
            tests = self._tests
            if tests is None:
                # Another thread computed it between the two reads (it sets the mask first).
                return self.mask()
            # Two threads may both compute it; they make the same mask.
            valid = _checked_mask(tests.compute(), self._size, self._frame_id)
            self._mask = valid
            # The tests hold the frame's stored arrays; the mask is all that is needed now.
            self._tests = None
        return valid

    def pending(self) -> ValidTests | None:
        return self._tests


def _checked_mask(valid: Any, size: tuple[int, int], frame_id: str) -> BoolArray:
    """A read-only view of a validity mask, checked against the frame's size."""
    if not isinstance(valid, np.ndarray) or valid.shape != size or valid.dtype != np.bool_:
        raise ValueError(f"frame {frame_id}: valid must be bool of shape {size}, found "
                         f"{getattr(valid, 'dtype', type(valid).__name__)} of shape {getattr(valid, 'shape', None)}")
    view = np.ascontiguousarray(valid).view()
    view.flags.writeable = False
    return view


__all__ = ["CHANNELS", "Coded", "Frame", "FrameMeta", "ValidTests"]
