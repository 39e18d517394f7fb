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
    pass as the boxes. ``check(codes, flags, valid)`` counts marked pixels per bit,
    and ``fail(valid)`` decodes them by the array path, which raises its error if it
    has one (the marks are a superset: a NaN on a pixel that is not valid is allowed).
    """

    codes: AnyArray
    table: AnyArray
    gather: Callable[[AnyArray, AnyArray], AnyArray]
    dtype: np.dtype
    flags: AnyArray | None = None
    check: Callable[[AnyArray, AnyArray, AnyArray], tuple[int, int]] | None = None
    fail: Callable[[AnyArray], None] | None = None

    def verify(self, valid: AnyArray) -> None:
        """Raise the decoding error, if there is one, when a marked code occurs (bit 0
        anywhere, bit 1 where valid)."""
        if self.flags is None or self.check is None or self.fail is None:
            return
        refused, breaking = self.check(self.codes, self.flags, valid)
        if refused or breaking:
            self.fail(valid)


class _Channels(Mapping[str, AnyArray]):
    """A frame's channels: decoded arrays, and coded or deferred ones made into arrays on
    first access."""

    __slots__ = ("_arrays", "_coded", "_deferred", "_frame_id", "_size", "_valid")

    def __init__(self, arrays: dict[str, AnyArray], coded: dict[str, Coded],
                 deferred: dict[str, Callable[[], AnyArray]], valid: AnyArray, size: tuple[int, int],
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
class Frame:
    """One frame of canonical channels.

    Every array is C-contiguous, read-only, of the channel's canonical dtype and
    of shape ``(H, W)`` or ``(H, W, k)``. ``valid`` is True where a pixel holds
    geometry with material data; classification leaves the other pixels unlabelled.
    """

    id: str
    channels: Mapping[str, AnyArray]
    valid: BoolArray
    meta: FrameMeta
    coded: Mapping[str, Coded] = field(default_factory=dict)
    # Channels decoded on first access, by a function the decoder checked already (a channel
    # that only defines validity, whose test and range check ran on its stored values).
    deferred: Mapping[str, Callable[[], AnyArray]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        h, w = self.meta.size
        frozen: dict[str, AnyArray] = {}
        for name, c in self.coded.items():
            spec = get_channel(name)
            if name in self.channels or spec.components != 1 or c.dtype != spec.dtype:
                raise ValueError(f"frame {self.id}: coded channel {name!r} must be a scalar {spec.dtype} "
                                 "channel given once")
            n_codes = _CODES.get(c.codes.dtype)
            if c.codes.shape != (h, w) or n_codes is None:
                raise ValueError(f"frame {self.id}: codes of {name!r} must be uint8/uint16 of shape "
                                 f"{(h, w)}, found {c.codes.dtype} of shape {c.codes.shape}")
            if c.table.ndim != 1 or c.table.shape[0] < n_codes:
                raise ValueError(f"frame {self.id}: the code table of {name!r} must list every "
                                 f"{c.codes.dtype} code, found shape {c.table.shape}")
        for name in self.deferred:
            get_channel(name)
            if name in self.channels or name in self.coded:
                raise ValueError(f"frame {self.id}: deferred channel {name!r} must be given once")
        for name, arr in self.channels.items():
            frozen[name] = _frozen(name, arr, (h, w), self.id)
        if self.valid.shape != (h, w) or self.valid.dtype != np.bool_:
            raise ValueError(
                f"frame {self.id}: valid must be bool of shape {(h, w)}, "
                f"found {self.valid.dtype} of shape {self.valid.shape}"
            )
        valid = np.ascontiguousarray(self.valid).view()
        valid.flags.writeable = False
        object.__setattr__(self, "channels", _Channels(frozen, dict(self.coded), dict(self.deferred), valid, (h, w),
                                                          self.id))
        object.__setattr__(self, "coded", MappingProxyType(dict(self.coded)))
        object.__setattr__(self, "deferred", MappingProxyType(dict(self.deferred)))
        object.__setattr__(self, "valid", valid)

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


__all__ = ["CHANNELS", "Coded", "Frame", "FrameMeta"]
