"""--jobs: worker processes give one process's report and files, in frame order, a few frames at a time."""

from __future__ import annotations

import concurrent.futures
import itertools
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner

from gbuftools._cores import cores
from gbuftools.cli import cli
from gbuftools.manifest import MANIFEST, without_timing
from gbuftools.pipeline import (
    MIN_FRAMES_PER_JOB,
    _frame_task,
    _worker_init,
    evaluate_dir,
    open_capture,
    ordered_window,
    resolve_jobs,
)
from gbuftools.rules import load_rules

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
pytestmark = pytest.mark.slow


def _without_timing(doc: dict) -> dict:
    doc = json.loads(json.dumps(doc))
    doc.pop("timing")
    for frame in doc["frames"]:
        frame.pop("timing")
    return doc


def test_two_processes_give_the_report_of_one(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(GBUFFER, capture)
    broken = capture / "frame0012" / "GBufferB.png"
    broken.write_bytes(broken.read_bytes()[:100])
    rules = load_rules(RULES)
    one = evaluate_dir(capture, profile="unreal-gbuffer", rules=rules, jobs=1)
    two = evaluate_dir(capture, profile="unreal-gbuffer", rules=rules, jobs=2)
    assert _without_timing(one.to_dict()) == _without_timing(two.to_dict())
    assert [f.frame for f in two.frames] == ["frame0000", "frame0024"] and two.failed[0][0] == "frame0012"


def test_cli_jobs(tmp_path: Path) -> None:
    outs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"r{jobs}.json"
        result = CliRunner().invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                                          "--jobs", jobs, "-o", str(out)])
        assert result.exit_code == 0, result.stderr
        outs.append(_without_timing(json.loads(out.read_text())))
    assert outs[0] == outs[1]
    result = CliRunner().invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                                      "--jobs", "0"])
    assert result.exit_code == 2 and "--jobs" in result.stderr


