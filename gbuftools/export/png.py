"""Indexed-colour (palette) PNG encoding, which OpenImageIO cannot write, from the PNG specification."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence

import numpy as np

from gbuftools._typing import AnyArray

SIGNATURE = b"\x89PNG\r\n\x1a\n"
# PNG (ISO/IEC 15948) colour type 3: each pixel is an index into the PLTE chunk.
COLOUR_TYPE_PALETTE = 3


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def palette_png(indices: AnyArray, palette: Sequence[tuple[int, int, int]]) -> bytes:
    """An 8-bit palette PNG whose pixel values are ``indices`` (H, W uint8) and whose PLTE is ``palette``.

    Loaders that open it in palette mode (PIL's ``"P"``, as VOC-style datasets do)
    read the indices back unchanged; viewers show the palette colours. Every
    index used must have a palette entry. The bytes depend on the pixels and the
    palette only (no time or software chunks), so the same inputs give the same file.
    """
    if indices.dtype != np.uint8 or indices.ndim != 2:
        raise TypeError(f"palette_png: expected (H, W) uint8 indices, found {indices.dtype} {indices.shape}")
    if not 1 <= len(palette) <= 256:
        raise ValueError(f"palette_png: a palette has 1 to 256 entries, found {len(palette)}")
    if indices.size and int(indices.max()) >= len(palette):
        raise ValueError(f"palette_png: index {int(indices.max())} has no palette entry ({len(palette)} entries)")
    h, w = indices.shape
    header = struct.pack(">IIBBBBB", w, h, 8, COLOUR_TYPE_PALETTE, 0, 0, 0)
    plte = bytes(int(v) & 0xFF for rgb in palette for v in rgb)
    # Filter type 0 (None) on every scanline: label maps are flat regions that
    # deflate well without prediction, and the encoder stays trivial.
    raw = np.concatenate([np.zeros((h, 1), np.uint8), np.ascontiguousarray(indices)], axis=1).tobytes()
    return (SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"PLTE", plte)
            + _chunk(b"IDAT", zlib.compress(raw, 9)) + _chunk(b"IEND", b""))
