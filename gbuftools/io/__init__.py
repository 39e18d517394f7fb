"""Reading render targets from image files into plain arrays, and writing outputs atomically."""

from __future__ import annotations

import errno
import stat
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools._typing import AnyArray
from gbuftools.channels import suggest
from gbuftools.errors import CaptureError, ChannelMissingError
from gbuftools.io._atomic import atomic_path, write_bytes_atomic

EXR_EXTENSIONS = (".exr",)
OIIO_EXTENSIONS = (".png", ".tif", ".tiff")


@dataclass(frozen=True, slots=True)
class RawTarget:
    """One render target as read: each requested channel as float32 or uint32 (H, W).

    Integer image data (8/16-bit PNG/TIFF) is normalised to k/(2^n-1), the
    value a GPU reads from a UNORM texel, so a texel saved as float, half or
    integers enters the decode ops the same way. UINT EXR channels stay uint32.
    ``resolved`` names the file channel each declared channel was read from
    (``Depth.Z`` → ``ViewLayer.Depth.Z``); ``absent`` lists the declared optional
    channels the file lacks; ``attributes`` are the file's string header
    attributes (EXR only); ``lossy`` names the lossy codecs the file uses (``DWAA``, ``B44``...;
    empty for none).
    """

    name: str
    path: Path
    size: tuple[int, int]
    channels: Mapping[str, AnyArray]
    file_channels: tuple[str, ...]
    stored_types: dict[str, str] = field(default_factory=dict)
    lossy: tuple[str, ...] = ()
    attributes: Mapping[str, str] = field(default_factory=dict)
    resolved: Mapping[str, str] = field(default_factory=dict)
    absent: tuple[str, ...] = ()
    stored: Mapping[str, AnyArray] = field(default_factory=dict)


_STORED_TYPES = (np.uint8, np.uint16, np.uint32, np.float16, np.float32, np.float64)


class _Normalised(Mapping[str, AnyArray]):
    """The normalised channels of a target, each computed on first use.

    Decoding straight from stored codes (a table indexed by the half bits or the
    8/16-bit integer) never needs the float copy, which costs a full pass per
    channel; everything else reads it through this mapping as before.
    """

    def __init__(self, stored: Mapping[str, AnyArray]) -> None:
        self._stored = stored
        self._done: dict[str, AnyArray] = {}

    def __getitem__(self, key: str) -> AnyArray:
        if key not in self._done:
            self._done[key] = _normalise(self._stored[key])
        return self._done[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._stored)

    def __len__(self) -> int:
        return len(self._stored)


@dataclass(frozen=True, slots=True)
class ImageFile:
    """Every channel of one image file in its stored type, facts about it and its string attributes."""

    path: Path
    channels: dict[str, AnyArray]
    facts: dict[str, str]
    attributes: dict[str, str]


