"""OpenEXR backend: read every channel and string attribute of every part; write single-part EXR files."""

from __future__ import annotations

import contextlib
import functools
import io
import os
import sys
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import OpenEXR

from gbuftools._cores import cores
from gbuftools._typing import AnyArray
from gbuftools.errors import CaptureError
from gbuftools.io._atomic import atomic_path

EXR_MAGIC = b"\x76\x2f\x31\x01"
# Codecs that change half values, and so material values and labels. HTJ2K256/HTJ2K32 and ZSTD
# round-trip half and float exactly (OpenEXR 3.5; tests/unit/test_multipart_and_codecs.py); LJ2K
# is HTJ2K's lossy mode (OpenEXR 3.5.0 release notes). PXR24 keeps half exact and rounds float32 to
# 24 bits (about 3e-5 relative, OpenEXR's technical introduction): an id or device depth survives
# that, so it is not here.
LOSSY = {"B44_COMPRESSION", "B44A_COMPRESSION", "DWAA_COMPRESSION", "DWAB_COMPRESSION", "LJ2K_COMPRESSION"}


def io_threads() -> int:
    """Threads for decompressing EXR blocks: ``GBUFTOOLS_IO_THREADS``, else one per core this process may use."""
    value = os.environ.get("GBUFTOOLS_IO_THREADS", "")
    return max(1, int(value)) if value.isdigit() else cores()


@functools.cache
def _global_pool(threads: int) -> None:
    # OpenEXR ignores a file's num_threads until the global pool has threads;
    # it defaults to none (shared/reference/perf_notes.md).
    OpenEXR.set_global_thread_count(threads)


def _threads_for(path: Path) -> int:
    """Threads pay off for compressed files only: an uncompressed file is one block per
    scanline, and threads made such reads 3-4x slower here. The first part's compression is
    read off the header's first bytes; OpenEXR's own header-only open, which opens and parses
    the whole header, is the fallback when it is not there."""
    threads = io_threads()
    if threads == 1:
        return 1
    _global_pool(threads)
    code = header_compression(path)
    if code is not None:
        return 1 if code == _NO_COMPRESSION else threads
    try:
        header = OpenEXR.File(str(path), header_only=True).parts[0].header
    except Exception:  # the full read below reports a damaged file with its reason
        return 1
    return 1 if str(header.get("compression", "")).endswith("NO_COMPRESSION") else threads


_NO_COMPRESSION = 0
# Where a header's compression attribute is looked for: it comes early, as OpenEXR writes
# attributes in name order ("channels", then "compression"), unless long ones sort before it.
_HEADER_BYTES = 4096


def header_compression(path: Path) -> int | None:
    """The compression code of an EXR file's first part (0 none, 3 ZIP, ... as OpenEXR numbers
    them), or None when the file's first bytes do not show it.

    The OpenEXR file layout: the magic number, a 4-byte version and flags, then the header's
    attributes, each a NUL-terminated name and type name, a little-endian int32 size and the
    value, until an empty name. A compression attribute holds one byte."""
    try:
        with path.open("rb") as fh:
            data = fh.read(_HEADER_BYTES)
    except OSError:
        return None
    if data[:4] != EXR_MAGIC:
        return None
    at = 8
    while True:
        end = data.find(b"\0", at)
        if end <= at:  # the end of the header, or of the bytes read
            return None
        name = data[at:end]
        kind_end = data.find(b"\0", end + 1)
        if kind_end < 0 or kind_end + 5 > len(data):
            return None
        size = int.from_bytes(data[kind_end + 1:kind_end + 5], "little", signed=True)
        value = kind_end + 5
        if name == b"compression":
            ok = data[end + 1:kind_end] == b"compression" and size == 1 and value < len(data)
            return data[value] if ok else None
        if size < 0:
            return None
        at = value + size


