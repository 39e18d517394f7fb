"""A full disk ends a run with an OutputError naming the file, leaves no partial file, and keeps existing outputs."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import gbuftools.io.oiio
from gbuftools.io import atomic_path
from gbuftools.manifest import MANIFEST, STAGING_PREFIX
from tests.scale.resume_support import assert_clean, assert_valid, invoke, make_capture, segment_args, snapshot

FRAMES = 6


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_capture(tmp_path_factory.mktemp("disk") / "cap", FRAMES)


def _no_partial_files(out: Path) -> None:
    leftovers = [p.name for p in out.iterdir() if p.name.startswith(STAGING_PREFIX) or ".tmp" in p.name]
    assert leftovers == [], leftovers


def test_an_injected_enospc_names_the_file_and_keeps_existing_outputs(
        capture: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "seg"
    assert invoke(segment_args(capture, out))[0] == 0
    finished = snapshot(out)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.name != MANIFEST}
    real = gbuftools.io.oiio.write_image
    calls: list[Path] = []

    def full_disk(path: Path, pixels: np.ndarray) -> None:
        calls.append(path)
        if len(calls) == 5:  # the third frame's label map: half a file, then the disk is full
            with atomic_path(path) as tmp:
                tmp.write_bytes(b"\x89PNG\r\n\x1a\n half")
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
        real(path, pixels)

    monkeypatch.setattr(gbuftools.io.oiio, "write_image", full_disk)
    code, err = invoke(segment_args(capture, out, "--overwrite"))
    assert code == 3, err
    assert f"gbuf: error: {out / 'f002.png'}: cannot write frame f002: No space left on device" in err
    assert "Traceback" not in err
    _no_partial_files(out)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != MANIFEST} == before
    assert_valid(out)
    doc = json.loads((out / MANIFEST).read_text())
    assert [f["frame"] for f in doc["frames"]] == ["f000", "f001"] and not doc["complete"]

    monkeypatch.undo()
    code, err = invoke(segment_args(capture, out, "--resume"))
    assert code == 0, err
    assert snapshot(out) == finished
    assert_clean(out)


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A real tmpfs of 2 MiB mounted in tmp_path (root only; skipped where mounting is not allowed)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    disk = tmp_path / "disk"
    disk.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True, check=False)


def _grow(disk: Path) -> None:
    subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True, capture_output=True)


def test_a_real_full_disk_ends_decode_and_resume_finishes_it(capture: Path, tmp_path: Path, tiny_disk: Path) -> None:
    """Each decoded EXR is ~0.7 MB, so the 2 MiB disk fills at the third frame."""
    out = tiny_disk / "dec"
    code, err = invoke(["decode", str(capture), "-p", "unreal-gbuffer", "-o", str(out)])
    assert code == 3, err
    assert "no space left on device" in err.lower() and str(out) in err and "Traceback" not in err, err
    _no_partial_files(out)
    assert_valid(out)
    done = sorted(p.name for p in out.glob("*.exr"))
    assert 1 <= len(done) < FRAMES, done
    _grow(tiny_disk)
    code, err = invoke(["decode", str(capture), "-p", "unreal-gbuffer", "-o", str(out), "--resume"])
    assert code == 0, err
    reference = tmp_path / "ref"
    assert invoke(["decode", str(capture), "-p", "unreal-gbuffer", "-o", str(reference)])[0] == 0
    assert snapshot(out) == snapshot(reference)
    assert_clean(out)


def test_a_real_full_disk_ends_segment_without_a_truncated_png(capture: Path, tiny_disk: Path) -> None:
    subprocess.run(["mount", "-o", "remount,size=200k", str(tiny_disk)], check=True, capture_output=True)
    out = tiny_disk / "seg"
    code, err = invoke(segment_args(capture, out))
    assert code == 3 and "no space left on device" in err.lower(), err
    _no_partial_files(out)
    assert_valid(out)


class _JournalDiskFull:
    """The os module as gbuftools.manifest sees it, with no room left for frame f002's record."""

    def __getattr__(self, name: str) -> object:
        return getattr(os, name)

    def write(self, fd: int, data: bytes) -> int:
        if b'"frame":"f002"' in data:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return os.write(fd, data)


def test_a_full_disk_at_the_journal_names_it_and_the_manifest_still_records_the_committed_frame(
        capture: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import gbuftools.manifest

    out = tmp_path / "seg"
    monkeypatch.setattr(gbuftools.manifest, "os", _JournalDiskFull())
    code, err = invoke(segment_args(capture, out))
    assert code == 3, err
    assert f"{out / '.gbuf-journal.jsonl'}: cannot record frame f002 in the run's journal: No space left" in err
    _no_partial_files(out)
    # f002's files were in place before its journal line failed: the manifest compacted at the
    # stop (room for it was left) records it, so the resume keeps it.
    assert_valid(out)
    monkeypatch.undo()
    code, err = invoke(["-v", *segment_args(capture, out, "--resume")])
    assert code == 0 and f"3 of {FRAMES} frame(s) are done and unchanged and are kept; 3 to do" in err, err
    reference = tmp_path / "ref"
    assert invoke(segment_args(capture, reference))[0] == 0
    assert snapshot(out) == snapshot(reference)
    assert_clean(out)
