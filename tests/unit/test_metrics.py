"""Tests of gbuftools.metrics.Confusion scores and the gbuftools.report.Report JSON document."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gbuftools.classify import classify
from gbuftools.frame import Frame, FrameMeta
from gbuftools.metrics import Confusion
from gbuftools.report import FrameResult, Report
from gbuftools.rules import parse_rules

NAMES = ("unlabelled", "a", "b")
# rows = truth, columns = prediction
COUNTS = [[3, 1, 0],
          [2, 5, 1],
          [0, 3, 4]]


def conf(counts: list[list[int]] = COUNTS, names: tuple[str, ...] = NAMES, ignored: int = 0) -> Confusion:
    return Confusion(np.array(counts, dtype=np.int64), names, ignored)


# --- Confusion -----------------------------------------------------------------------------------

def test_counts_by_hand() -> None:
    c = conf()
    # a: column sum 9, row sum 8, diagonal 5
    assert (c.tp(1), c.fp(1), c.fn(1)) == (5, 4, 3)
    # b: column sum 5, row sum 7, diagonal 4
    assert (c.tp(2), c.fp(2), c.fn(2)) == (4, 1, 3)
    assert c.total == 19
    assert c.pixel_accuracy == pytest.approx(12 / 19)


def test_scores_by_hand() -> None:
    c = conf()
    assert c.iou(1) == pytest.approx(5 / 12)
    assert c.dice(1) == pytest.approx(10 / 17)
    assert c.precision(1) == pytest.approx(5 / 9)
    assert c.recall(1) == pytest.approx(5 / 8)
    assert c.iou(2) == pytest.approx(4 / 8)
    assert c.dice(2) == pytest.approx(8 / 12)
    assert c.precision(2) == pytest.approx(4 / 5)
    assert c.recall(2) == pytest.approx(4 / 7)
    assert c.class_scores(1) == {"iou": c.iou(1), "dice": c.dice(1), "precision": c.precision(1),
                                 "recall": c.recall(1), "tp": 5, "fp": 4, "fn": 3}


def test_mean_iou_by_hand() -> None:
    c = conf()
    assert c.mean_iou() == pytest.approx((5 / 12 + 4 / 8) / 2)
    # unlabelled: tp 3, fp 2, fn 1
    assert c.mean_iou((0, 1, 2)) == pytest.approx((3 / 6 + 5 / 12 + 4 / 8) / 3)
    assert c.mean_iou((2,)) == pytest.approx(0.5)


def test_class_absent_from_truth_and_prediction_is_nan_not_zero() -> None:
    c = conf([[3, 1, 0, 0], [2, 5, 1, 0], [0, 3, 4, 0], [0, 0, 0, 0]], (*NAMES, "c"))
    for score in (c.iou(3), c.dice(3), c.precision(3), c.recall(3)):
        assert math.isnan(score)
    assert (c.tp(3), c.fp(3), c.fn(3)) == (0, 0, 0)
    # mean_iou leaves the undefined class out instead of averaging in a 0
    assert c.mean_iou() == pytest.approx((5 / 12 + 4 / 8) / 2)


def test_class_only_predicted_scores_a_real_zero() -> None:
    # Predicted but absent from the truth: IoU and precision are defined (0); recall is not.
    c = conf([[3, 0, 2], [0, 4, 0], [0, 0, 0]])
    assert c.iou(2) == 0.0
    assert c.dice(2) == 0.0
    assert c.precision(2) == 0.0
    assert math.isnan(c.recall(2))
    assert c.mean_iou() == pytest.approx(0.5)


def test_mean_iou_with_no_defined_class_is_nan() -> None:
    c = conf([[7, 0, 0], [0, 0, 0], [0, 0, 0]])
    assert math.isnan(c.mean_iou())
    assert c.pixel_accuracy == 1.0


def test_empty_matrix_scores_are_nan() -> None:
    z = Confusion.zeros(NAMES)
    assert z.total == 0
    assert math.isnan(z.pixel_accuracy)
    assert math.isnan(z.mean_iou())
    assert math.isnan(z.iou(1))


def test_adding_adds_counts_and_ignored() -> None:
    s = conf(ignored=2) + conf([[1, 0, 0], [0, 1, 0], [0, 0, 1]], ignored=5)
    assert s.counts.tolist() == [[4, 1, 0], [2, 6, 1], [0, 3, 5]]
    assert s.ignored == 7
    assert s.names == NAMES


@pytest.mark.parametrize("other_names", [("unlabelled", "a", "c"), ("unlabelled", "b", "a"),
                                         ("unlabelled", "a")])
def test_adding_confusions_over_different_classes_raises(other_names: tuple[str, ...]) -> None:
    k = len(other_names)
    other = Confusion(np.eye(k, dtype=np.int64), other_names)
    with pytest.raises(ValueError, match="different classes"):
        conf() + other


def test_counts_must_be_int64_of_the_class_shape() -> None:
    with pytest.raises(ValueError, match="int64"):
        Confusion(np.array(COUNTS, dtype=np.int32), NAMES)
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        Confusion(np.zeros((2, 2), dtype=np.int64), NAMES)


# a + b on frames == confusion of the frames stacked into one ------------------------------------

RULES = parse_rules({"classes": [
    {"name": "a", "id": 1, "boxes": [{"roughness": [0.0, 0.5]}]},
    {"name": "b", "id": 2, "boxes": [{"roughness": [0.25, 1.0]}, {"metallic": [0.75, 1.0]}]},
]}, "metrics-test.toml")
GRID = st.integers(0, 4).map(lambda k: k / 4)


def frame_of(roughness: np.ndarray, metallic: np.ndarray, valid: np.ndarray) -> Frame:
    meta = FrameMeta("f", "test", "0" * 64, "test", "n/a", "cm", roughness.shape)
    return Frame("f", {"roughness": roughness, "metallic": metallic}, valid, meta)


@st.composite
def scored_frames(draw: st.DrawFn, h: int, w: int) -> tuple[Frame, np.ndarray]:
    planes = [draw(hnp.arrays(np.float32, (h, w), elements=GRID)) for _ in range(2)]
    valid = draw(hnp.arrays(np.bool_, (h, w)))
    truth = draw(hnp.arrays(np.int32, (h, w), elements=st.integers(-1, 2)))
    return frame_of(*planes, valid), truth


@st.composite
def frame_pairs(draw: st.DrawFn) -> tuple[tuple[Frame, np.ndarray], tuple[Frame, np.ndarray]]:
    w = draw(st.integers(1, 6))
    return (draw(scored_frames(draw(st.integers(1, 5)), w)),
            draw(scored_frames(draw(st.integers(1, 5)), w)))


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(frame_pairs())
def test_sum_of_frame_confusions_equals_confusion_of_stacked_frames(pair: Any) -> None:
    (fa, ta), (fb, tb) = pair
    _, ca = classify(fa, RULES, truth=ta)
    _, cb = classify(fb, RULES, truth=tb)
    stacked = frame_of(*(np.concatenate([fa.channels[n], fb.channels[n]]) for n in ("roughness", "metallic")),
                       np.concatenate([fa.valid, fb.valid]))
    _, cs = classify(stacked, RULES, truth=np.concatenate([ta, tb]))
    assert ca is not None and cb is not None and cs is not None
    total = ca + cb
    assert np.array_equal(total.counts, cs.counts)
    assert total.ignored == cs.ignored == int((ta == -1).sum() + (tb == -1).sum())
    assert total.total + total.ignored == ta.size + tb.size
    # The sum is order-independent.
    assert np.array_equal((cb + ca).counts, total.counts)


# --- Report --------------------------------------------------------------------------------------

RNAMES = ("unlabelled", "a", "b", "never")


def sample_report(scored: tuple[int, ...] = (1, 2, 3)) -> Report:
    f1 = Confusion(np.array([[3, 1, 0, 0], [2, 5, 1, 0], [0, 3, 4, 0], [0, 0, 0, 0]], np.int64), RNAMES, 2)
    f2 = Confusion(np.array([[1, 0, 0, 0], [0, 2, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]], np.int64), RNAMES, 0)
    return Report(
        frames=(FrameResult("0001", f1, {"read": 0.25, "decode": 0.5, "classify": 0.125}),
                FrameResult("0002", f2, {"read": 0.75, "decode": 0.5, "classify": 0.25,
                                                                "score": 0.0625, "write": 0.0625})),
        class_names=RNAMES, class_ids=(0, 4, 8, 15), scored=scored,
        profile={"id": "unreal-gbuffer", "digest": "ab" * 32, "options": {"gbufferc_alpha": "ao"}},
        rules={"id": "scene", "digest": "cd" * 32, "path": "scene.toml"},
        inputs={"capture": "dumps/x", "ground_truth": "channel stencil"},
    )


def test_report_total_is_the_sum_of_frames() -> None:
    r = sample_report()
    assert r.total.counts.tolist() == [[4, 1, 0, 0], [2, 7, 1, 0], [0, 4, 4, 0], [0, 0, 0, 0]]
    assert r.total.ignored == 2


def test_report_json_keys_are_stable() -> None:
    doc = sample_report().to_dict()
    assert doc["format"] == "gbuftools-report"
    assert doc["format_version"] == 1
    assert doc["writer"]["name"] == "gbuftools"
    summary = doc["summary"]
    assert summary["pixel_accuracy"] == pytest.approx(15 / 23)
    assert summary["mean_iou"] == pytest.approx((7 / 15 + 4 / 9) / 2)
    assert summary["pixels"] == 23
    assert summary["ignored_pixels"] == 2
    assert list(summary["classes"]) == ["a", "b", "never"]
    for scores in summary["classes"].values():
        assert {"id", "iou", "dice", "precision", "recall", "tp", "fp", "fn"} <= set(scores)
    assert summary["classes"]["a"]["id"] == 4
    assert (summary["classes"]["a"]["tp"], summary["classes"]["a"]["fp"],
            summary["classes"]["a"]["fn"]) == (7, 5, 3)
    assert [f["frame"] for f in doc["frames"]] == ["0001", "0002"]
    for f in doc["frames"]:
        assert {"frame", "pixel_accuracy", "classes", "confusion", "timing"} <= set(f)
    assert doc["frames"][1]["pixel_accuracy"] == pytest.approx(3 / 4)
    assert doc["frames"][1]["classes"]["b"]["recall"] == 0.0
    # A stage a frame did not time (no write) counts 0 for it in the mean.
    assert doc["timing"] == {"seconds_per_frame": {"read": 0.5, "decode": 0.5, "classify": 0.1875,
                                                   "score": 0.03125, "write": 0.03125},
                             "frames": 2, "frames_per_second": pytest.approx(1 / 1.25)}
    assert doc["confusion"]["rows"] == "truth"
    assert doc["confusion"]["columns"] == "prediction"
    assert doc["confusion"]["labels"] == list(RNAMES)
    assert doc["confusion"]["counts"] == sample_report().total.counts.tolist()
    assert doc["profile"]["digest"] == "ab" * 32
    assert doc["rules"]["id"] == "scene"


def test_undefined_scores_are_null_in_json_never_zero() -> None:
    r = sample_report()
    assert math.isnan(r.summary()["classes"]["never"]["iou"])  # Python keeps NaN
    text = json.dumps(r.to_dict(), allow_nan=False)  # JSON has no NaN: must not raise
    doc = json.loads(text)
    never = doc["summary"]["classes"]["never"]
    assert never["iou"] is None
    assert never["dice"] is None
    assert never["precision"] is None
    assert never["recall"] is None
    assert (never["tp"], never["fp"], never["fn"]) == (0, 0, 0)
    # frame 0002 predicts no b: precision undefined there, recall a real 0
    assert doc["frames"][1]["classes"]["b"]["precision"] is None
    assert doc["frames"][1]["classes"]["b"]["recall"] == 0


def test_report_of_no_frames_serialises() -> None:
    r = Report((), RNAMES, (0, 4, 8, 15), (1, 2, 3), {}, {}, {})
    doc = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert doc["summary"]["pixel_accuracy"] is None
    assert doc["summary"]["mean_iou"] is None
    assert doc["timing"]["seconds_per_frame"] == dict.fromkeys(("read", "decode", "classify", "score", "write"))
    assert doc["frames"] == []


@pytest.mark.parametrize("scored", [(1, 2, 3), (1,), (2, 3)])
def test_report_round_trips_through_json(scored: tuple[int, ...]) -> None:
    r = sample_report(scored)
    doc = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    back = Report.from_dict(doc)
    assert back.class_names == r.class_names
    assert back.class_ids == r.class_ids
    assert back.scored == scored
    assert [f.frame for f in back.frames] == ["0001", "0002"]
    for got, want in zip(back.frames, r.frames, strict=True):
        assert np.array_equal(got.confusion.counts, want.confusion.counts)
        assert got.confusion.ignored == want.confusion.ignored
        assert got.timing == want.timing
    assert np.array_equal(back.total.counts, r.total.counts)
    assert back.total.ignored == r.total.ignored
    assert back.summary()["mean_iou"] == pytest.approx(r.summary()["mean_iou"], nan_ok=True)
    assert back.to_dict() == doc


def test_scored_decides_mean_iou() -> None:
    assert sample_report((1,)).summary()["mean_iou"] == pytest.approx(7 / 15)
    assert sample_report((1, 2, 3)).summary()["mean_iou"] == pytest.approx((7 / 15 + 4 / 9) / 2)


def test_from_dict_rejects_other_documents() -> None:
    doc = sample_report().to_dict()
    with pytest.raises(ValueError, match="gbuftools-report"):
        Report.from_dict({**doc, "format_version": 2})
    with pytest.raises(ValueError, match="gbuftools-report"):
        Report.from_dict({**doc, "format": "gbuftools-rules"})
