"""Readers for every export format, written from the format descriptions, independent of the writers."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
from scipy import ndimage
from skimage.draw import polygon as fill_polygon

from gbuftools.io import read_raw


def png_chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    """Every chunk of a PNG file as (type, data), checking the signature and each CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG file"
    pos, out = 8, []
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF, f"bad CRC in {kind!r}"
        out.append((kind, body))
        pos += 12 + length
    return out


def png_header(path: Path) -> dict[str, int]:
    """IHDR fields: width, height, bit depth, colour type (0 grey, 2 RGB, 3 palette, ...)."""
    kind, body = png_chunks(path.read_bytes())[0]
    assert kind == b"IHDR"
    w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", body)
    return {"width": w, "height": h, "bit_depth": depth, "colour_type": colour, "interlace": interlace}


def _paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def read_palette_png(path: Path) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """The stored indices (H, W uint8) and the PLTE entries of an 8-bit, non-interlaced palette PNG.

    Decodes the IDAT stream itself (all five PNG filter types, one byte per pixel),
    because OpenImageIO expands a palette to colours on read.
    """
    chunks = png_chunks(path.read_bytes())
    head = png_header(path)
    assert head["colour_type"] == 3, f"{path}: colour type {head['colour_type']}, not a palette PNG"
    assert head["bit_depth"] == 8 and head["interlace"] == 0
    plte = b"".join(b for k, b in chunks if k == b"PLTE")
    palette = [tuple(plte[i:i + 3]) for i in range(0, len(plte), 3)]
    raw = zlib.decompress(b"".join(b for k, b in chunks if k == b"IDAT"))
    w, h = head["width"], head["height"]
    out = np.zeros((h, w), np.uint8)
    prev = [0] * w
    for r in range(h):
        kind = raw[r * (w + 1)]
        line = list(raw[r * (w + 1) + 1:(r + 1) * (w + 1)])
        for c in range(w):
            a = line[c - 1] if c else 0
            b = prev[c]
            cc = prev[c - 1] if c else 0
            pred = (0, a, b, (a + b) // 2, _paeth(a, b, cc))[kind]
            line[c] = (line[c] + pred) & 0xFF
        out[r] = line
        prev = line
    return out, palette


def read_rgb(path: Path) -> np.ndarray:
    """An RGB(A) image's first three channels in their stored type (H, W, 3)."""
    data, _ = read_raw(path)
    chans = list(data)
    return np.stack([data[c] for c in chans[:3]], axis=-1)


def rasterise(xy_normalised: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Fill a YOLO polygon (normalised x, y over an image spanning [0, W] x [0, H]) at pixel centres."""
    h, w = size
    mask = np.zeros(size, bool)
    if len(xy_normalised) == 0:
        return mask
    rr, cc = fill_polygon(xy_normalised[:, 1] * h - 0.5, xy_normalised[:, 0] * w - 0.5, size)
    mask[rr, cc] = True
    return mask


def read_yolo(path: Path, size: tuple[int, int]) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Each line of a YOLO-seg label file: (class index, normalised (N, 2) polygon, rasterised mask)."""
    out = []
    for line in path.read_text().splitlines():
        parts = line.split()
        coords = np.array([float(v) for v in parts[1:]]).reshape(-1, 2)
        out.append((int(parts[0]), coords, rasterise(coords, size)))
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def components(mask: np.ndarray) -> list[np.ndarray]:
    """8-connected components by scipy (an implementation other than the exporter's skimage)."""
    lab, n = ndimage.label(mask, structure=np.ones((3, 3), int))
    return [lab == k for k in range(1, n + 1)]


def load_json(path: Path) -> dict:
    return json.loads(path.read_text())
