"""Killing a real gbuf process at any moment loses no finished frame; --resume then gives an uninterrupted run."""

from __future__ import annotations

import json
import os
import random
import signal
import sys
import time
from pathlib import Path

import pytest

from gbuftools.io import read_image_file
from gbuftools.manifest import JOURNAL, MANIFEST, STAGING_PREFIX, journal_for, read_journal
from gbuftools.pipeline import report_manifest
from tests.scale.resume_support import (
    RULES,
    alive,
    assert_clean,
    assert_valid,
    children,
    done_in_journal,
    evaluate_args,
    invoke,
    kill,
    make_capture,
    segment_args,
    snapshot,
    start,
    strip_timing,
    wait_for,
)

pytestmark = pytest.mark.slow
FRAMES = 16
EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGKILL: -signal.SIGKILL}


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_capture(tmp_path_factory.mktemp("kill") / "cap", FRAMES)


@pytest.fixture(scope="module")
def reference(capture: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """An uninterrupted segment run and evaluate report of the capture."""
    out = tmp_path_factory.mktemp("reference")
    code, err = invoke(segment_args(capture, out / "seg"))
    assert code == 0, err
    report = out / "report.json"
    code, err = invoke(evaluate_args(capture, report))
    assert code == 0, err
    return {"segment": snapshot(out / "seg"), "report": strip_timing(json.loads(report.read_text()))}


@pytest.mark.parametrize("jobs", ["1", "2"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_segment_killed_mid_run_then_resumed_equals_an_uninterrupted_run(
        sig: signal.Signals, jobs: str, capture: Path, reference: dict[str, object], tmp_path: Path) -> None:
    out = tmp_path / "seg"
    proc = start(segment_args(capture, out, "--jobs", jobs), tmp_path / "stderr")
    assert wait_for(lambda: done_in_journal(out / JOURNAL) >= 3, proc), "the run ended before 3 frames were done"
    code = kill(proc, sig)
    err = (tmp_path / "stderr").read_text()
    assert code == EXIT[sig], (code, err)
    assert "Traceback" not in err, err
    assert_valid(out)
    manifest = json.loads((out / MANIFEST).read_text())
    done = [f["frame"] for f in manifest["frames"]] if sig != signal.SIGKILL else \
        [r["frame"] for r in read_journal(out / JOURNAL)[1]]
    assert 3 <= len(done) < FRAMES, done  # killed mid-run, with frames committed
    assert done == [f"f{i:03d}" for i in range(len(done))]  # committed in frame order
    if sig != signal.SIGKILL:
        # A clean stop: staging removed, the journal compacted into the manifest, what to do said.
        assert not any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())
        assert not (out / JOURNAL).exists() and manifest["complete"] is False
        assert "--resume" in err and f"interrupted by {sig.name}" in err
    # Resumed in this process (no start-up to pay); any --jobs gives the same files.
    code, err = invoke(["-v", *segment_args(capture, out, "--resume", "--jobs", "1")])
    assert code == 0, err
    assert f"{len(done)} of {FRAMES} frame(s) are done and unchanged and are kept" in err
    assert snapshot(out) == reference["segment"]
    assert_clean(out)


@pytest.mark.parametrize(("sig", "jobs"), [(signal.SIGTERM, "1"), (signal.SIGKILL, "2")],
                         ids=["SIGTERM-jobs1", "SIGKILL-jobs2"])
def test_evaluate_killed_mid_run_then_resumed_gives_the_same_report(
        sig: signal.Signals, jobs: str, capture: Path, reference: dict[str, object], tmp_path: Path) -> None:
    report = tmp_path / "report.json"
    journal = journal_for(report_manifest(report))
    proc = start(evaluate_args(capture, report, "--jobs", jobs), tmp_path / "stderr")
    assert wait_for(lambda: done_in_journal(journal) >= 3, proc), "the run ended before 3 frames were scored"
    workers = children(proc.pid)
    assert len(workers) >= int(jobs) or jobs == "1"
    code = kill(proc, sig)
    assert code == EXIT[sig], (tmp_path / "stderr").read_text()
    # Workers of a parent that cannot shut them down (SIGKILL) end with it.
    deadline = time.monotonic() + 20
    while any(alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [w for w in workers if alive(w)], "worker processes outlived their killed parent"
    assert not report.exists()
    code, err = invoke(["-v", *evaluate_args(capture, report, "--resume", "--jobs", "1")])
    assert code == 0, err
    assert "frame(s) are done and unchanged and are kept" in err
    assert strip_timing(json.loads(report.read_text())) == reference["report"]
    assert_clean(tmp_path)


def _identity(path: Path) -> tuple[int, int] | None:
    """Which version of a file is there: the manifest is replaced by rename, so a new inode."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns


def _say(capsys: pytest.CaptureFixture[str], text: str) -> None:
    """Show a line on the terminal whatever the capture mode (gbuf's CLI resets the log handlers)."""
    with capsys.disabled():
        sys.stdout.write(f"\n{text}\n")


def test_twenty_kills_at_random_moments_lose_nothing(capture: Path, reference: dict[str, object],
                                                     tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Kill a run 20 times at random moments (SIGKILL mostly, SIGTERM and SIGINT too); after each,
    every file present is complete and every recorded frame intact; the final resume equals an
    uninterrupted run. A finished run is restarted with --overwrite, so there is always work to kill."""
    seed = int(os.environ.get("GBUF_KILL_SEED", time.time_ns() % 100_000))
    _say(capsys, f"kill test seed: {seed} (rerun with GBUF_KILL_SEED={seed})")
    rng = random.Random(seed)
    out = tmp_path / "seg"
    kills = finished = 0
    mode: list[str] = []
    while kills < 20:
        assert kills + finished < 40, f"seed {seed}: too many runs finished before their kill"
        before = _identity(out / MANIFEST)
        jobs = rng.choice(["1", "1", "1", "2"])
        # A log per run: a worker that a SIGKILLed parent was still spawning reports its lost
        # parent (multiprocessing's own EOFError, before any gbuftools code runs) after the kill,
        # and through a shared log that text would land in the next run's.
        log = tmp_path / f"stderr-{kills + finished}"
        proc = start(segment_args(capture, out, *mode, "--jobs", jobs), log)
        # Random moments of the run proper: from the run's first manifest write (before its
        # staging folder, journal and kernels) to its last frames and compaction.
        wait_for(lambda old=before: _identity(out / MANIFEST) not in (None, old), proc)  # type: ignore[misc]
        time.sleep(rng.uniform(0.0, 0.3))
        sig = rng.choice([signal.SIGKILL, signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
        code = kill(proc, sig) if proc.poll() is None else proc.returncode
        manifest = json.loads((out / MANIFEST).read_text()) if (out / MANIFEST).exists() else {}
        err = log.read_text()
        if manifest.get("complete"):
            # The run was over (outputs complete) before the signal; a signal while the
            # interpreter exits is outside the run and not checked here.
            finished += 1
        else:
            kills += 1
            assert code == EXIT[sig], f"seed {seed}, --jobs {jobs}: exit {code}: {err}"
            assert "Traceback" not in err, f"seed {seed}, --jobs {jobs}: {err}"
        assert_valid(out)
        mode = ["--overwrite"] if manifest.get("complete") else ["--resume"]
    code, err = invoke(segment_args(capture, out, "--resume"))
    assert code == 0, f"seed {seed}: {err}"
    assert snapshot(out) == reference["segment"], f"seed {seed}"
    assert_clean(out)
    _say(capsys, f"seed {seed}: kills survived: {kills}; runs that finished before their kill: {finished}")


def test_a_url_output_sigkilled_mid_run_then_resumed_equals_an_uninterrupted_run(
        capture: Path, reference: dict[str, object], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A real process writing to a store (fsspec's dir:// over a local folder: not a local path
    to gbuftools) is SIGKILLed mid-run: every object at the URL is whole, the journal segments
    uploaded so far keep their frames, and --resume gives an uninterrupted run's files."""
    store = tmp_path / "store"
    store.mkdir()
    env = {"FSSPEC_DIR_PATH": str(store), "FSSPEC_DIR_TARGET_PROTOCOL": "file",
           "GBUFTOOLS_CHECKPOINT_SECONDS": "0"}  # a journal segment uploaded per frame
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    out = store / "seg"
    args = ["segment", str(capture), "-p", "unreal-gbuffer", "-r", str(RULES), "-o", "dir://seg", "--jobs", "1"]
    segments = lambda: sorted(out.glob(f"{JOURNAL}.*")) if out.is_dir() else []  # noqa: E731
    proc = start(args, tmp_path / "stderr")
    assert wait_for(lambda: len(segments()) >= 3, proc), "the run ended before 3 journal segments were uploaded"
    assert kill(proc, signal.SIGKILL) == -signal.SIGKILL
    assert not (out / MANIFEST).exists() or not json.loads((out / MANIFEST).read_text())["complete"]
    # Whole files only: every frame's PNGs read back, no upload is left under its final name.
    pngs = sorted(out.glob("f*.png"))
    assert pngs and all(next(iter(read_image_file(p).channels.values())).shape == (180, 320) for p in pngs)
    import fsspec.config

    monkeypatch.setitem(fsspec.config.conf, "dir", {"path": str(store), "target_protocol": "file"})
    code, err = invoke(["-v", *args[:-2], "--resume", "--jobs", "1"])
    assert code == 0, err
    kept = int(err.split("resume: ")[1].split(" of ")[0])
    assert kept >= 2, err  # the frames of the segments uploaded before the kill
    assert snapshot(out) == reference["segment"]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
