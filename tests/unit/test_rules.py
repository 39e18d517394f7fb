"""Tests of gbuftools.rules: strict loading, compilation, and box semantics on real frames via classify."""

from __future__ import annotations

import copy
import importlib.util
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gbuftools.classify import classify, truth_from_channel, truth_from_labels
from gbuftools.errors import CaptureError, RulesError
from gbuftools.frame import Frame, FrameMeta
from gbuftools.rules import MAX_BOXES, load_rules, parse_rules

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples" / "rules"

# Loaded by path so the tests run whether or not ``tests`` is importable as a package.
_spec = importlib.util.spec_from_file_location("gbuf_tests_reference", ROOT / "tests" / "reference.py")
assert _spec is not None and _spec.loader is not None
_reference = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_reference)
classify_confusion_reference = _reference.classify_confusion_reference

INF = math.inf


def make_frame(valid: np.ndarray | None = None, **channels: Any) -> Frame:
    arrays = {}
    for name, value in channels.items():
        dtype = np.uint8 if name == "stencil" else np.float32
        arrays[name] = np.asarray(value, dtype=dtype)
    shape = next(iter(arrays.values())).shape[:2]
    if valid is None:
        valid = np.ones(shape, dtype=bool)
    meta = FrameMeta("f0", "test", "0" * 64, "test", "n/a", "cm", shape)
    return Frame("f0", arrays, np.asarray(valid, dtype=bool), meta)


def rules(*classes: dict[str, Any], **top: Any) -> Any:
    return parse_rules({"classes": list(classes), **top}, "test-rules.toml")


# --- the example files ---------------------------------------------------------------------------

def test_paper_table3_is_one_class_with_the_papers_two_boxes() -> None:
    r = load_rules(EXAMPLES / "paper_table3.toml")
    assert r.id == "paper-table3"
    assert len(r.classes) == 1
    assert [b.to_dict() for b in r.classes[0].boxes] == [
        {"roughness": [0.0, 1.0], "metallic": [0.01, 1.0], "specular": [0.0, 1.0]},
        {"roughness": [0.3, 1.0], "metallic": [0.0, 1.0], "specular": [0.45, 0.55]},
    ]
    assert r.channels == ("roughness", "metallic", "specular")


def test_paper_table3_semantics_on_a_frame() -> None:
    r = load_rules(EXAMPLES / "paper_table3.toml")
    # (r, m, s): in box 1; box 2 only; neither (dielectric, specular off 0.5); r too low for box 2.
    f = make_frame(roughness=[[0.1, 0.5, 0.5, 0.2]], metallic=[[0.5, 0.0, 0.0, 0.0]],
                   specular=[[0.9, 0.5, 0.3, 0.5]])
    labels, _ = classify(f, r)
    assert labels.labels.tolist() == [[1, 1, 0, 0]]


def test_sample_scene_rules_load() -> None:
    r = load_rules(EXAMPLES / "sample_scene.toml")
    assert [c.name for c in r.classes] == ["foliage", "metal", "crate"]
    assert r.ground_truth is not None
    assert r.ground_truth.channel == "stencil"
    assert dict(r.ground_truth.values) == {"foliage": (1, 2), "metal": (3,), "crate": (4,)}


def test_defaults_id_from_file_stem(tmp_path: Path) -> None:
    path = tmp_path / "my-scene.toml"
    path.write_text('[[classes]]\nname = "a"\nid = 1\nboxes = [{ roughness = [0.0, 0.5] }]\n')
    r = load_rules(path)
    assert r.id == "my-scene"
    assert r.on_overlap == "first"
    assert r.path == str(path)


# --- compile -------------------------------------------------------------------------------------

def test_compile_fills_unbounded_sides_with_infinity() -> None:
    r = load_rules(EXAMPLES / "sample_scene.toml")
    c = r.compile()
    assert c.refs == ("specular", "roughness", "metallic")  # first-use order
    assert c.lo.dtype == np.float32
    assert c.hi.dtype == np.float32
    # metal's only box bounds metallic; specular and roughness are open on both sides.
    assert c.lo[1].tolist() == [-INF, -INF, np.float32(0.5)]
    assert c.hi[1].tolist() == [INF, INF, 1.0]
    assert c.lo[0].tolist() == pytest.approx([0.28, 0.50, 0.0])
    assert c.box_class.tolist() == [1, 2, 3]
    assert c.class_ids.tolist() == [0, 1, 2, 3]