class _ByThread:
    """Stands in for sys.stdout while threads read EXR files: what a reading thread prints goes
    to its own buffer, everything else to the stream it stands in for. Not an io.TextIOBase:
    that base would answer encoding, fileno(), isatty() and close() itself instead of the stream."""

    def __init__(self, target: Any) -> None:
        self.target = target

    def write(self, text: str) -> int:
        buffer = _BUFFERS.get(threading.get_ident())
        if buffer is not None:
            return buffer.write(text)
        # print() to a None sys.stdout (pythonw) writes nothing; so does this.
        return len(text) if self.target is None else int(self.target.write(text))

    def writelines(self, lines: Iterable[str]) -> None:
        for text in lines:
            self.write(text)

    def flush(self) -> None:
        if threading.get_ident() not in _BUFFERS and self.target is not None:
            self.target.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["target"], name)


_CAPTURING = threading.Lock()
_BUFFERS: dict[int, io.StringIO] = {}
# print() holds sys.stdout by a borrowed reference (CPython 3.11), so a stand-in freed by a
# restore while another thread still prints through it would be used after it is gone. So
# they are kept, one per stream, a few streams back; each entry holds its stream, so the id
# stays that stream's.
_PROXIES: dict[int, _ByThread] = {}
_PROXIES_KEPT = 16


def _stand_in(stream: Any) -> _ByThread:
    proxy = _PROXIES.pop(id(stream), None)
    if proxy is None:
        proxy = _ByThread(stream)
        while len(_PROXIES) >= _PROXIES_KEPT:
            del _PROXIES[next(iter(_PROXIES))]
    _PROXIES[id(stream)] = proxy  # the newest last, so the oldest go first
    return proxy


@contextlib.contextmanager
def _printed() -> Iterator[io.StringIO]:
    """What the calling thread prints meanwhile, kept from sys.stdout. contextlib.redirect_stdout
    swaps the one sys.stdout of the process: two threads reading at once (a thread pool, a Dask
    worker's task threads) would each catch the other's warnings, and the later restore would
    leave a buffer in sys.stdout for good."""
    buffer = io.StringIO()
    ident = threading.get_ident()
    with _CAPTURING:
        # Whenever sys.stdout is not a stand-in, even with other reads in flight: code that
        # swapped in its own stream meanwhile would otherwise get this thread's warnings.
        if not isinstance(sys.stdout, _ByThread):
            sys.stdout = _stand_in(sys.stdout)  # type: ignore[assignment]
        outer = _BUFFERS.get(ident)
        _BUFFERS[ident] = buffer
    try:
        yield buffer
    finally:
        with _CAPTURING:
            if outer is None:
                del _BUFFERS[ident]
            else:
                _BUFFERS[ident] = outer
            # A stream someone put in meanwhile stays, theirs to restore; if their restore puts
            # a stand-in back, it only passes writes on until the next read takes it out.
            if not _BUFFERS and isinstance(sys.stdout, _ByThread):
                sys.stdout = sys.stdout.target


def _refuse_unless_exr(path: Path) -> None:
    """Raise naming what a file that OpenEXR could not read starts with, if not the EXR magic
    number. Checked only then: OpenEXR refuses such a file itself, and opening every file of
    every frame a second time just to look is a cost paid on the files that are fine."""
    try:
        with path.open("rb") as fh:
            head = fh.read(4)
    except OSError:
        return
    if head != EXR_MAGIC:
        raise CaptureError(f"{path}: not an OpenEXR file (starts with {head!r}, expected {EXR_MAGIC!r})")


