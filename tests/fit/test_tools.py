"""Library tests of sampling, holdout, box search, the writer, and the explain/sensitivity/histogram/drift tools."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gbuftools.errors import FitError
from gbuftools.fit import fit_rules, parse_class, rules_text
from gbuftools.fit.boxes import Grid, decimal_bounds, inside, merge_boxes, snap_box
from gbuftools.fit.drift import drift
from gbuftools.fit.histogram import histograms
from gbuftools.fit.sampling import choose_holdout, sample_frame
from gbuftools.fit.sensitivity import sensitivity
from gbuftools.fit.snap import as_grid
from gbuftools.pipeline import evaluate_dir, open_capture
from gbuftools.rules import load_rules, parse_rules

ROOT = Path(__file__).resolve().parents[2]
DUMP = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
U8 = as_grid(np.arange(256) / 255)


def test_parse_class_values_and_ranges() -> None:
    assert parse_class("foliage=1,2,5-7") == ("foliage", (1, 2, 5, 6, 7))
    assert parse_class(" crate = 4 ") == ("crate", (4,))
    for bad in ("=1", "a=", "a=1-", "a=-1", "1a=2", "a=1,,2"):
        with pytest.raises(FitError):
            parse_class(bad)


def test_stratified_sampling_keeps_rare_classes_and_weights_add_up() -> None:
    rng = np.random.default_rng(1)
    truth = np.zeros((50, 40), np.int32)
    truth[:3, :5] = 2  # a rare class: 15 pixels
    truth[10:40] = 1
    truth[45:, :] = -1  # ignored
    valid = np.ones_like(truth, bool)
    valid[0, 0] = False
    values = rng.random((2, 50, 40)).astype(np.float32)
    v, t, w, counts = sample_frame(values, valid, truth, n_classes=2, per_class=100, rng=rng)
    expect = [int(((truth == k) & valid).sum()) for k in range(3)]
    assert counts.tolist() == expect
    assert [int((t == k).sum()) for k in range(3)] == [100, 100, 14]
    for k in range(3):
        assert math.isclose(float(w[t == k].sum()), expect[k])
    flat = values.reshape(2, -1).T
    # Every sample is a real pixel of its class with its own values.
    for row, cls in zip(v, t, strict=True):
        hits = np.flatnonzero((flat == row).all(1))
        assert hits.size and truth.reshape(-1)[hits[0]] == cls


def test_holdout_choice() -> None:
    ids = [f"f{i}" for i in range(8)]
    train, held = choose_holdout(ids, fraction=0.25, pattern=None, seed=3)
    assert len(held) == 2 and sorted(train + held) == sorted(ids)
    assert choose_holdout(ids, fraction=0.25, pattern=None, seed=3) == (train, held)
    assert len(choose_holdout(ids[:2], fraction=0.01, pattern=None, seed=0)[1]) == 1
    assert choose_holdout(ids[:1], fraction=0.5, pattern=None, seed=0) == (["f0"], [])
    assert choose_holdout(ids, fraction=0.0, pattern="f[67]", seed=0)[1] == ["f6", "f7"]
    with pytest.raises(FitError, match="matches every frame"):
        choose_holdout(ids, fraction=0.0, pattern="f*", seed=0)


def test_a_box_without_representable_values_can_never_match() -> None:
    grids = [Grid("roughness", U8, True)]
    # (0.5, 0.501] holds no k/255: 127/255 = 0.498, 128/255 = 0.50196.
    assert snap_box(np.array([0.5]), np.array([0.501]), grids) is None
    box = snap_box(np.array([0.4]), np.array([0.6]), grids)
    # The tree's region 0.4 < x <= 0.6 over the float32 codes, as sklearn compares them.
    admitted = np.flatnonzero((U8.astype(np.float64) > 0.4) & (U8.astype(np.float64) <= 0.6))
    assert box == ((int(admitted[0]), int(admitted[-1])),)
    ((ref, lo, hi),) = decimal_bounds(box, grids)
    assert ref == "roughness"
    assert np.array_equal(np.flatnonzero((np.float32(lo) <= U8) & (np.float32(hi) >= U8)), admitted)
    assert len(repr(lo)) <= 5 and len(repr(hi)) <= 5
    # Open sides at the end of the code range are left out of the box.
    assert decimal_bounds(snap_box(np.array([-np.inf]), np.array([np.inf]), grids), grids) == ()


def test_merged_boxes_select_exactly_the_union() -> None:
    grids = [Grid("roughness", U8, True), Grid("specular", U8, True)]
    a = ((10, 20), (30, 40))
    b = ((21, 35), (30, 40))
    c = ((10, 20), (50, 60))
    merged = merge_boxes([a, b, c])
    assert len(merged) == 2
    pts = np.stack(np.meshgrid(U8, U8, indexing="ij"), -1).reshape(-1, 2)
    refs = ["roughness", "specular"]

    def sel(boxes: list) -> np.ndarray:
        return np.any([inside(pts, decimal_bounds(x, grids), refs) for x in boxes], axis=0)

    assert np.array_equal(sel(merged), sel([a, b, c]))


def test_written_rules_round_trip_with_components_and_open_sides(tmp_path: Path) -> None:
    boxes = [(("base_color.g", 0.1, 0.35), ("roughness", 0.5, math.inf)), (("depth", 0.0, 1200.5),)]
    text = rules_text(rules_id="t", description="d", header=["a comment", "scores: none"],
                      classes=[{"name": "plant", "id": 7, "color": [1, 2, 3], "boxes": boxes}],
                      ground_truth={"channel": "stencil", "classes": {"plant": [1, 2]}})
    path = tmp_path / "t.toml"
    path.write_text(text)
    rules = load_rules(path)
    assert [b.bounds for b in rules.classes[0].boxes] == boxes
    assert rules.ground_truth is not None and rules.ground_truth.values == (("plant", (1, 2)),)
    assert parse_rules(tomllib.loads(text), "x").digest == rules.digest
    assert text.startswith("# a comment\n# scores: none\n")


# Text a TOML file can hold: any character but lone surrogates, which UTF-8 cannot encode.
_TEXT = st.text(st.characters(exclude_categories=("Cs",)), max_size=12)


@given(names=st.lists(_TEXT, min_size=1, max_size=3, unique=True), description=_TEXT, rules_id=_TEXT)
def test_written_rules_are_toml_for_any_class_name_and_text(names: list[str], description: str,
                                                             rules_id: str) -> None:
    # Class names reach the file as keys of [ground_truth.classes]; a name ending in a newline
    # once passed the bare-key test ("$" matches before a final newline), and DEL is legal in
    # JSON strings but not in TOML ones.
    text = rules_text(rules_id=rules_id, description=description, header=[],
                      classes=[{"name": n, "id": i + 1, "color": [1, 2, 3], "boxes": [(("roughness", 0.0, 0.5),)]}
                               for i, n in enumerate(names)],
                      ground_truth={"channel": "stencil", "classes": {n: [i + 1] for i, n in enumerate(names)}})
    doc = tomllib.loads(text)
    assert [c["name"] for c in doc["classes"]] == names
    assert list(doc["ground_truth"]["classes"]) == names
    assert (doc["id"], doc["description"]) == (rules_id, description)


def test_single_frame_fit_says_scores_are_training_scores(tmp_path: Path) -> None:
    import shutil

    one = tmp_path / "one"
    shutil.copytree(DUMP / "frame0000", one / "frame0000")
    result = fit_rules(one, profile="unreal-gbuffer", classes=[("metal", (3,))], gt="stencil")
    assert result.held_out_frames == () and result.scores["held_out"] is None
    assert any("no held-out frames" in n and "training score" in n for n in result.notes)
    assert "held-out frames (0): none" in result.text and "no held-out frames" in result.text


@pytest.fixture(scope="module")
def rules() -> object:
    return load_rules(RULES)


def test_sensitivity_matches_evaluate_on_the_moved_file(rules: object, tmp_path: Path) -> None:
    doc = sensitivity(DUMP, profile="unreal-gbuffer", rules=rules, steps=(1,))
    report = evaluate_dir(DUMP, profile="unreal-gbuffer", rules=rules)
    for name, iou in doc["baseline_iou"].items():
        assert iou == pytest.approx(report.summary()["classes"][name]["iou"], abs=1e-12)
    # foliage's specular upper bound 0.43 sits between codes 109 and 110; +1 code = 110/255.
    row = next(r for r in doc["bounds"] if r["class"] == "foliage" and r["channel"] == "specular"
               and r["side"] == "hi")
    moved = RULES.read_text().replace("specular = [0.28, 0.43]", f"specular = [0.28, {110 / 255!r}]")
    assert moved != RULES.read_text()
    path = tmp_path / "moved.toml"
    path.write_text(moved)
    again = evaluate_dir(DUMP, profile="unreal-gbuffer", rules=load_rules(path))
    assert row["iou"]["1"] == pytest.approx(again.summary()["classes"]["foliage"]["iou"], abs=1e-12)


def test_histogram_counts_are_numpy_histograms_of_the_pixels(rules: object, tmp_path: Path) -> None:
    doc = histograms(DUMP, tmp_path / "h", profile="unreal-gbuffer", rules=rules, bins=32, max_samples=10**6)
    cap = open_capture(DUMP, "unreal-gbuffer", channels=["roughness", "stencil"])
    rough = {"other": [], "foliage": [], "metal": [], "crate": []}
    names = {0: "other", 1: "foliage", 2: "foliage", 3: "metal", 4: "crate", 5: "other"}
    for frame in cap:
        st, v = frame.channels["stencil"], frame.valid
        for s, name in names.items():
            rough[name].append(frame.channels["roughness"][v & (st == s)])
    d = doc["channels"]["roughness"]
    assert np.allclose(d["edges"], np.linspace(0, 1, 33))
    for name, parts in rough.items():
        expect = np.histogram(np.concatenate(parts), d["edges"])[0]
        assert np.array_equal(d["counts"][name], expect), name
        assert np.array_equal(np.sort(d["samples"][name]), np.sort(np.concatenate(parts)))
    png = Path(doc["files"][0])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_drift_shares_match_a_numpy_count(rules: object) -> None:
    doc = drift(DUMP, profile="unreal-gbuffer", rules=rules, margin=3)
    cap = open_capture(DUMP, "unreal-gbuffer", channels=["roughness", "metallic", "specular", "stencil"])
    near = outside = members = 0
    for frame in cap:
        c, v = frame.channels, frame.valid
        mine = np.isin(c["stencil"], [1, 2]) & v
        r, m, s = (c[k].astype(np.float64) for k in ("roughness", "metallic", "specular"))
        f32 = np.float32
        box = (s >= f32(0.28)) & (s <= f32(0.43)) & (r >= f32(0.5)) & (r <= f32(0.8)) & (m >= 0) & (m <= f32(0.05))
        # Three 8-bit codes in from each bound; metallic >= 0 is the end of its codes, not a bound.
        lo_s, hi_s = np.ceil(0.28 * 255) + 3, np.floor(0.43 * 255) - 3
        lo_r, hi_r = np.ceil(0.5 * 255) + 3, np.floor(0.8 * 255) - 3
        hi_m = np.floor(0.05 * 255) - 3
        code = {k: np.rint(x * 255) for k, x in (("r", r), ("m", m), ("s", s))}
        inner = ((code["s"] >= lo_s) & (code["s"] <= hi_s) & (code["r"] >= lo_r) & (code["r"] <= hi_r)
                 & (code["m"] <= hi_m))
        members += int(mine.sum())
        outside += int((mine & ~box).sum())
        near += int((mine & box & ~inner).sum())
    got = doc["classes"]["foliage"]
    assert (got["pixels"], got["outside"], got["near"]) == (members, outside, near)
    assert 0 < near < members