def test_compiled_arrays_are_made_once_per_rule_set_and_read_only() -> None:
    r = load_rules(EXAMPLES / "sample_scene.toml")
    c = r.compile()
    assert r.compile() is c
    assert not any(a.flags.writeable for a in (c.lo, c.hi, c.box_class, c.class_ids))
    other = load_rules(EXAMPLES / "sample_scene.toml")
    assert other.compile() is not c and np.array_equal(other.compile().lo, c.lo)


def test_compile_box_class_follows_class_order_not_ids() -> None:
    r = rules({"name": "b", "id": 7, "boxes": [{"roughness": [0, 0.2]}, {"roughness": [0.8, 1]}]},
              {"name": "a", "id": 3, "boxes": [{"metallic": [0.5, 1]}]})
    c = r.compile()
    assert c.box_class.tolist() == [1, 1, 2]
    assert c.class_ids.tolist() == [0, 7, 3]
    assert c.box_class.dtype == np.int32
    assert c.class_ids.dtype == np.uint16
    assert c.lo.shape == c.hi.shape == (3, 2)


def test_component_refs_compile_and_select_the_component() -> None:
    r = rules({"name": "greenish", "id": 1, "boxes": [{"base_color.g": [0.5, 1.0]}]},
              {"name": "up", "id": 2, "boxes": [{"normal.z": [0.9, 1.0]}]})
    c = r.compile()
    assert c.refs == ("base_color.g", "normal.z")
    assert r.channels == ("base_color", "normal")
    base = np.array([[[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.1]]])
    normal = np.array([[[0, 0, 1], [1, 0, 0], [0, 0, 1]]])
    labels, _ = classify(make_frame(base_color=base, normal=normal), r)
    # pixel 0: red with z-up normal -> "up"; pixel 1: green -> "greenish"; pixel 2: z-up -> "up"
    assert labels.labels.tolist() == [[2, 1, 2]]


# --- strict loading ------------------------------------------------------------------------------

BASE: dict[str, Any] = {
    "format": "gbuftools-rules",
    "format_version": 1,
    "id": "t",
    "classes": [
        {"name": "foliage", "id": 1, "boxes": [{"roughness": [0.2, 0.6]}]},
        {"name": "metal", "id": 2, "boxes": [{"metallic": [0.5, 1.0]}]},
    ],
    "ground_truth": {"channel": "stencil", "classes": {"foliage": [1, 2], "metal": [3]},
                     "ignore": [255]},
}

Mutation = Callable[[dict[str, Any]], None]


def box(**bounds: Any) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        d["classes"][0]["boxes"][0].update(bounds)
    return mutate


def cls(i: int, **fields: Any) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        d["classes"][i].update(fields)
    return mutate


def top(**fields: Any) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        d.update(fields)
    return mutate


def gt(**fields: Any) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        d["ground_truth"].update(fields)
    return mutate


def gt_classes(**fields: Any) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        d["ground_truth"]["classes"].update(fields)
    return mutate


