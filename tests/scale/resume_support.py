"""Helpers of the resume, kill and disk-full tests: a capture, subprocess runs, and what a run must leave behind."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from click.testing import CliRunner

from gbuftools.cli import cli
from gbuftools.io import read_raw
from gbuftools.manifest import (
    JOURNAL,
    MANIFEST,
    STAGING_PREFIX,
    journal_for,
    load_state,
    outputs_intact,
    read_journal,
    without_timing,
)

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
SOURCES = ("frame0000", "frame0012", "frame0024")


def make_capture(root: Path, frames: int) -> Path:
    """A capture of ``frames`` folder-layout frames f000, f001, … cycling through the three
    sample frames (real 320x180 Unreal G-buffer files), so neighbouring frames differ."""
    root.mkdir(parents=True)
    for i in range(frames):
        shutil.copytree(GBUFFER / SOURCES[i % 3], root / f"f{i:03d}")
    return root


def segment_args(capture: Path, out: Path, *extra: str) -> list[str]:
    return ["segment", str(capture), "-p", "unreal-gbuffer", "-r", str(RULES), "-o", str(out), *extra]


def evaluate_args(capture: Path, report: Path, *extra: str) -> list[str]:
    return ["evaluate", str(capture), "-p", "unreal-gbuffer", "-r", str(RULES), "-o", str(report), "--json", *extra]


def invoke(args: list[str]) -> tuple[int, str]:
    """Run gbuf in this process; (exit code, stderr)."""
    result = CliRunner().invoke(cli, args)
    return result.exit_code, result.stderr


def start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """Start a real ``gbuf`` process (python -m gbuftools) writing its stderr to ``log``."""
    with log.open("wb") as err:
        return subprocess.Popen([sys.executable, "-m", "gbuftools", *args], stdout=subprocess.DEVNULL, stderr=err)


def done_in_journal(journal: Path) -> int:
    return sum(r.get("status") == "done" for r in read_journal(journal)[1])


def wait_for(predicate: Any, proc: subprocess.Popen[bytes], timeout: float = 60.0) -> bool:
    """Poll ``predicate`` until it holds (True) or the process ends first (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if proc.poll() is not None:
            return bool(predicate())
        time.sleep(0.003)
    raise AssertionError("the run neither reached the point to kill it nor ended")


def children(pid: int) -> list[int]:
    """The processes ``pid`` started (its worker processes), from /proc."""
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            found += [int(c) for c in (task / "children").read_text().split()]
    return found


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not count)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def kill(proc: subprocess.Popen[bytes], sig: int) -> int:
    os.kill(proc.pid, sig)
    return proc.wait(timeout=60)


# Reports and manifests of two runs over the same inputs differ only in these fields.
strip_timing = without_timing


def snapshot(out: Path) -> dict[str, Any]:
    """Every visible file's bytes; JSON run manifests without their timing fields."""
    files: dict[str, Any] = {}
    for path in sorted(out.iterdir()):
        if path.name.startswith("."):
            continue
        if path.name.endswith(MANIFEST):
            files[path.name] = strip_timing(json.loads(path.read_text()))
        else:
            files[path.name] = path.read_bytes()
    return files


def assert_valid(out: Path, manifest_name: str = MANIFEST) -> None:
    """What a run may leave at any moment, killed or not: every visible file complete and
    readable, the manifest and journal readable, and every frame they record as done backed by
    its files exactly as recorded."""
    for path in sorted(out.iterdir()):
        if path.name.startswith("."):
            continue
        if path.suffix in (".png", ".exr"):
            channels = read_raw(path)[0]  # a truncated or torn image raises CaptureError here
            assert channels and all(a.size for a in channels.values()), path
        elif path.suffix == ".json":
            json.loads(path.read_text())
        else:
            raise AssertionError(f"unexpected file {path}")
    state = load_state(out / manifest_name, journal_for(out / manifest_name))
    if state is not None:
        for frame, record in state.frames.items():
            if record["status"] == "done":
                assert outputs_intact(record.get("outputs", {}), out), (frame, record)


def assert_clean(out: Path) -> None:
    """After a finished run: no staging folder, no temporary file, no journal."""
    hidden = sorted(p.name for p in out.iterdir() if p.name.startswith("."))
    assert hidden == [], hidden
    assert not any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())
    assert not (out / JOURNAL).exists()