def read_exr(path: Path) -> tuple[dict[str, AnyArray], dict[str, str], dict[str, str]]:
    """Read all channels and string header attributes of an EXR file.

    Returns channel name → array (float16/float32/uint32 as stored, shape
    (H, W)), facts about the file (``compression``, ``lossy``, ``lossy_codecs``: the lossy
    codecs it uses, such as ``DWAA``, comma-separated) and the header's
    string attributes (``cryptomatte/<key>/manifest``, ``owner``, ...). In a
    multi-part file each channel name is prefixed with its part's name, and an
    attribute that several parts carry keeps the first part's value.
    """
    # When the pixel data is damaged (a truncated file) the binding does not raise: it prints
    # a warning to sys.stdout and leaves the part out, so a single-part file comes back with
    # no parts and a multi-part one without the damaged part. The text is the one sign in the
    # second case; catch it, so it names the problem here instead of reaching stdout.
    try:
        with _printed() as printed:
            f = OpenEXR.File(str(path), separate_channels=True, num_threads=_threads_for(path))
    except Exception as err:  # OpenEXR reports every failure as a bare RuntimeError
        _refuse_unless_exr(path)
        raise CaptureError(f"{path}: corrupt or truncated EXR file ({err})") from err
    if not f.parts or printed.getvalue().strip():
        _refuse_unless_exr(path)
        detail = " ".join(printed.getvalue().split()) or "no readable part"
        raise CaptureError(f"{path}: corrupt or truncated EXR file ({detail})")
    channels: dict[str, AnyArray] = {}
    attributes: dict[str, str] = {}
    compression: set[str] = set()
    for part in f.parts:
        header = part.header
        storage = str(header.get("type", "")).rsplit(".", 1)[-1]
        if storage.startswith("deep"):
            # Deep parts hold a list of samples per pixel (the binding hands them over as
            # object arrays); a render target has one value per pixel.
            raise CaptureError(f"{path}: part {part.name() or part.part_index} is a deep image "
                               f"({storage}); gbuftools reads flat scanline or tiled parts only: "
                               "flatten the deep data before export")
        for key, value in header.items():
            if isinstance(value, str):
                attributes.setdefault(key, value)
        data_window = header.get("dataWindow")
        display_window = header.get("displayWindow")
        if data_window is not None and display_window is not None:
            # Corners as lists of ints: comparing them costs less than an array comparison each.
            data_corners = [w.tolist() for w in data_window]
            display_corners = [w.tolist() for w in display_window]
            if data_corners != display_corners:
                raise CaptureError(
                    f"{path}: part {part.name() or part.part_index}: data window {data_corners} differs "
                    f"from display window {display_corners}; crop or re-export the full frame")
        compression.add(str(header.get("compression", "")).rsplit(".", 1)[-1])
        # In a multi-part file every channel is named <part>.<channel>, so that a
        # target can be found by its part name (a file holding GBufferA and GBufferB).
        prefix = f"{part.name() or part.part_index}." if len(f.parts) > 1 else ""
        for name, ch in part.channels.items():
            channels[f"{prefix}{name}"] = ch.pixels
    lossy = sorted(c.removesuffix("_COMPRESSION") for c in compression & LOSSY)
    return channels, {"compression": ",".join(sorted(compression)), "lossy": str(bool(lossy)),
                      "lossy_codecs": ",".join(lossy)}, attributes


def write_exr(path: Path, channels: dict[str, AnyArray], attributes: dict[str, str] | None = None) -> None:
    """Write a single-part, ZIP-compressed scanline EXR atomically.

    float16/float32 arrays become HALF/FLOAT channels and unsigned integers
    become UINT channels; nothing is converted silently. ``attributes`` are
    written as string header attributes (a Cryptomatte manifest, for one).
    """
    pixels: dict[str, AnyArray] = {}
    for name, arr in channels.items():
        if arr.dtype in (np.float16, np.float32, np.uint32):
            pixels[name] = np.ascontiguousarray(arr)
        elif arr.dtype.kind == "u":
            pixels[name] = arr.astype(np.uint32)
        else:
            raise TypeError(f"write_exr: channel {name!r} has dtype {arr.dtype}; "
                            "expected float16, float32 or an unsigned integer type")
    header: dict[str, object] = {}
    for key, text in (attributes or {}).items():
        if not isinstance(text, str) or key in ("compression", "type", "channels"):
            raise TypeError(f"write_exr: attribute {key!r} must be a string attribute, found {text!r}")
        header[key] = text
    header.update({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage})
    with atomic_path(path) as tmp:
        OpenEXR.File(header, pixels).write(str(tmp))
