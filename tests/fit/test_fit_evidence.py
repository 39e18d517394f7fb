"""Evidence for gbuf fit on the overlap scene: a union of boxes beats one box on held-out frames,
base colour separates further, and the written rules score the same through gbuf evaluate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gbuftools.fit import fit_rules
from gbuftools.fit.scenes import SCENE_CLASSES
from gbuftools.pipeline import evaluate_dir
from gbuftools.rules import load_rules

RMS = ("roughness", "metallic", "specular")
WITH_COLOR = (*RMS, "base_color.r", "base_color.g", "base_color.b")
FOLIAGE = 1


@pytest.fixture(scope="module")
def fits(overlap_capture: Path) -> dict[str, object]:
    common = {"profile": "unreal-gbuffer", "classes": SCENE_CLASSES, "gt": "stencil", "holdout": 0.25, "seed": 0}
    return {
        "union": fit_rules(overlap_capture, **common),
        "single": fit_rules(overlap_capture, method="single-box", **common),
        "one_leaf": fit_rules(overlap_capture, max_boxes=1, **common),
        "color": fit_rules(overlap_capture, channels=WITH_COLOR, **common),
    }


def test_holdout_is_whole_frames_and_the_same_for_every_fit(fits: dict) -> None:
    union = fits["union"]
    assert len(union.held_out_frames) == 2 and len(union.train_frames) == 6
    assert not set(union.held_out_frames) & set(union.train_frames)
    assert {f.held_out_frames for f in fits.values()} == {union.held_out_frames}


def test_union_of_boxes_beats_the_best_single_box_on_held_out_frames(fits: dict) -> None:
    union, single, one_leaf = fits["union"], fits["single"], fits["one_leaf"]
    held = {k: fits[k].scores["held_out"].iou(FOLIAGE) for k in ("union", "single", "one_leaf")}
    # Measured on this scene (README, "Fitting rules"): union 0.83, best single box 0.62, one leaf 0.49.
    assert held["union"] > max(held["single"], held["one_leaf"]) + 0.1, held
    assert len(union.rules.classes[0].boxes) >= 2
    assert all(len(c.boxes) <= 1 for c in single.rules.classes + one_leaf.rules.classes)
    # The boxes each keep the precision asked for, so the union's held-out precision stays high.
    assert union.scores["held_out"].precision(FOLIAGE) > 0.9


def test_base_color_components_separate_the_classes_further(fits: dict) -> None:
    rms, color = fits["union"].scores["held_out"], fits["color"].scores["held_out"]
    assert color.iou(FOLIAGE) > rms.iou(FOLIAGE) + 0.03, (color.iou(FOLIAGE), rms.iou(FOLIAGE))
    assert color.mean_iou((1, 2, 3)) > rms.mean_iou((1, 2, 3))
    refs = {ref for c in fits["color"].rules.classes for b in c.boxes for ref, _, _ in b.bounds}
    assert refs & {"base_color.r", "base_color.g", "base_color.b"}


def test_written_rules_score_the_same_through_evaluate(fits: dict, overlap_capture: Path, tmp_path: Path) -> None:
    union = fits["union"]
    path = tmp_path / "fitted.toml"
    path.write_text(union.text)
    rules = load_rules(path)
    assert [[b.bounds for b in c.boxes] for c in rules.classes] == \
        [[b.bounds for b in c.boxes] for c in union.rules.classes]
    assert rules.digest == union.rules.digest
    report = evaluate_dir(overlap_capture, profile="unreal-gbuffer", rules=rules)
    held = [f for f in report.frames if f.frame in union.held_out_frames]
    total = held[0].confusion
    for f in held[1:]:
        total = total + f.confusion
    assert np.array_equal(total.counts, union.scores["held_out"].counts)


def test_bounds_sit_on_stored_codes_and_read_short(fits: dict) -> None:
    codes = np.arange(256, dtype=np.float64) / 255
    for c in fits["union"].rules.classes:
        for b in c.boxes:
            for ref, lo, hi in b.bounds:
                assert ref in RMS
                # Each bound is a short decimal, and it selects a run of 8-bit codes that
                # the tree's split also selects: at most 4 decimals for 1/255 steps.
                assert len(repr(lo)) <= 6 and len(repr(hi)) <= 6, (ref, lo, hi)
                sel = (codes.astype(np.float32) >= np.float32(lo)) & (codes.astype(np.float32) <= np.float32(hi))
                assert sel.any(), (ref, lo, hi)


def test_fit_is_deterministic_for_a_seed(overlap_capture: Path, fits: dict) -> None:
    again = fit_rules(overlap_capture, profile="unreal-gbuffer", classes=SCENE_CLASSES, gt="stencil")
    assert again.rules.digest == fits["union"].rules.digest
