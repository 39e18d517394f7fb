"""The capture reader on mutated real files: only GbufError, never another exception or a hang.

A small synthetic capture (8x12 pixels, every target of unreal-gbuffer and unreal-bufferviz,
written by the project's encoders) gives real EXR and PNG files. Each example damages one of
them (bit flips, overwritten runs, truncation, bytes inserted or removed, a splice of another
file) and reads it through ``gbuftools.io.read_image_file`` and then through
``open_capture(...).read`` and every channel of the Frame. Only ``GbufError`` may come out;
each example must finish within the fuzz deadline (tests/fuzz/conftest.py).
"""

from __future__ import annotations

import contextlib
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gbuftools.errors import GbufError, GbufWarning
from gbuftools.io import read_image_file
from gbuftools.pipeline import open_capture
from gbuftools.profiles import load_profile
from tests.conftest import random_canonical, write_capture
from tests.fuzz.conftest import count_example, fuzz_settings

PROFILES = ("unreal-gbuffer", "unreal-bufferviz")


@pytest.fixture(scope="module")
def captures(tmp_path_factory: Any) -> dict[str, Path]:
    out = {}
    for name in PROFILES:
        profile = load_profile(name)
        root = tmp_path_factory.mktemp(name) / "capture"
        write_capture(profile, {"shot": random_canonical(profile, 8, 12, seed=5)}, root,
                      camera={"near": 10.0})
        out[name] = root
    return out


@st.composite
def _mutation(draw: st.DrawFn, data: bytes, other: bytes) -> bytes:
    buf = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        n = len(buf)
        at = draw(st.integers(0, max(n - 1, 0)))
        action = draw(st.sampled_from(["flip", "overwrite", "truncate", "insert", "delete", "splice",
                                       "header"]))
        if action == "flip" and n:
            buf[at] ^= 1 << draw(st.integers(0, 7))
        elif action == "overwrite":
            chunk = draw(st.binary(min_size=1, max_size=16) | st.sampled_from(
                [b"\xff" * 8, b"\x00" * 8, b"\x7f\xff\xff\xff", b"\xff\xff\xff\x7f"]))
            buf[at:at + len(chunk)] = chunk
        elif action == "truncate":
            del buf[at:]
        elif action == "insert":
            buf[at:at] = draw(st.binary(min_size=1, max_size=64))
        elif action == "delete":
            del buf[at:at + draw(st.integers(1, 64))]
        elif action == "splice" and other:
            start = draw(st.integers(0, len(other) - 1))
            buf[at:] = other[start:start + draw(st.integers(1, 4096))]
        elif n:
            # The header (attribute sizes, windows, chunk offsets) is where the readers trust
            # their input most: hit the first few hundred bytes harder.
            at = draw(st.integers(0, min(n, 400) - 1))
            buf[at] = draw(st.integers(0, 255))
    return bytes(buf)


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.suffix in (".exr", ".png") and p.is_file())


def _read_everything(root: Path, profile: str) -> None:
    cap = open_capture(root, profile)
    for frame_files in cap.frames:
        frame = cap.read(frame_files)
        for name in frame.channels:
            np.asarray(frame.channels[name])


@pytest.fixture(scope="module")
def originals(captures: dict[str, Path],
              tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, bytes]]]:
    """Per profile: a working copy of its capture (read once to show it is sound) and its files' bytes."""
    out = {}
    for profile, src in captures.items():
        work = tmp_path_factory.mktemp("fuzz") / "capture"
        shutil.copytree(src, work)
        _read_everything(work, profile)
        out[profile] = (work, {p.name: p.read_bytes() for p in _files(src)})
    return out


@pytest.mark.parametrize("profile", PROFILES)
@fuzz_settings(1.5)
@given(data=st.data())
def test_damaged_files_raise_only_gbuf_errors(profile: str, originals: dict[str, tuple[Path, dict[str, bytes]]],
                                              data: st.DataObject) -> None:
    work, files = originals[profile]
    names = sorted(files)
    name = data.draw(st.sampled_from(names), label="file")
    damaged = data.draw(_mutation(files[name], files[data.draw(st.sampled_from(names), label="other")]))
    count_example()
    target = next(p for p in _files(work) if p.name == name)
    target.write_bytes(damaged)
    try:
        with warnings.catch_warnings():
            # Lossy-codec and check warnings are fine: a flipped bit may name a lossy codec.
            warnings.simplefilter("ignore", GbufWarning)
            with contextlib.suppress(GbufError):
                read_image_file(target)
            with contextlib.suppress(GbufError):
                _read_everything(work, profile)
    finally:
        target.write_bytes(files[name])
