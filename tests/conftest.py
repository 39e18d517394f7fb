"""Shared fixtures: random canonical frames, captures written through real encoders, the CLI runner."""

from __future__ import annotations

import json
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import settings

from gbuftools.channels import CHANNELS
from gbuftools.encode import encode, write_targets
from gbuftools.profiles import Profile, load_profile

# Shared CI machines are noisy and numba compiles on first use: no per-example deadline.
settings.register_profile("gbuftools", deadline=None, max_examples=100)
settings.load_profile("gbuftools")

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_DUMPS = ROOT / "sample_dumps"
EXAMPLE_RULES = ROOT / "examples" / "rules"


def random_canonical(profile: Profile, h: int, w: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random but valid canonical values for every channel a profile stores."""
    rng = np.random.default_rng(seed)
    out: dict[str, np.ndarray] = {}
    for name in profile.channels:
        spec = CHANNELS[name]
        shape = (h, w, *spec.shape_suffix)
        if name == "normal":
            n = rng.normal(size=shape).astype(np.float32)
            out[name] = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
        elif name == "depth":
            out[name] = (20.0 + rng.random(shape, dtype=np.float32) * 5000).astype(np.float32)
        elif name == "indirect_irradiance":
            out[name] = (rng.random(shape, dtype=np.float32) * 8).astype(np.float32)
        elif name == "shading_model":
            out[name] = rng.integers(1, 12, shape).astype(np.uint8)
        elif name == "selective_mask":
            out[name] = (rng.integers(0, 16, shape) << 4).astype(np.uint8)
        elif name == "per_object":
            out[name] = rng.integers(0, 4, shape).astype(np.uint8)
        elif spec.is_integer:
            out[name] = rng.integers(0, min(int(spec.hi), 2**16 - 1) + 1, shape).astype(spec.dtype)
        else:
            out[name] = rng.random(shape, dtype=np.float32)
    return out


def write_capture(profile: Profile, frames: dict[str, dict[str, np.ndarray]], root: Path, *,
                  camera: dict[str, float] | None = None, layout: str = "flat",
                  formats: dict[str, str] | None = None) -> Path:
    """Encode canonical frames and write them as a capture tool would, with a camera.json."""
    root.mkdir(parents=True, exist_ok=True)
    for frame_id, channels in frames.items():
        targets = encode(profile, channels, camera=camera or {})
        write_targets(root, frame_id, profile, targets, layout=layout, formats=formats)
    if camera and profile.camera_required:
        (root / "camera.json").write_text(json.dumps(camera))
    return root


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors, in degrees, accurate for tiny angles too."""
    a, b = np.broadcast_arrays(a.astype(np.float64), b.astype(np.float64))
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1),
                                 np.einsum("...i,...i->...", a, b)))


def srgb_code(linear: np.ndarray) -> np.ndarray:
    """A linear colour as (fractional) sRGB 8-bit codes, to compare colours where they are stored."""
    v = np.clip(linear.astype(np.float64), 0, 1)
    return 255 * np.where(v <= 0.0031308, v * 12.92, 1.055 * v ** (1 / 2.4) - 0.055)


@pytest.fixture
def unreal() -> Profile:
    return load_profile("unreal-gbuffer")


@pytest.fixture
def make_capture(tmp_path: Path) -> Callable[..., Path]:
    """Write frames of a profile's layout from canonical values, the way a capture tool would."""

    def make(profile: Profile, frames: dict[str, dict[str, np.ndarray]], *, layout: str = "flat",
             formats: dict[str, str] | None = None, near: float | None = 10.0,
             folder: Path | None = None) -> Path:
        camera = {"near": near} if near is not None else {}
        return write_capture(profile, frames, folder or tmp_path / "capture", camera=camera,
                             layout=layout, formats=formats)

    return make


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture
def memory() -> Iterator[str]:
    """A fresh folder of fsspec's process-wide memory file system, removed afterwards."""
    import fsspec

    fs = fsspec.filesystem("memory")
    folder = f"/gbuf-test-{secrets.token_hex(4)}"
    yield f"memory://{folder}"
    if fs.exists(folder):
        fs.rm(folder, recursive=True)