B0 = "classes[0].boxes[0]"
BROKEN: list[tuple[str, Mutation, str, tuple[str, ...]]] = [
    ("unknown-channel", box(roughnes=[0, 1]), f"{B0}.roughnes",
     ("unknown canonical channel 'roughnes'", "did you mean 'roughness'?")),
    ("vector-without-component", box(base_color=[0, 1]), f"{B0}.base_color",
     ("3-component channel", "base_color.r")),
    ("bad-component", box(**{"base_color.w": [0, 1]}), f"{B0}.base_color.w",
     ("has components r, g, b",)),
    ("misspelt-component", box(**{"normal.zz": [0, 1]}), f"{B0}.normal.zz",
     ("did you mean 'z'?",)),
    ("component-of-scalar", box(**{"roughness.x": [0, 1]}), f"{B0}.roughness.x",
     ("no components",)),
    ("inverted-interval", box(roughness=[0.6, 0.2]), f"{B0}.roughness", ("inverted interval",)),
    ("empty-interval", box(roughness=[]), f"{B0}.roughness", ("empty interval",)),
    ("one-element-interval", box(roughness=[0.5]), f"{B0}.roughness",
     ("exactly two bounds", "found 1")),
    ("nan-bound", box(roughness=[math.nan, 1.0]), f"{B0}.roughness", ("NaN",)),
    ("string-bound", box(roughness=["0", 1.0]), f"{B0}.roughness", ("bounds must be numbers",)),
    ("bool-bound", box(roughness=[True, 1.0]), f"{B0}.roughness", ("bounds must be numbers",)),
    ("scalar-not-interval", box(roughness=0.5), f"{B0}.roughness", ("expected an interval",)),
    ("duplicate-id", cls(1, id=1), "classes[1].id", ("duplicate class id 1", "'foliage'")),
    ("duplicate-name", cls(1, name="foliage"), "classes[1].name",
     ("duplicate class name 'foliage'",)),
    ("id-zero", cls(1, id=0), "classes[1].id", ("0 means unlabelled",)),
    ("id-too-large", cls(1, id=65536), "classes[1].id", ("1-65535",)),
    ("id-equals-ignore-id", top(ignore_id=2), "classes[1].id", ("is the ignore_id",)),
    ("empty-box", cls(0, boxes=[{}]), B0, ("empty box",)),
    ("box-not-a-table", cls(0, boxes=[[0.0, 1.0]]), "classes[0].boxes", ("expected a table",)),
    ("interval-outside-range", box(roughness=[1.5, 2.0]), f"{B0}.roughness",
     ("outside the channel's range", "never match")),
    ("half-open-interval-outside-range", box(roughness=[1.5, INF]), f"{B0}.roughness",
     ("outside the channel's range",)),
    ("negative-depth", box(depth=[-INF, -1.0]), f"{B0}.depth", ("outside the channel's range",)),
    ("too-many-boxes", cls(1, boxes=[{"metallic": [0.5, 1.0]}] * MAX_BOXES), "classes[1].boxes",
     (f"more than {MAX_BOXES} boxes",)),
    ("gt-non-integer-channel", gt(channel="roughness"), "ground_truth.channel",
     ("expected an integer canonical channel", "found 'roughness'")),
    ("gt-misspelt-channel", gt(channel="stencl"), "ground_truth.channel",
     ("did you mean 'stencil'?",)),
    ("gt-unknown-class", gt_classes(foliag=[5]), "ground_truth.classes.foliag",
     ("not a class of this file", "did you mean 'foliage'?")),
    ("gt-value-claimed-twice", gt_classes(metal=[2]), "ground_truth.classes.metal",
     ("value 2 already belongs to class 'foliage'",)),
    ("gt-value-out-of-range", gt_classes(metal=[256]), "ground_truth.classes.metal",
     ("integers 0-255", "256")),
    ("gt-ignore-also-mapped", gt(ignore=[3]), "ground_truth.ignore", ("also mapped to class 'metal'",)),
    ("on-overlap-typo", top(on_overlap="eror"), "on_overlap",
     ("expected one of first, error", "did you mean 'error'?")),
    ("unknown-top-level-key", top(clases=[]), "clases", ("unknown key", "did you mean 'classes'?")),
    ("unknown-class-key", cls(0, ignore_in_evl=True), "classes[0].ignore_in_evl",
     ("did you mean 'ignore_in_eval'?",)),
    ("no-classes", top(classes=[]), "classes", ("at least one class",)),
    ("bad-color", cls(0, color=[0, 300, 0]), "classes[0].color", ("integers 0-255",)),
    ("wrong-format", top(format="gbuftools-profile"), "format", ("expected 'gbuftools-rules'",)),
    ("wrong-format-version", top(format_version=2), "format_version", ("found 2",)),
    ("id-is-a-string", cls(0, id="1"), "classes[0].id", ("expected integer, found string '1'",)),
]


