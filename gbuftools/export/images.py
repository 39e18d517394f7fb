"""The image beside each exported label map: the final image (tonemapped if HDR), else a base-colour preview."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools._typing import AnyArray
from gbuftools.errors import CaptureError
from gbuftools.frame import Frame
from gbuftools.io import pick_target, read_image_file
from gbuftools.io.capture import FrameFiles, refuse_outside
from gbuftools.profiles import OPS, Profile

TONEMAP = "reinhard"
TONEMAP_DOC = ("Reinhard, c / (1 + c) per channel on linear light, then the sRGB transfer curve "
               "(IEC 61966-2-1), rounded to 8 bits")
PREVIEW_DOC = ("base colour preview: the decoded linear base colour (albedo, unlit) through the sRGB "
               "transfer curve, rounded to 8 bits; not a rendered image")
GREY_DOC = "mid grey: the capture has no final image and the profile decodes no base colour"


@dataclass(frozen=True, slots=True)
class FrameImage:
    """8-bit sRGB pixels (H, W, 3) and how they were made, for the export's metadata."""

    pixels: AnyArray
    info: dict[str, Any]


def find_image(profile: Profile, frame: FrameFiles, capture: Path) -> Path | None:
    """The frame's final image file from the profile's ``[image]`` templates, tried in order."""
    spec = profile.image
    if spec is None:
        return None
    for template in spec.files:
        stem = template.replace("{frame}", frame.frame_id)
        for ext in spec.extensions:
            for candidate in (capture / f"{stem}.{ext}", capture / f"{stem}.{ext.upper()}"):
                if candidate.is_file():
                    refuse_outside(candidate, capture.resolve(), frame.frame_id)
                    return candidate
    return None


def _srgb8(linear: AnyArray) -> AnyArray:
    srgb = OPS["srgb_to_linear"].encode(np.clip(linear, 0.0, 1.0).astype(np.float32), {})
    return np.floor(np.clip(srgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def tonemap(linear: AnyArray) -> AnyArray:
    """HDR linear light to 8-bit display sRGB (see ``TONEMAP_DOC``); NaN and negatives become 0."""
    c = np.nan_to_num(np.asarray(linear, np.float64), nan=0.0, posinf=1e30, neginf=0.0)
    c = np.maximum(c, 0.0)
    return _srgb8((c / (1.0 + c)).astype(np.float32))


def read_final_image(path: Path, encoding: str, size: tuple[int, int], frame_id: str) -> FrameImage:
    """Read a final image as 8-bit sRGB.

    ``srgb`` integer images are display codes and are kept as they are (16-bit
    ones rounded to 8 bits); ``linear`` images are linear light: float (EXR,
    HDR) data is tonemapped, integer data only sRGB-encoded.
    """
    image = read_image_file(path)
    target = pick_target(image, ("R", "G", "B"), name="image")
    if target.size != size:
        raise CaptureError(f"{path}: frame {frame_id}: the final image is {target.size[0]}x{target.size[1]} "
                           f"but the frame is {size[0]}x{size[1]} (height x width); labels would not line up")
    stored = np.stack([target.stored[c] for c in ("R", "G", "B")], axis=-1)
    info: dict[str, Any] = {"source": "final image", "file": path.name, "encoding": encoding, "tonemap": None}
    if stored.dtype == np.uint8 and encoding == "srgb":
        return FrameImage(np.ascontiguousarray(stored), info)
    if stored.dtype.kind in "ui":
        unit = stored.astype(np.float64) / float(np.iinfo(stored.dtype).max)
        if encoding == "srgb":
            return FrameImage(np.floor(unit * 255 + 0.5).astype(np.uint8), info)
        return FrameImage(_srgb8(unit.astype(np.float32)), info)
    if encoding == "srgb":
        return FrameImage(np.floor(np.clip(np.nan_to_num(stored.astype(np.float64)), 0, 1) * 255 + 0.5)
                          .astype(np.uint8), info)
    info["tonemap"] = TONEMAP
    return FrameImage(tonemap(stored), info)


def frame_image(profile: Profile, frame: FrameFiles, capture: Path, decoded: Frame) -> FrameImage:
    """The image to export beside a frame's labels: its final image, else a base-colour preview."""
    path = find_image(profile, frame, capture)
    if path is not None:
        assert profile.image is not None
        image = read_final_image(path, profile.image.encoding, decoded.size, frame.frame_id)
        image.info["file"] = path.relative_to(capture).as_posix() if path.is_relative_to(capture) else str(path)
        return image
    if "base_color" in decoded.channels:
        return FrameImage(_srgb8(decoded.channels["base_color"]),
                          {"source": "base_color preview", "file": None, "encoding": "linear", "tonemap": None})
    h, w = decoded.size
    return FrameImage(np.full((h, w, 3), 128, np.uint8),
                      {"source": "grey", "file": None, "encoding": None, "tonemap": None})