def read_image_file(path: Path) -> ImageFile:
    """Read every channel of an image file in its stored type, with its header attributes."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in EXR_EXTENSIONS:
        from gbuftools.io.exr import read_exr
        try:
            # One stat keeps a FIFO or a device named .exr from reaching OpenEXR, which would wait on it.
            plain = stat.S_ISREG(path.stat().st_mode)
        except OSError:
            plain = False
        if not plain and (problem := _unreadable(path)):
            raise CaptureError(problem)
        try:
            channels, facts, attributes = read_exr(path)
        except CaptureError:
            # Why OpenEXR could not read it, when the reason is the file itself; asked only
            # then, since an open to test permissions costs every good file of every frame.
            if problem := _unreadable(path):
                raise CaptureError(problem) from None
            raise
        return ImageFile(path, channels, facts, attributes)
    if problem := _unreadable(path):
        raise CaptureError(problem)
    if suffix in OIIO_EXTENSIONS:
        _check_magic(path, suffix)
        from gbuftools.io.oiio import read_image
        channels, facts = read_image(path)
        return ImageFile(path, channels, facts, {})
    raise CaptureError(f"{path}: unsupported file type {suffix!r}; expected one of "
                       f"{', '.join(EXR_EXTENSIONS + OIIO_EXTENSIONS)}")


def _unreadable(path: Path) -> str | None:
    """Why a path cannot be read as an image file (no file, empty, not readable), or None."""
    try:
        st = path.stat()
    except PermissionError:
        # Path.is_file() raises this one rather than answer: a folder on the way is closed.
        return f"{path}: permission denied (a folder on its path cannot be entered)"
    except OSError:
        return _not_a_file(path)
    if not stat.S_ISREG(st.st_mode):
        return _not_a_file(path)
    size = st.st_size
    if size == 0:
        return f"{path}: file is empty (0 bytes)"
    if not _readable(path):
        return f"{path}: permission denied"
    return None


def _not_a_file(path: Path) -> str:
    if path.is_symlink():
        try:
            target = path.readlink()
        except OSError as err:
            return f"{path}: unreadable symlink: {err.strerror or err}"
        try:
            path.stat()
        except OSError as err:
            if err.errno == errno.ELOOP:
                return f"{path}: a symlink loop (it leads back to itself through {target})"
            return f"{path}: a symlink to {target}, which does not exist"
    return f"{path}: file not found" if not path.exists() else f"{path}: not a file"


# OpenImageIO picks a reader by content when the extension's own reader refuses a file,
# so an EXR saved as .png would be read as floats. The extension must tell the truth.
_MAGIC = {".png": ("PNG", (b"\x89PNG\r\n\x1a\n",)),
          ".tif": ("TIFF", (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")),
          ".tiff": ("TIFF", (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"))}


def _check_magic(path: Path, suffix: str) -> None:
    kind, magics = _MAGIC[suffix]
    try:
        with path.open("rb") as fh:
            head = fh.read(8)
    except OSError as err:
        raise CaptureError(f"{path}: cannot read: {err.strerror or err}") from err
    if not any(head.startswith(m) for m in magics):
        # "cannot open image: Not a PNG file" is also what OpenImageIO says of such a file.
        raise CaptureError(f"{path}: cannot open image: Not a {kind} file (starts with {head!r}, "
                           f"expected {' or '.join(repr(m) for m in magics)})")


def lossy_codecs(facts: Mapping[str, str]) -> tuple[str, ...]:
    """The lossy codecs among a file's facts (``read_raw``'s), such as ``("DWAA",)``; empty for none."""
    return tuple(filter(None, facts.get("lossy_codecs", "").split(",")))


def read_raw(path: Path) -> tuple[dict[str, AnyArray], dict[str, str]]:
    """Read every channel of an image file in its stored type."""
    image = read_image_file(path)
    return image.channels, image.facts


def _readable(path: Path) -> bool:
    try:
        with path.open("rb"):
            return True
    except PermissionError:
        return False


def _matches(name: str, available: list[str]) -> list[str]:
    """File channels that end with the declared channel's dot-separated parts: exactly,
    else with the last part (the channel letter, ``R``/``r``) compared case-insensitively."""
    parts = name.split(".")
    n = len(parts)
    exact, folded = [], []
    for a in available:
        tail = a.split(".")
        if len(tail) < n:
            continue
        tail = tail[-n:]
        if tail[:-1] != parts[:-1]:
            continue
        if tail[-1] == parts[-1]:
            exact.append(a)
        elif tail[-1].lower() == parts[-1].lower():
            folded.append(a)
    return exact or folded


def _resolve(name: str, available: list[str], target: str = "") -> tuple[str | None, list[str]]:
    """Find a declared channel among a file's channels: the target's own layer or part,
    the exact name, then a unique file channel ending with it (``Depth.Z`` in
    ``ViewLayer.Depth.Z``), case-insensitively on the last part. Returns the match,
    or None and the candidates when there are several."""
    if target and f"{target}.{name}" in available:
        return f"{target}.{name}", []
    if name in available:
        return name, []
    found = _matches(name, available)
    if len(found) == 1:
        return found[0], []
    return None, found


def normalise_stored(arr: AnyArray) -> AnyArray:
    """A stored channel as decode ops see it: UNORM integers as k/(2^n-1), floats as float32."""
    return _normalise(arr)


def _normalise(arr: AnyArray) -> AnyArray:
    if arr.dtype == np.uint8:
        return (arr.astype(np.float32) / np.float32(255.0)).astype(np.float32)
    if arr.dtype == np.uint16:
        return (arr.astype(np.float32) / np.float32(65535.0)).astype(np.float32)
    if arr.dtype.kind == "f":
        return arr.astype(np.float32, copy=False)
    if arr.dtype == np.uint32:
        return arr
    raise TypeError(f"unsupported stored pixel type {arr.dtype}")


def pick_target(image: ImageFile, channels: tuple[str, ...], *, name: str = "",
                aliases: Mapping[str, tuple[str, ...]] | None = None,
                optional: tuple[str, ...] | frozenset[str] = ()) -> RawTarget:
    """Take one render target's channels out of an image file already read.

    A declared channel ``R`` matches a file channel ``R``, ``GBufferA.R`` or
    ``r``; ``Depth.Z`` matches ``ViewLayer.Depth.Z``. When it is not found, its
    ``aliases`` are tried in order (``IndexOB.X`` → ``Object Index.X``, Blender
    4.x and 5.x pass names). A channel in ``optional`` that is not found is
    listed in ``absent`` instead of failing. When one channel is asked for and
    the file has exactly one (a grey PNG's ``Y``, a depth EXR's ``Z``), that one
    is used.
    """
    path = image.path
    data = image.channels
    available = list(data)
    aliases = aliases or {}
    out: dict[str, AnyArray] = {}
    types: dict[str, str] = {}
    resolved: dict[str, str] = {}
    absent: list[str] = []
    for ch in channels:
        found = None
        for candidate in (ch, *aliases.get(ch, ())):
            found, several = _resolve(candidate, available, name)
            if several:
                raise ChannelMissingError(
                    f"{path}: target {name or path.stem}: channel {candidate!r} is ambiguous, the "
                    f"file has several: {', '.join(several)} (one view layer or layer per file, or "
                    "name the layer in the profile)")
            if found is not None:
                break
        if found is None and len(channels) == 1 and len(available) == 1 and ch not in optional:
            found = available[0]
        if found is None:
            if ch in optional:
                absent.append(ch)
                continue
            tried = ", ".join(repr(c) for c in (ch, *aliases.get(ch, ())))
            raise ChannelMissingError(
                f"{path}: target {name or path.stem} has no channel {ch!r}"
                + (f" (tried {tried})" if aliases.get(ch) else "")
                + suggest(ch, available) + f"; the file has: {', '.join(available) or 'none'}")
        types[ch] = _type_name(data[found].dtype)
        resolved[ch] = found
        if data[found].dtype not in _STORED_TYPES:
            raise CaptureError(f"{path}: channel {found!r}: unsupported stored pixel type "
                               f"{data[found].dtype}; expected 8/16-bit unsigned integers, half or "
                               "float, or 32-bit unsigned integers")
        out[ch] = data[found]
    shapes = {a.shape for a in out.values()}
    if len(shapes) > 1:
        raise CaptureError(f"{path}: channels {', '.join(channels)} have different sizes: {sorted(shapes)}")
    if shapes:
        (shape,) = shapes
    else:
        # Every channel of this target is absent; the frame's size comes from the file.
        shape = next(iter(data.values())).shape if data else (0, 0)
    return RawTarget(name or path.stem, path, (int(shape[0]), int(shape[1])), _Normalised(out),
                     tuple(available), types, lossy_codecs(image.facts),
                     dict(image.attributes), resolved, tuple(absent), out)


_TYPE_NAMES: dict[np.dtype[Any], str] = {}


def _type_name(dtype: np.dtype[Any]) -> str:
    """``str(dtype)``, remembered: numpy builds the name in Python on every call."""
    name = _TYPE_NAMES.get(dtype)
    if name is None:
        name = _TYPE_NAMES[dtype] = str(dtype)
    return name


def read_target(path: Path, channels: tuple[str, ...], *, name: str = "",
                aliases: Mapping[str, tuple[str, ...]] | None = None,
                optional: tuple[str, ...] | frozenset[str] = ()) -> RawTarget:
    """Read the named channels of one render-target file (see :func:`pick_target`)."""
    return pick_target(read_image_file(path), channels, name=name, aliases=aliases, optional=optional)


def read_label_image(path: Path) -> AnyArray:
    """Read a single-channel integer label image (8/16-bit PNG/TIFF) as uint32 ids, unnormalised."""
    data, _ = read_raw(path)
    if len(data) != 1:
        raise CaptureError(f"{path}: a label image must have one channel, found "
                           f"{len(data)} ({', '.join(data)}); save class ids as a grey PNG")
    (arr,) = data.values()
    if arr.dtype.kind != "u":
        raise CaptureError(f"{path}: a label image must hold integers (8- or 16-bit), found {arr.dtype}")
    return arr.astype(np.uint32)


def write_exr(path: Path, channels: dict[str, AnyArray], attributes: dict[str, str] | None = None) -> None:
    from gbuftools.io.exr import write_exr as _write
    _write(path, channels, attributes)


def write_image(path: Path, pixels: AnyArray) -> None:
    from gbuftools.io.oiio import write_image as _write
    _write(path, pixels)


__all__ = ["ImageFile", "RawTarget", "atomic_path", "lossy_codecs", "pick_target", "read_image_file",
           "read_label_image", "read_raw", "read_target", "write_bytes_atomic", "write_exr", "write_image"]