@pytest.mark.parametrize(("mutate", "key_path", "fragments"),
                         [pytest.param(m, k, f, id=i) for i, m, k, f in BROKEN])
def test_broken_rules_name_source_and_key_path(mutate: Mutation, key_path: str,
                                               fragments: tuple[str, ...]) -> None:
    data = copy.deepcopy(BASE)
    mutate(data)
    with pytest.raises(RulesError) as exc:
        parse_rules(data, "scene-rules.toml")
    msg = str(exc.value)
    # Exact key path: followed by ':' so that "classes[0].boxes" does not match "...boxes[0]".
    assert re.match(re.escape(f"scene-rules.toml: {key_path}:"), msg), msg
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in {msg!r}"


def test_base_rules_parse() -> None:
    # Without this, every BROKEN case could pass because the base itself fails.
    r = parse_rules(copy.deepcopy(BASE), "scene-rules.toml")
    assert [c.name for c in r.classes] == ["foliage", "metal"]


def test_exactly_max_boxes_is_allowed() -> None:
    data = copy.deepcopy(BASE)
    data["classes"][1]["boxes"] = [{"metallic": [0.5, 1.0]}] * (MAX_BOXES - 1)
    assert sum(len(c.boxes) for c in parse_rules(data, "x").classes) == MAX_BOXES


def test_half_open_intervals_inside_the_range_are_allowed() -> None:
    r = rules({"name": "any", "id": 1, "boxes": [{"roughness": [-INF, 0.5], "depth": [100.0, INF]}]})
    assert r.classes[0].boxes[0].bounds == (("roughness", -INF, 0.5), ("depth", 100.0, INF))


def test_rules_file_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('[[classes]]\nname = "a"\nid = 1\nboxes = [{ roughness = [0.9, 0.1] }]\n')
    with pytest.raises(RulesError, match=re.escape(f"{path}: classes[0].boxes[0].roughness: inverted")):
        load_rules(path)
    path.write_text("[[classes]\n")
    with pytest.raises(RulesError, match=re.escape(f"{path}: rules file is not valid TOML")):
        load_rules(path)


def test_digest_tracks_content() -> None:
    a = parse_rules(copy.deepcopy(BASE), "a.toml")
    assert parse_rules(copy.deepcopy(BASE), "b.toml").digest == a.digest
    changed = copy.deepcopy(BASE)
    changed["classes"][0]["boxes"][0]["roughness"] = [0.2, 0.61]
    assert parse_rules(changed, "a.toml").digest != a.digest


# --- semantics on real frames --------------------------------------------------------------------

OVERLAPPING = (
    {"name": "low", "id": 5, "boxes": [{"roughness": [0.0, 0.5]}]},
    {"name": "high", "id": 9, "boxes": [{"roughness": [0.4, 1.0]}]},
)


def test_first_class_wins_on_overlap() -> None:
    f = make_frame(roughness=[[0.1, 0.45, 0.5, 0.9]])
    labels, _ = classify(f, rules(*OVERLAPPING))
    assert labels.labels.tolist() == [[5, 5, 5, 9]]
    labels, _ = classify(f, rules(*reversed(OVERLAPPING)))
    assert labels.labels.tolist() == [[5, 9, 9, 9]]
    assert labels.labels.dtype == np.uint16


def test_bounds_are_closed() -> None:
    f = make_frame(roughness=[[0.19, 0.2, 0.6, 0.61]])
    labels, _ = classify(f, rules({"name": "a", "id": 1, "boxes": [{"roughness": [0.2, 0.6]}]}))
    assert labels.labels.tolist() == [[0, 1, 1, 0]]


def test_on_overlap_error_names_both_classes_and_pixel_count() -> None:
    f = make_frame(roughness=[[0.1, 0.45, 0.5, 0.9, 0.42]])
    with pytest.raises(RulesError) as exc:
        classify(f, rules(*OVERLAPPING, on_overlap="error"))
    msg = str(exc.value)
    assert "test-rules.toml" in msg
    assert "frame f0" in msg
    assert "low & high: 3 px" in msg


