"""OpenImageIO backend for PNG and TIFF: native-type reads with alpha kept as data."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from gbuftools._typing import AnyArray
from gbuftools.errors import CaptureError, OutputError
from gbuftools.io._atomic import atomic_path

# zlib's default level with adaptive filtering made writing a frame's labels and preview cost
# many times the frame's bare read, for files a little smaller (benchmarks/bench_write.py prints
# both). Level 1 with libpng's Sub filter (PNG_FILTER_SUB) is a speed setting, as OpenCV's
# default PNG level 1 is; other formats ignore these keys.
PNG_SETTINGS = {"png:compressionLevel": 1, "png:filter": 16}


def _config() -> oiio.ImageSpec:
    # G-buffer alpha holds data (ids, flags, AO), not coverage: without this hint
    # OpenImageIO premultiplies colour by alpha on read.
    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)
    return cfg


def _one_line(message: str) -> str:
    # libpng and libtiff report a problem over several lines; an error message is one.
    return " ".join(message.split())


def read_image(path: Path) -> tuple[dict[str, AnyArray], dict[str, str]]:
    """Read an image in its stored type: channel name → (H, W) array of uint8/uint16/float."""
    inp = oiio.ImageInput.open(str(path), _config())
    if inp is None:
        raise CaptureError(f"{path}: cannot open image: {_one_line(oiio.geterror()) or 'unknown format'}")
    try:
        spec = inp.spec()
        if spec.deep:
            raise CaptureError(f"{path}: deep images are not supported")
        pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.UNKNOWN)
        if pixels is None:
            raise CaptureError(f"{path}: corrupt or truncated image ({_one_line(inp.geterror())})")
        names = list(spec.channelnames)
    finally:
        inp.close()
    pixels = pixels.reshape(spec.height, spec.width, spec.nchannels)
    return ({n: np.ascontiguousarray(pixels[..., i]) for i, n in enumerate(names)},
            {"compression": "", "lossy": "False"})


def _disk_full(folder: Path) -> bool:
    try:
        return shutil.disk_usage(folder).free < 1 << 16
    except OSError:
        return False


def _lost_bytes(tmp: Path, error: str) -> bool:
    """Whether OpenImageIO's queued errors say bytes did not reach the file."""
    text = error.lower()
    return bool(error) and ("write error" in text or "could only write" in text or _disk_full(tmp.parent))


def _write_failure(tmp: Path, error: str) -> str:
    """Why a write failed, from OpenImageIO's queued errors: one per failed block, and no errno,
    so a full disk is told by the space left."""
    first = error.splitlines()[0] if error else "the writer reported a failure"
    return f"No space left on device ({first})" if _disk_full(tmp.parent) else first


def write_image(path: Path, pixels: AnyArray) -> None:
    """Write an (H, W) or (H, W, C) uint8/uint16 image atomically (format from the extension)."""
    if pixels.dtype == np.uint8:
        fmt = oiio.UINT8
    elif pixels.dtype == np.uint16:
        fmt = oiio.UINT16
    else:
        raise TypeError(f"write_image: expected uint8 or uint16 pixels, found {pixels.dtype}")
    arr = pixels[..., None] if pixels.ndim == 2 else pixels
    h, w, c = arr.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    for key, value in PNG_SETTINGS.items():
        spec.attribute(key, value)
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            # A failed open is queued on the ImageOutput, a writer that cannot be made globally.
            reason = ((out.geterror() if out is not None else "") or oiio.geterror()).replace(str(tmp), str(path))
            raise OutputError(f"{path}: cannot write image: {_one_line(reason) or 'no writer for this file type'}")
        ok = out.write_image(np.ascontiguousarray(arr))
        closed = out.close()
        # On a full disk both calls can report success: the short write (ENOSPC from the
        # buffered file) is only in the error queue, and the truncated file would be renamed
        # into place. The queue also holds harmless notes (libtiff's about Exif data), so
        # only a write error there, or a full disk, fails the write.
        error = out.geterror().strip()
        if not (ok and closed) or _lost_bytes(tmp, error):
            raise OutputError(f"{path}: cannot write image: {_write_failure(tmp, error.replace(str(tmp), str(path)))}")
