"""evaluate --jobs: frames scored by worker processes give the report of one process, in frame order."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from gbuftools.cli import cli
from gbuftools.manifest import MANIFEST, without_timing
from gbuftools.pipeline import (
    MIN_FRAMES_PER_JOB,
    _frame_task,
    _worker_init,
    evaluate_dir,
    open_capture,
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
    assert MIN_FRAMES_PER_JOB * (os.cpu_count() or 1) > len(cap.frames)
    with pytest.raises(ValueError, match="positive"):
        resolve_jobs(0, cap)
    # A worker's kernels and EXR reads get cores // jobs threads, so jobs x threads <= cores.
    monkeypatch.setenv("NUMBA_NUM_THREADS", "99")
    monkeypatch.setenv("GBUFTOOLS_IO_THREADS", "99")
    _worker_init(cap, ("score", load_rules(RULES), None, None), 1, _frame_task, os.getppid())
    assert os.environ["NUMBA_NUM_THREADS"] == "1" and os.environ["GBUFTOOLS_IO_THREADS"] == "1"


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