def test_default_jobs_and_threads_per_worker(monkeypatch: pytest.MonkeyPatch) -> None:
    cap = open_capture(GBUFFER, "unreal-gbuffer")
    # Three frames do not repay starting workers; an explicit count is taken as given.
    assert resolve_jobs(None, cap) == 1 and resolve_jobs(3, cap) == 3
    assert MIN_FRAMES_PER_JOB * cores() > len(cap.frames)
    with pytest.raises(ValueError, match="positive"):
        resolve_jobs(0, cap)
    # A worker's kernels and EXR reads get cores // jobs threads, so jobs x threads <= cores.
    monkeypatch.setenv("NUMBA_NUM_THREADS", "99")
    monkeypatch.setenv("GBUFTOOLS_IO_THREADS", "99")
    _worker_init(cap, ("score", load_rules(RULES), None, None), 1, _frame_task, os.getppid())
    assert os.environ["NUMBA_NUM_THREADS"] == "1" and os.environ["GBUFTOOLS_IO_THREADS"] == "1"


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs a CPU affinity mask to narrow")
def test_defaults_count_the_cpus_this_process_may_use_not_the_machine() -> None:
    # A process pinned to one CPU (a Slurm job or container given 1 of the machine's cores) gets
    # one worker, one worker thread and one EXR thread, where os.cpu_count() counts them all.
    probe = """
import os, dataclasses
os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
from gbuftools.io.exr import io_threads
from gbuftools.pipeline import MIN_FRAMES_PER_JOB, open_capture, resolve_jobs
cap = open_capture(CAPTURE, "unreal-gbuffer")
many = dataclasses.replace(cap, frames=cap.frames * MIN_FRAMES_PER_JOB * os.cpu_count())
print(resolve_jobs(None, many), io_threads(), os.cpu_count())
""".replace("CAPTURE", repr(str(GBUFFER)))
    env = {k: v for k, v in os.environ.items() if k not in ("GBUFTOOLS_IO_THREADS", "NUMBA_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, check=True)
    jobs, io, machine = map(int, out.stdout.split())
    assert (jobs, io) == (1, 1) and machine >= 2


@pytest.mark.parametrize("command", [["decode"], ["segment", "-r", str(RULES)]], ids=["decode", "segment"])
def test_written_files_are_byte_identical_at_any_jobs(command: list[str], tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(GBUFFER, capture)
    broken = capture / "frame0012" / "GBufferB.png"
    broken.write_bytes(broken.read_bytes()[:100])
    contents = []
    for jobs in ("1", "2"):
        out = tmp_path / f"out{jobs}"
        result = CliRunner().invoke(cli, [command[0], str(capture), "-p", "unreal-gbuffer", *command[1:],
                                          "--jobs", jobs, "-o", str(out)])
        assert result.exit_code == 5 and "frame0012" in result.stderr, result.stderr
        # The run's manifest differs only in its timing fields.
        manifest = without_timing(json.loads((out / MANIFEST).read_text()))
        contents.append({p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.name != MANIFEST}
                        | {MANIFEST: manifest})
    assert contents[0] == contents[1] and contents[0]
    assert not any(name.startswith("frame0012") for name in contents[0])


def test_export_files_are_byte_identical_at_any_jobs(tmp_path: Path) -> None:
    contents = []
    for jobs in ("1", "2"):
        out = tmp_path / f"export{jobs}"
        result = CliRunner().invoke(cli, ["export", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                                          "--format", "ids,voc,cityscapes,coco,coco-panoptic,yolo-seg",
                                          "--jobs", jobs, "-o", str(out)])
        assert result.exit_code == 0, result.stderr
        contents.append({str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()})
    assert contents[0] == contents[1] and len(contents[0]) > 20


def test_fit_scores_are_the_same_at_any_jobs(tmp_path: Path) -> None:
    from gbuftools.fit import fit_rules

    classes = (("foliage", (1, 2)), ("metal", (3,)), ("crate", (4,)))
    one, two = (fit_rules(GBUFFER, profile="unreal-gbuffer", classes=classes, gt="stencil", jobs=j) for j in (1, 2))
    assert one.text.split("format =", 1)[1] == two.text.split("format =", 1)[1]
    for split in ("train", "held_out"):
        assert one.scores[split].counts.tolist() == two.scores[split].counts.tolist()


class _CountingPool:
    """A thread pool that counts the tasks submitted to it and run by it."""

    def __init__(self, pool: concurrent.futures.ThreadPoolExecutor) -> None:
        self.pool, self.submitted, self.ran = pool, 0, 0

    def submit(self, fn: Callable[[int], int], i: int) -> concurrent.futures.Future[int]:
        self.submitted += 1

        def run() -> int:
            self.ran += 1
            return fn(i)

        return self.pool.submit(run)


def test_worker_queue_holds_a_few_frames_per_worker_however_long_the_capture() -> None:
    # 10 000 frames on 2 workers: at every result at most the window is submitted ahead of it,
    # results come in frame order, and a run stopped early runs nothing more than its window.
    with concurrent.futures.ThreadPoolExecutor(2) as threads:
        pool = _CountingPool(threads)
        results = []
        for k, value in enumerate(ordered_window(pool, lambda i: i * i, 10_000, 4), start=1):
            assert pool.submitted <= k + 4
            results.append(value)
        assert results == [i * i for i in range(10_000)]
        pool = _CountingPool(threads)
        gen = ordered_window(pool, lambda i: time.sleep(0.001) or i, 10_000, 4)
        assert list(itertools.islice(gen, 10)) == list(range(10))
        gen.close()
    assert pool.submitted <= 14 and pool.ran <= 14


def test_fit_scores_and_rules_are_the_same_at_any_jobs(tmp_path: Path) -> None:
    # fit's scoring of the train and held-out frames runs in worker processes; sampling and the
    # fit stay in this process, so the rules and every score are equal.
    from gbuftools.fit import fit_rules

    runs = [fit_rules(GBUFFER, profile="unreal-gbuffer", gt="stencil", classes=[("foliage", (1, 2)), ("metal", (3,))],
                      jobs=jobs) for jobs in (1, 2)]
    # The rules' text differs only in its header's timestamp.
    assert [tomllib.loads(r.text) for r in runs[:1]] == [tomllib.loads(r.text) for r in runs[1:]]
    assert {k: v.counts.tolist() for k, v in runs[0].scores.items() if v is not None} == \
        {k: v.counts.tolist() for k, v in runs[1].scores.items() if v is not None}
