"""Boundary F-measure: counts and scores, the report and gates around them, and the sample capture."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gbuftools.cli import cli
from gbuftools.errors import GateError
from gbuftools.gates import Metric, compare, fail_under, parse_gate, parse_metric
from gbuftools.metrics import BoundaryCounts, Confusion, boundary_counts
from gbuftools.pipeline import evaluate_dir, frame_truth, open_capture, rules_channels, segment_dir
from gbuftools.profiles import load_profile
from gbuftools.report import FrameResult, Report
from gbuftools.rules import load_rules

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
NAMES = ("unlabelled", "a", "b", "never")


def counts(rows: list[list[int]], tolerance: int = 2) -> BoundaryCounts:
    return BoundaryCounts(np.array(rows, np.int64), NAMES, tolerance)


def test_scores_by_hand() -> None:
    b = counts([[0, 0, 0, 0], [3, 4, 2, 5], [0, 2, 0, 3], [0, 0, 0, 0]])
    assert b.precision(1) == 3 / 4 and b.recall(1) == 2 / 5
    assert b.f(1) == pytest.approx(2 * 0.75 * 0.4 / 1.15)
    assert b.f(2) == 0.0  # boundaries on both sides, none near the other: a real 0
    assert math.isnan(b.f(3)) and math.isnan(b.precision(3))  # no boundary anywhere: undefined
    assert b.mean_f((1, 2, 3)) == pytest.approx(b.f(1) / 2)
    assert b.class_scores(1) == {"boundary_f": b.f(1), "boundary_precision": 0.75, "boundary_recall": 0.4}


def test_adding_adds_counts_and_refuses_other_classes_or_tolerances() -> None:
    a = counts([[0, 0, 0, 0], [1, 2, 3, 4], [0, 1, 0, 1], [0, 0, 0, 0]])
    assert np.array_equal((a + a).counts, 2 * a.counts)
    with pytest.raises(ValueError, match="tolerance"):
        a + counts(a.counts.tolist(), tolerance=1)
    with pytest.raises(ValueError, match="different classes"):
        a + BoundaryCounts(a.counts, ("unlabelled", "a", "b", "other"), 2)
    with pytest.raises(ValueError, match="int64 of shape"):
        BoundaryCounts(np.zeros((4, 3), np.int64), NAMES, 2)


def test_the_sum_of_frames_is_the_count_of_the_frames_side_by_side() -> None:
    # Frames side by side with an ignored column between them count as the two frames do:
    # ignored pixels cut a frame off from its neighbour, as the image border does.
    rng = np.random.default_rng(3)
    ids = (0, 4, 8, 15)
    maps = [(np.array(ids, np.uint16)[rng.integers(0, 4, (9, 13))], rng.integers(-1, 4, (9, 13)).astype(np.int32))
            for _ in range(2)]
    parts = [boundary_counts(p, t, class_ids=ids, names=NAMES, tolerance=2) for p, t in maps]
    gap = np.full((9, 1), -1, np.int32)
    joined = boundary_counts(np.hstack([maps[0][0], np.zeros((9, 1), np.uint16), maps[1][0]]),
                             np.hstack([maps[0][1], gap, maps[1][1]]), class_ids=ids, names=NAMES, tolerance=2)
    # A disk of 2 px reaches across the 1-px gap, so matches are compared at 1 px over a 2-px gap.
    assert np.array_equal((parts[0] + parts[1]).counts[:, [1, 3]], joined.counts[:, [1, 3]])
    near = [boundary_counts(p, t, class_ids=ids, names=NAMES, tolerance=1) for p, t in maps]
    joined_near = boundary_counts(np.hstack([maps[0][0], np.zeros((9, 2), np.uint16), maps[1][0]]),
                                  np.hstack([maps[0][1], np.full((9, 2), -1, np.int32), maps[1][1]]),
                                  class_ids=ids, names=NAMES, tolerance=1)
    assert np.array_equal((near[0] + near[1]).counts, joined_near.counts)


def sample_report() -> Report:
    conf = Confusion(np.array([[3, 1, 0, 0], [2, 5, 1, 0], [0, 3, 4, 0], [0, 0, 0, 0]], np.int64), NAMES, 2)
    b1 = counts([[1, 2, 1, 2], [3, 4, 2, 5], [0, 2, 0, 3], [0, 0, 0, 0]])
    b2 = counts([[0, 0, 0, 0], [4, 4, 4, 4], [1, 1, 1, 1], [0, 0, 0, 0]])
    return Report((FrameResult("0001", conf, {"read": 0.5}, b1), FrameResult("0002", conf, {}, b2)), NAMES,
                  (0, 4, 8, 15), (1, 2, 3), {"id": "p"}, {"id": "r"}, {"capture": "x"})


def test_report_scores_round_trip_through_json() -> None:
    r = sample_report()
    doc = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert doc["format_version"] == 1
    assert doc["boundary"]["tolerance"] == 2 and doc["boundary"]["counts"] == r.boundary.counts.tolist()
    a = doc["summary"]["classes"]["a"]
    assert a["boundary_precision"] == 7 / 8 and a["boundary_recall"] == 6 / 9
    assert a["boundary_f"] == pytest.approx(2 * (7 / 8) * (6 / 9) / (7 / 8 + 6 / 9))
    assert doc["summary"]["classes"]["never"]["boundary_f"] is None
    assert doc["summary"]["mean_boundary_f"] == pytest.approx(r.boundary.mean_f((1, 2, 3)))
    assert doc["frames"][1]["classes"]["a"]["boundary_f"] == 1.0
    back = Report.from_dict(doc)
    for got, want in zip(back.frames, r.frames, strict=True):
        assert got.boundary is not None and want.boundary is not None
        assert np.array_equal(got.boundary.counts, want.boundary.counts) and got.boundary.tolerance == 2
    assert back.to_dict() == doc


def test_a_report_without_boundary_counts_reads_back_and_says_so_at_its_gates() -> None:
    r = sample_report()
    old = Report(tuple(FrameResult(f.frame, f.confusion, f.timing) for f in r.frames), *(
        getattr(r, k) for k in ("class_names", "class_ids", "scored", "profile", "rules", "inputs")))
    doc = json.loads(json.dumps(old.to_dict()))
    assert "boundary" not in doc and "boundary_f" not in doc["summary"]["classes"]["a"]
    back = Report.from_dict(doc)  # a format_version 1 document from before boundary F
    assert back.boundary is None and back.to_dict() == doc
    with pytest.raises(GateError, match="no boundary scores"):
        fail_under(back, [parse_gate("mean_boundary_f=0.5", "--fail-under")])
    # Comparing with an old baseline leaves boundary F out rather than failing.
    result = compare(back, r, [parse_gate("mean_iou=0.1", "--max-drop")])
    assert "boundary_f" not in result.classes["a"] and "mean_boundary_f" not in result.frames[0]
    result = compare(r, r, [parse_gate("class:a.boundary_f=0.0", "--max-drop")])
    assert result.passed and result.classes["a"]["boundary_f"]["drop"] == 0.0
    assert result.frames[0]["mean_boundary_f"]["drop"] == 0.0


def test_gates_read_boundary_f() -> None:
    r = sample_report()
    assert parse_metric("mean_boundary_f") == Metric("mean_boundary_f")
    assert parse_metric("class:a.boundary_f") == Metric("boundary_f", "a")
    assert Metric("boundary_f", "a").value(r) == r.summary()["classes"]["a"]["boundary_f"]
    assert Metric("mean_boundary_f").value(r) == r.summary()["mean_boundary_f"]
    f_a = r.summary()["classes"]["a"]["boundary_f"]
    results = fail_under(r, [parse_gate(f"class:a.boundary_f={f_a - 0.01}", "--fail-under"),
                             parse_gate(f"class:a.boundary_f={f_a + 0.01}", "--fail-under"),
                             parse_gate("class:never.boundary_f=0", "--fail-under")])
    assert [g.passed for g in results] == [True, False, False]  # undefined fails its gate
    with pytest.raises(GateError, match="boundary_f"):
        parse_metric("class:a.boundary_g")


# --- the sample capture --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sample() -> Report:
    return evaluate_dir(GBUFFER, profile="unreal-gbuffer", rules=load_rules(RULES))


def test_sample_capture_boundary_f_is_in_zero_one_for_every_class(sample: Report) -> None:
    s = sample.summary()
    assert s["boundary_tolerance"] == 2
    for name, c in s["classes"].items():
        assert 0 < c["boundary_f"] <= 1, name
        assert 0 < c["boundary_precision"] <= 1 and 0 < c["boundary_recall"] <= 1
    # Scoring the same capture with a wider tolerance can only match more.
    wide = evaluate_dir(GBUFFER, profile="unreal-gbuffer", rules=load_rules(RULES), boundary_tolerance=5)
    assert np.all(wide.boundary.counts[:, [1, 3]] == sample.boundary.counts[:, [1, 3]])
    assert np.all(wide.boundary.counts[:, [0, 2]] >= sample.boundary.counts[:, [0, 2]])
    none = evaluate_dir(GBUFFER, profile="unreal-gbuffer", rules=load_rules(RULES), boundary_tolerance=None)
    assert none.boundary is None and "mean_boundary_f" not in none.summary()


def test_prediction_equal_to_truth_scores_one(tmp_path: Path) -> None:
    # The rules' own label maps, written as label images, are the ground truth.
    rules, profile = load_rules(RULES), load_profile("unreal-gbuffer")
    segment_dir(GBUFFER, tmp_path / "labels", profile=profile, rules=rules)
    report = evaluate_dir(GBUFFER, profile=profile, rules=rules, gt_dir=tmp_path / "labels", boundary_tolerance=0)
    s = report.summary()
    assert s["pixel_accuracy"] == 1.0
    for name, c in s["classes"].items():
        assert c["boundary_f"] == 1.0, name
    assert report.boundary.counts[1:, 1].min() > 0  # every class has boundary pixels to match


def test_a_mask_moved_by_one_pixel_matches_only_with_tolerance() -> None:
    rules, profile = load_rules(RULES), load_profile("unreal-gbuffer")
    cap = open_capture(GBUFFER, profile, channels=rules_channels(rules, gt_dir=None))
    truth = frame_truth(cap.read(cap.frames[0]), rules, None)
    crate = truth == 3
    assert crate.sum() > 100
    # The real crate mask on a canvas with a margin, so the move never meets the image border.
    canvas = np.zeros((truth.shape[0] + 6, truth.shape[1] + 6), np.int32)
    canvas[3:-3, 3:-3] = crate
    moved = np.zeros_like(canvas)
    moved[3:-3, 4:-2] = crate
    ids = (0, 3)
    scores = [boundary_counts(moved.astype(np.uint16) * 3, canvas, class_ids=ids, names=("unlabelled", "crate"),
                              tolerance=t).f(1) for t in range(4)]
    assert scores[0] < 1 and scores[1:] == [1.0, 1.0, 1.0]


def test_evaluate_cli_shows_boundary_f_and_gates_on_it(tmp_path: Path, sample: Report) -> None:
    runner = CliRunner()
    result = runner.invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                                 "--boundary-tolerance", "1", "--fail-under", "mean_boundary_f=0.5",
                                 "--fail-under", "class:crate.boundary_f=0.999999"])
    assert result.exit_code == 1, result.output  # crate's boundary F is below 1 at 1 px
    assert "boundary F (1 px)" in result.stdout and "mean bF" in result.stdout
    assert "class:crate.boundary_f" in result.stdout
    bad = runner.invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                              "--boundary-tolerance", "-1"])
    assert bad.exit_code == 2 and "--boundary-tolerance" in bad.stderr
    out = tmp_path / "r.json"
    assert runner.invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                               "-o", str(out)]).exit_code == 0
    doc = json.loads(out.read_text())
    assert doc["boundary"]["tolerance"] == 2
    want = sample.summary()["classes"]
    assert {n: c["boundary_f"] for n, c in doc["summary"]["classes"].items()} == {
        n: c["boundary_f"] for n, c in want.items()}
