"""Regression gates: compare's per-class and per-frame drops, exit codes, JSON and JUnit output."""

from __future__ import annotations

import json
import math
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from click.testing import CliRunner

from gbuftools.cli import cli
from gbuftools.errors import GateError
from gbuftools.gates import Metric, compare, fail_under, load_report, parse_gate
from gbuftools.report import Report

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The sample scene scored by its hand-tuned rules (baseline) and by the cross-engine
    rules (candidate), whose foliage IoU is lower and crate IoU higher."""
    folder = tmp_path_factory.mktemp("reports")
    paths = []
    for name in ("sample_scene", "cross_engine"):
        out = folder / f"{name}.json"
        code, _, err = run("evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r",
                           str(ROOT / "examples" / "rules" / f"{name}.toml"), "-o", str(out))
        assert code == 0, err
        paths.append(out)
    return paths[0], paths[1]


def test_metrics_read_the_report_summary(reports: tuple[Path, Path]) -> None:
    report = load_report(reports[0])
    summary = report.summary()
    assert Metric("mean_iou").value(report) == summary["mean_iou"]
    assert Metric("pixel_accuracy").value(report) == summary["pixel_accuracy"]
    for m in ("iou", "dice", "precision", "recall"):
        assert Metric(m, "foliage").value(report) == summary["classes"]["foliage"][m]


def test_compare_measures_each_drop_and_gates_on_it(reports: tuple[Path, Path]) -> None:
    base, cand = (load_report(p) for p in reports)
    drop = base.summary()["classes"]["foliage"]["iou"] - cand.summary()["classes"]["foliage"]["iou"]
    assert drop > 0.01
    result = compare(base, cand, [parse_gate(f"class:foliage.iou={drop / 2}", "--max-drop"),
                                  parse_gate(f"class:foliage.iou={drop * 2}", "--max-drop")])
    assert [g.passed for g in result.gates] == [False, True]
    assert result.classes["foliage"]["iou"]["drop"] == pytest.approx(drop)
    assert result.classes["crate"]["iou"]["drop"] < 0  # the candidate got better there
    assert {f["frame"] for f in result.frames} == {f.frame for f in base.frames}
    drops = [f["pixel_accuracy"]["drop"] for f in result.frames]
    assert drops == sorted(drops, reverse=True)


def test_an_undefined_score_fails_its_gate(reports: tuple[Path, Path]) -> None:
    report = load_report(reports[0])
    empty = Report(report.frames[:0], report.class_names, report.class_ids, report.scored, report.profile,
                   report.rules, report.inputs)
    (result,) = fail_under(empty, [parse_gate("mean_iou=0.1", "--fail-under")])
    assert math.isnan(result.value) and not result.passed and "undefined" in result.message


def test_compare_cli_exit_codes_json_and_junit(reports: tuple[Path, Path], tmp_path: Path) -> None:
    base, cand = map(str, reports)
    code, out, _ = run("compare", base, cand, "--max-drop", "mean_iou=0.5")
    assert code == 0 and "PASS" in out and "foliage" in out
    junit = tmp_path / "gates.xml"
    code, out, _ = run("compare", base, cand, "--max-drop", "class:foliage.iou=0.001",
                       "--max-drop", "mean_iou=0.5", "--json", "--junit", str(junit))
    assert code == 1
    doc = json.loads(out)
    assert doc["passed"] is False and [g["passed"] for g in doc["gates"]] == [False, True]
    suite = ET.parse(junit).getroot().find("testsuite")
    cases = suite.findall("testcase")
    assert [c.get("name") for c in cases] == ["class:foliage.iou", "mean_iou"]
    assert suite.get("failures") == "1" and cases[0].find("failure") is not None and cases[1].find("failure") is None
    code, _, err = run("compare", base, cand, "--junit", str(junit))
    assert code == 3 and "--overwrite" in err


@pytest.mark.parametrize(("gate", "needle"), [("mean_iou", "METRIC=VALUE"), ("mean_iou=x", "not a number"),
                                              ("mean_iou=2", "[0, 1]"), ("miou=0.5", "unknown metric"),
                                              ("class:foliage.f1=0.5", "unknown metric")])
def test_malformed_gates_are_usage_errors(reports: tuple[Path, Path], gate: str, needle: str) -> None:
    code, _, err = run("compare", *map(str, reports), "--max-drop", gate)
    assert code == 2 and needle in err


def test_bad_inputs_name_the_file_or_class(reports: tuple[Path, Path], tmp_path: Path) -> None:
    code, _, err = run("compare", *map(str, reports), "--max-drop", "class:trees.iou=0.1")
    assert code == 3 and "no class 'trees'" in err and "foliage" in err
    junk = tmp_path / "junk.json"
    junk.write_text('{"format": "something else"}')
    code, _, err = run("compare", str(junk), str(reports[1]))
    assert code == 3 and "junk.json" in err and "not a gbuftools report" in err
    junk.write_bytes(b"\xff\x00")
    code, _, err = run("compare", str(junk), str(reports[1]))
    assert code == 3 and "not a JSON report" in err
    with pytest.raises(GateError, match="cannot read"):
        load_report(tmp_path / "missing.json")


def test_evaluate_gates_exit_codes_and_junit(tmp_path: Path) -> None:
    rules = str(ROOT / "examples" / "rules" / "sample_scene.toml")
    base = ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", rules]
    code, out, _ = run(*base, "--fail-under", "mean_iou=0.9", "--fail-under", "class:foliage.iou=0.9")
    assert code == 0 and out.count("PASS") == 2
    junit = tmp_path / "evaluate.xml"
    code, out, _ = run(*base, "--fail-under", "class:crate.iou=0.99", "--json", "--junit", str(junit))
    assert code == 1
    doc = json.loads(out)
    assert doc["format"] == "gbuftools-report" and doc["gates"][0]["passed"] is False
    assert doc["gates"][0]["value"] == doc["summary"]["classes"]["crate"]["iou"]
    case = ET.parse(junit).getroot().find("testsuite/testcase")
    assert case.get("name") == "class:crate.iou" and case.find("failure") is not None
    # Gates are checked before any frame is read: a typo costs nothing and exits 2.
    code, _, err = run(*base, "--fail-under", "mean_iou=1.5")
    assert code == 2 and "[0, 1]" in err
    code, _, err = run(*base, "--junit", str(junit))
    assert code == 3 and "--overwrite" in err
    code, out, _ = run(*base, "--json")
    assert "gates" not in json.loads(out)
