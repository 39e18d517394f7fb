"""A frame that fails does not stop evaluate: it is reported and counted, and exit code 5 says so."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from click.testing import CliRunner

from gbuftools.cli import ExitCode, cli
from gbuftools.errors import CaptureError
from gbuftools.pipeline import evaluate_dir
from gbuftools.rules import load_rules

ROOT = Path(__file__).resolve().parents[2]
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"


@pytest.fixture
def capture(tmp_path: Path) -> Path:
    """The sample capture with frame0012's GBufferB truncated to 100 bytes."""
    cap = tmp_path / "cap"
    shutil.copytree(ROOT / "sample_dumps" / "unreal-gbuffer", cap)
    broken = cap / "frame0012" / "GBufferB.png"
    broken.write_bytes(broken.read_bytes()[:100])
    return cap


def test_the_other_frames_are_scored_and_the_failure_is_listed(capture: Path) -> None:
    report = evaluate_dir(capture, profile="unreal-gbuffer", rules=load_rules(RULES))
    assert [f.frame for f in report.frames] == ["frame0000", "frame0024"]
    (frame, error), = report.failed
    assert frame == "frame0012" and "GBufferB.png" in error
    whole = evaluate_dir(ROOT / "sample_dumps" / "unreal-gbuffer", profile="unreal-gbuffer", rules=load_rules(RULES))
    kept = [f for f in whole.frames if f.frame != "frame0012"]
    assert [f.confusion.counts.tolist() for f in report.frames] == [f.confusion.counts.tolist() for f in kept]
    with pytest.raises(CaptureError, match=r"GBufferB\.png"):
        evaluate_dir(capture, profile="unreal-gbuffer", rules=load_rules(RULES), fail_fast=True)


def test_cli_exit_codes_json_and_junit(capture: Path, tmp_path: Path) -> None:
    base = ["evaluate", str(capture), "-p", "unreal-gbuffer", "-r", str(RULES)]
    result = CliRunner().invoke(cli, base)
    assert result.exit_code == ExitCode.FRAMES_FAILED == 5
    assert "frame0012" in result.stderr and "GBufferB.png" in result.stderr
    assert "1 frame(s) failed" in result.stdout and "2 frame(s)" in result.stdout
    junit = tmp_path / "evaluate.xml"
    result = CliRunner().invoke(cli, [*base, "--json", "--junit", str(junit), "--fail-under", "mean_iou=0.5"])
    assert result.exit_code == 5  # a failed frame outranks passing gates
    doc = json.loads(result.stdout)
    assert [f["frame"] for f in doc["failed_frames"]] == ["frame0012"] and len(doc["frames"]) == 2
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}
    assert cases["frame0012"].find("failure") is not None and cases["mean_iou"].find("failure") is None
    result = CliRunner().invoke(cli, [*base, "--fail-fast"])
    assert result.exit_code == 3 and "GBufferB.png" in result.stderr