def test_on_overlap_error_is_silent_without_overlap() -> None:
    f = make_frame(roughness=[[0.1, 0.3, 0.9]])
    labels, _ = classify(f, rules(*OVERLAPPING, on_overlap="error"))
    assert labels.labels.tolist() == [[5, 5, 9]]


def test_nan_is_inside_no_interval_but_an_unbounded_channel_is_not_tested() -> None:
    half_open = rules({"name": "any", "id": 1, "boxes": [{"roughness": [-INF, 0.9]}]})
    labels, _ = classify(make_frame(roughness=[[np.nan, 0.5, -np.inf, np.nan]]), half_open)
    assert labels.labels.tolist() == [[0, 1, 1, 0]]
    metal = rules({"name": "metal", "id": 2, "boxes": [{"metallic": [0.5, 1]}]},
                  {"name": "rest", "id": 3, "boxes": [{"metallic": [0.0, 0.5]}]})
    labels, _ = classify(make_frame(metallic=[[0.9, np.nan, 0.1]]), metal)
    assert labels.labels.tolist() == [[2, 0, 3]]
    # A channel the box leaves out is unbounded: a NaN there does not exclude the pixel.
    both = rules({"name": "rough", "id": 4, "boxes": [{"roughness": [0.0, 1.0]}]},
                 {"name": "metal", "id": 5, "boxes": [{"metallic": [0.5, 1.0]}]})
    labels, _ = classify(make_frame(roughness=[[0.5, np.nan]], metallic=[[np.nan, 0.7]]), both)
    assert labels.labels.tolist() == [[4, 5]]


def test_an_interval_bounding_nothing_is_refused() -> None:
    with pytest.raises(RulesError, match=r"boxes\[0\]\.roughness: interval \[-inf, inf\] bounds nothing"):
        rules({"name": "any", "id": 1, "boxes": [{"roughness": [-INF, INF]}]})


def test_invalid_pixels_are_unlabelled_and_scored_as_predicted_unlabelled() -> None:
    r = rules({"name": "a", "id": 1, "boxes": [{"roughness": [0.0, 1.0]}]})
    f = make_frame(roughness=[[0.5, 0.5, 0.5]], valid=[[True, False, True]])
    truth = np.array([[1, 1, 0]], dtype=np.int32)
    labels, conf = classify(f, r, truth=truth)
    assert labels.labels.tolist() == [[1, 0, 1]]
    assert conf is not None
    # rows = truth: the invalid class-1 pixel is a miss, the valid truth-0 pixel a false positive.
    assert conf.counts.tolist() == [[0, 1], [1, 1]]


def _gt_rules(**extra_class: Any) -> Any:
    classes = [
        {"name": "foliage", "id": 10, "boxes": [{"roughness": [0.0, 0.5]}]},
        {"name": "metal", "id": 20, "boxes": [{"roughness": [0.5, 1.0]}], **extra_class},
    ]
    return rules(*classes, ground_truth={"channel": "stencil",
                                         "classes": {"foliage": [1, 2], "metal": [3]},
                                         "ignore": [255]})


def test_truth_from_channel_maps_values_and_ignore() -> None:
    r = _gt_rules()
    f = make_frame(roughness=np.full((1, 7), 0.2), stencil=[[1, 2, 3, 4, 255, 0, 254]])
    truth = truth_from_channel(f, r)
    assert truth.dtype == np.int32
    # class indices (not ids): foliage = 1, metal = 2, ignored = -1, anything else = 0
    assert truth.tolist() == [[1, 1, 2, 0, -1, 0, 0]]
    _, conf = classify(f, r, truth=truth)
    assert conf is not None
    assert conf.ignored == 1
    assert conf.total == 6
    assert conf.counts[:, 1].sum() == 6  # everything predicted foliage at roughness 0.2


def test_truth_from_channel_needs_ground_truth_table() -> None:
    r = rules({"name": "a", "id": 1, "boxes": [{"roughness": [0.0, 1.0]}]})
    with pytest.raises(RulesError, match=r"test-rules\.toml: no \[ground_truth\]"):
        truth_from_channel(make_frame(roughness=[[0.5]], stencil=[[1]]), r)


def test_truth_from_labels_maps_ids_and_rejects_unknown_ones() -> None:
    r = rules(*OVERLAPPING, ignore_id=65535)
    labels = np.array([[0, 5, 9, 65535]], dtype=np.uint16)
    assert truth_from_labels(labels, r, source="gt/f0.png").tolist() == [[0, 1, 2, -1]]
    with pytest.raises(CaptureError) as exc:
        truth_from_labels(np.array([[5, 7, 65535]], dtype=np.uint16), rules(*OVERLAPPING),
                          source="gt/f0.png")
    msg = str(exc.value)
    assert msg.startswith("gt/f0.png: ")
    assert "[7, 65535]" in msg
    assert "test-rules.toml" in msg


def test_ignore_in_eval_class_is_ignored_as_truth_but_still_predicted() -> None:
    r = _gt_rules(ignore_in_eval=True)
    f = make_frame(roughness=[[0.2, 0.8, 0.8, 0.2]], stencil=[[1, 3, 3, 3]])
    labels, conf = classify(f, r, truth=truth_from_channel(f, r))
    assert labels.labels.tolist() == [[10, 20, 20, 10]]
    assert conf is not None
    assert conf.ignored == 3
    assert conf.counts.tolist() == [[0, 0, 0], [0, 1, 0], [0, 0, 0]]
    # Label images mark the same class as ignored directly.
    assert truth_from_labels(np.array([[10, 20, 0]], dtype=np.uint16), r,
                             source="x.png").tolist() == [[1, -1, 0]]


# --- classify against the NumPy oracle -----------------------------------------------------------

REFS = ("roughness", "metallic", "specular")
GRID = st.integers(0, 8).map(lambda k: k / 8)  # shared with pixel values, so bounds are hit exactly
PIXEL = st.one_of(GRID, st.just(math.nan))
INTERVAL = st.tuples(st.one_of(GRID, st.just(-INF)), st.one_of(GRID, st.just(INF))).map(
    lambda t: [min(t), max(t)]).filter(lambda iv: iv != [-INF, INF])  # refused by the loader
BOX = st.dictionaries(st.sampled_from(REFS), INTERVAL, min_size=1, max_size=3)


@st.composite
def cases(draw: st.DrawFn) -> tuple[Any, Frame, np.ndarray]:
    n = draw(st.integers(1, 4))
    ids = draw(st.lists(st.integers(1, 65535), min_size=n, max_size=n, unique=True))
    classes = [{"name": f"c{i}", "id": cid, "boxes": draw(st.lists(BOX, min_size=1, max_size=3))}
               for i, cid in enumerate(ids)]
    r = parse_rules({"classes": classes, "on_overlap": draw(st.sampled_from(["first", "error"]))},
                    "gen.toml")
    h, w = draw(st.integers(1, 5)), draw(st.integers(1, 6))
    planes = {ref: draw(hnp.arrays(np.float32, (h, w), elements=PIXEL)) for ref in REFS}
    valid = draw(hnp.arrays(np.bool_, (h, w)))
    truth = draw(hnp.arrays(np.int32, (h, w), elements=st.integers(-1, n)))
    return r, make_frame(valid=valid, **planes), truth


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_classify_matches_reference_oracle(case: tuple[Any, Frame, np.ndarray]) -> None:
    r, frame, truth = case
    c = r.compile()
    planes = np.stack([frame.channels[ref] for ref in c.refs])
    want_labels, want_conf, want_overlap = classify_confusion_reference(
        planes, frame.valid, c.lo, c.hi, c.box_class, c.class_ids, truth,
        overlaps=r.on_overlap == "error")
    if want_overlap is not None and want_overlap.any():
        with pytest.raises(RulesError, match="classes overlap"):
            classify(frame, r, truth=truth)
        return
    labels, conf = classify(frame, r, truth=truth)
    assert np.array_equal(labels.labels, want_labels)
    assert conf is not None
    assert np.array_equal(conf.counts, want_conf)
    assert conf.ignored == int((truth == -1).sum())
    assert conf.names == ("unlabelled", *(cl.name for cl in r.classes))
