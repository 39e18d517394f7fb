"""Tests of the fused classify + confusion kernel against the NumPy oracle in tests/reference.py."""

from __future__ import annotations

import importlib.util
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gbuftools.kernels import ClassifyResult, classify_confusion

# Loaded by path so the tests run whether or not ``tests`` is importable as a package.
_REF_PATH = pathlib.Path(__file__).resolve().parents[1] / "reference.py"
_spec = importlib.util.spec_from_file_location("gbuf_tests_reference", _REF_PATH)
_reference = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_reference)
classify_confusion_reference = _reference.classify_confusion_reference

INF = np.float32(np.inf)
NAN = np.float32(np.nan)


def f32(values) -> np.ndarray:
    return np.array(values, dtype=np.float32)


def make_case(planes, lo, hi, box_class, class_ids, gt=None, valid=None):
    planes = f32(planes)
    n_channels = planes.shape[0]
    n_boxes = len(box_class)
    lo = f32(lo).reshape(n_boxes, n_channels)
    hi = f32(hi).reshape(n_boxes, n_channels)
    if valid is None:
        valid = np.ones(planes.shape[1:], bool)
    return dict(
        planes=planes,
        valid=np.asarray(valid, bool),
        lo=lo,
        hi=hi,
        box_class=np.array(box_class, np.int32).reshape(-1),
        class_ids=np.array(class_ids, np.uint16),
        gt=None if gt is None else np.array(gt, np.int32),
    )


def assert_matches_oracle(case, overlaps=True, n_threads=None):
    got = classify_confusion(**case, overlaps=overlaps, n_threads=n_threads)
    labels, confusion, overlap = classify_confusion_reference(**case, overlaps=overlaps)
    assert isinstance(got, ClassifyResult)
    assert got.labels.dtype == np.uint16
    assert got.labels.shape == case["valid"].shape
    np.testing.assert_array_equal(got.labels, labels)
    if confusion is None:
        assert got.confusion is None and got.ignored is None
    else:
        assert got.confusion.dtype == np.int64
        np.testing.assert_array_equal(got.confusion, confusion)
        assert got.ignored == int((np.asarray(case["gt"]) < 0).sum())
    if overlap is None:
        assert got.overlap is None
    else:
        assert got.overlap.dtype == np.int64
        np.testing.assert_array_equal(got.overlap, overlap)
    return got


# ---------------------------------------------------------------- fixed cases


def test_values_exactly_at_bounds_are_inside():
    lo_v, hi_v = np.float32(0.1), np.float32(0.7)
    below = np.nextafter(lo_v, np.float32(-1))
    above = np.nextafter(hi_v, np.float32(2))
    case = make_case(
        [[[below, lo_v, hi_v, above]]],
        lo=[lo_v],
        hi=[hi_v],
        box_class=[1],
        class_ids=[0, 5],
        gt=[[0, 1, 1, 0]],
    )
    got = assert_matches_oracle(case)
    assert got.labels.tolist() == [[0, 5, 5, 0]]
    assert got.confusion.tolist() == [[2, 0], [0, 2]]


def test_nan_and_inf_in_planes():
    planes = [[[NAN, INF, -INF, 0.5, 0.5]], [[0.5, 0.5, 0.5, NAN, 0.5]]]
    case = make_case(
        planes,
        lo=[[-INF, 0.0], [0.0, -INF]],
        hi=[[INF, 1.0], [1.0, INF]],
        box_class=[1, 2],
        class_ids=[0, 10, 20],
        gt=[[1, 1, 1, 2, 0]],
    )
    got = assert_matches_oracle(case)
    # Box 0 does not bound channel 0 ([-inf, inf]), so the NaN there does not
    # exclude pixel 0; the NaN in channel 1 fails box 0's [0, 1], and box 1 does
    # not bound channel 1, so pixel 3 falls to box 1.  +-inf are outside [0, 1].
    assert got.labels.tolist() == [[10, 10, 10, 20, 10]]


def test_a_box_bounding_nothing_takes_every_valid_pixel_even_nan():
    case = make_case(
        [[[NAN, 3.0e38, -3.0e38]]],
        lo=[-INF],
        hi=[INF],
        box_class=[1],
        class_ids=[0, 1],
        gt=[[0, 1, 1]],
    )
    got = assert_matches_oracle(case)
    assert got.labels.tolist() == [[1, 1, 1]]


def test_nan_fails_a_bounded_channel_but_not_an_unbounded_one():
    # The box leaves channel 0 unbounded, so its NaN is not tested; channel 1 is
    # bounded and its NaN fails, even though the other pixel's value would match.
    case = make_case(
        [[[NAN, 0.2]], [[0.5, NAN]]],
        lo=[[-INF, 0.0]],
        hi=[[INF, 1.0]],
        box_class=[1],
        class_ids=[0, 3],
    )
    got = assert_matches_oracle(case)
    assert got.labels.tolist() == [[3, 0]]


def test_overlapping_boxes_first_wins_and_overlap_counts():
    values = [[[0.1, 0.3, 0.5, 0.7, 0.9]]]
    case = make_case(
        values,
        lo=[[0.2], [0.0], [0.4], [0.45]],
        hi=[[0.6], [0.4], [1.0], [0.8]],
        box_class=[2, 1, 3, 3],
        class_ids=[0, 11, 22, 33],
        gt=[[1, 1, 2, 3, 3]],
    )
    got = assert_matches_oracle(case, overlaps=True)
    # 0.3 is in box 0 (class 2) and box 1 (class 1): box 0 comes first.
    assert got.labels.tolist() == [[11, 22, 22, 33, 33]]
    expected_overlap = np.zeros((4, 4), np.int64)
    expected_overlap[2, 1] = 1  # 0.3: won by class 2, also in a class-1 box
    expected_overlap[2, 3] = 1  # 0.5: won by class 2, also in two class-3 boxes -> counted once
    np.testing.assert_array_equal(got.overlap, expected_overlap)


def test_overlap_is_none_unless_asked_and_independent_of_gt():
    case = make_case(
        [[[0.5, 0.5]]],
        lo=[[0.0], [0.0]],
        hi=[[1.0], [1.0]],
        box_class=[1, 2],
        class_ids=[0, 1, 2],
        gt=[[-1, -1]],
    )
    assert classify_confusion(**case).overlap is None
    got = assert_matches_oracle(case, overlaps=True)
    assert got.overlap[1, 2] == 2
    assert got.confusion.sum() == 0


def test_one_by_one_frame():
    case = make_case([[[0.5]]], lo=[0.0], hi=[1.0], box_class=[1], class_ids=[0, 9], gt=[[1]])
    got = assert_matches_oracle(case)
    assert got.labels.tolist() == [[9]]
    assert got.confusion.tolist() == [[0, 0], [0, 1]]


def test_classes_without_boxes():
    case = make_case(
        [[[0.1, 0.9, 0.5]]],
        lo=[0.0],
        hi=[0.5],
        box_class=[3],
        class_ids=[0, 1, 2, 3, 4],
        gt=[[3, 1, 4]],
    )
    got = assert_matches_oracle(case)
    assert got.labels.tolist() == [[3, 0, 3]]
    assert got.confusion.shape == (5, 5)
    assert got.confusion[1, 0] == 1
    assert got.confusion[4, 3] == 1
    assert got.confusion[3, 3] == 1


def test_no_boxes_labels_everything_zero():
    planes = np.zeros((2, 3, 4), np.float32)
    case = make_case(
        planes,
        lo=np.empty((0, 2)),
        hi=np.empty((0, 2)),
        box_class=[],
        class_ids=[0, 1],
        gt=np.ones((3, 4)),
    )
    got = assert_matches_oracle(case)
    assert not got.labels.any()
    assert got.confusion.tolist() == [[0, 0], [12, 0]]


def test_no_channels_every_valid_pixel_takes_the_first_box():
    planes = np.empty((0, 2, 2), np.float32)
    valid = [[True, False], [True, True]]
    case = make_case(
        planes,
        lo=np.empty((2, 0)),
        hi=np.empty((2, 0)),
        box_class=[2, 1],
        class_ids=[0, 1, 2],
        gt=[[2, 2], [0, 1]],
        valid=valid,
    )
    got = assert_matches_oracle(case)
    assert got.labels.tolist() == [[2, 0], [2, 2]]


def test_empty_box_with_lo_above_hi_matches_nothing():
    case = make_case(
        [[[0.5, 0.5]]], lo=[0.6], hi=[0.4], box_class=[1], class_ids=[0, 1], gt=[[1, 1]]
    )
    got = assert_matches_oracle(case)
    assert not got.labels.any()


def test_all_invalid():
    planes = np.full((1, 4, 5), 0.5, np.float32)
    case = make_case(
        planes,
        lo=[0.0],
        hi=[1.0],
        box_class=[1],
        class_ids=[0, 1],
        gt=np.ones((4, 5)),
        valid=np.zeros((4, 5), bool),
    )
    got = assert_matches_oracle(case)
    assert not got.labels.any()
    assert got.confusion.tolist() == [[0, 0], [20, 0]]
    assert not got.overlap.any()


def test_all_ignored_gt():
    planes = np.full((1, 4, 5), 0.5, np.float32)
    case = make_case(
        planes, lo=[0.0], hi=[1.0], box_class=[1], class_ids=[0, 1], gt=np.full((4, 5), -1)
    )
    got = assert_matches_oracle(case)
    assert (got.labels == 1).all()
    assert got.confusion.tolist() == [[0, 0], [0, 0]]


def test_gt_none_skips_scoring():
    case = make_case([[[0.5]]], lo=[0.0], hi=[1.0], box_class=[1], class_ids=[0, 1])
    got = assert_matches_oracle(case, overlaps=False)
    assert got.confusion is None
    assert got.overlap is None


def test_empty_frame():
    planes = np.zeros((2, 0, 3), np.float32)
    case = make_case(
        planes, lo=[[0, 0]], hi=[[1, 1]], box_class=[1], class_ids=[0, 1], gt=np.zeros((0, 3))
    )
    got = assert_matches_oracle(case)
    assert got.labels.shape == (0, 3)
    assert got.confusion.sum() == 0


def test_read_only_inputs_are_accepted():
    case = make_case(
        np.random.default_rng(0).random((2, 5, 7)),
        lo=[[0.2, 0.0]],
        hi=[[0.8, 0.5]],
        box_class=[1],
        class_ids=[0, 1],
        gt=np.ones((5, 7)),
    )
    for arr in case.values():
        arr.setflags(write=False)
    assert_matches_oracle(case)


def _random_case(rng, height, width, n_channels=3, n_boxes=6, n_classes=5):
    planes = rng.random((n_channels, height, width), dtype=np.float32)
    planes.flat[rng.integers(0, planes.size, planes.size // 50 + 1)] = np.nan
    a = rng.random((n_boxes, n_channels), dtype=np.float32)
    b = rng.random((n_boxes, n_channels), dtype=np.float32)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    lo[rng.random(lo.shape) < 0.3] = -np.inf
    hi[rng.random(hi.shape) < 0.3] = np.inf
    return dict(
        planes=planes,
        valid=rng.random((height, width)) < 0.9,
        lo=lo,
        hi=hi,
        box_class=rng.integers(1, n_classes, n_boxes).astype(np.int32),
        class_ids=np.arange(0, 10 * n_classes, 10, dtype=np.uint16),
        gt=rng.integers(-1, n_classes, (height, width)).astype(np.int32),
    )


@pytest.mark.parametrize("shape", [(37, 53), (300, 401), (1, 1), (1, 2049)])
def test_thread_counts_give_identical_results(shape):
    case = _random_case(np.random.default_rng(shape[0] * 7919 + shape[1]), *shape)
    one = assert_matches_oracle(case, n_threads=1)
    for n in (2, 3, 16):
        other = classify_confusion(**case, overlaps=True, n_threads=n)
        np.testing.assert_array_equal(other.labels, one.labels)
        np.testing.assert_array_equal(other.confusion, one.confusion)
        np.testing.assert_array_equal(other.overlap, one.overlap)
    default = classify_confusion(**case, overlaps=True)
    np.testing.assert_array_equal(default.confusion, one.confusion)


def test_many_boxes_large_frame_matches_oracle():
    case = _random_case(np.random.default_rng(3), 257, 389, n_channels=4, n_boxes=24, n_classes=7)
    assert_matches_oracle(case, n_threads=2)


# ---------------------------------------------------------------- validation


def _good_case():
    return make_case(
        np.zeros((2, 3, 4)),
        lo=[[0, 0]],
        hi=[[1, 1]],
        box_class=[1],
        class_ids=[0, 1],
        gt=np.zeros((3, 4)),
    )


@pytest.mark.parametrize(
    ("name", "make_bad"),
    [
        ("planes", lambda a: np.asfortranarray(a)),
        ("planes", lambda a: np.ascontiguousarray(np.concatenate([a, a], axis=2))[:, :, ::2]),
        ("valid", lambda a: np.ascontiguousarray(a.T).T),
        ("gt", lambda a: np.concatenate([a, a], axis=1)[:, ::2]),
        ("lo", lambda a: np.concatenate([a, a], axis=1)[:, ::2]),
    ],
)
def test_non_contiguous_input_is_refused(name, make_bad):
    case = _good_case()
    case[name] = make_bad(case[name])
    assert not case[name].flags.c_contiguous
    with pytest.raises(
        ValueError, match=rf"{name}: expected a C-contiguous.*np\.ascontiguousarray"
    ):
        classify_confusion(**case)


@pytest.mark.parametrize(
    ("name", "bad_dtype"),
    [
        ("planes", np.float64),
        ("planes", np.dtype(">f4")),
        ("valid", np.uint8),
        ("lo", np.float64),
        ("hi", np.float16),
        ("box_class", np.int64),
        ("class_ids", np.int32),
        ("gt", np.int64),
    ],
)
def test_wrong_dtype_is_refused_with_a_message(name, bad_dtype):
    case = _good_case()
    expected = case[name].dtype.name
    case[name] = case[name].astype(bad_dtype)
    with pytest.raises(TypeError) as info:
        classify_confusion(**case)
    message = str(info.value)
    assert message.startswith(f"{name}: expected dtype {expected}")
    assert np.dtype(bad_dtype).str in message
    assert f"astype(np.{expected})" in message


def test_non_array_is_refused():
    case = _good_case()
    case["planes"] = case["planes"].tolist()
    with pytest.raises(
        TypeError, match=r"planes: expected a numpy\.ndarray.*found list.*np\.asarray"
    ):
        classify_confusion(**case)


@pytest.mark.parametrize(
    ("name", "value", "pattern"),
    [
        ("planes", np.zeros((3, 4), np.float32), r"planes: expected 3 dimensions"),
        ("valid", np.ones((3, 5), bool), r"valid: expected shape \(3, 4\).*found \(3, 5\)"),
        ("gt", np.zeros((4, 3), np.int32), r"gt: expected shape \(3, 4\).*found \(4, 3\)"),
        ("lo", np.zeros((1, 3), np.float32), r"lo: expected shape \(1, 2\).*found \(1, 3\)"),
        ("hi", np.ones((2, 2), np.float32), r"hi: expected shape \(1, 2\).*found \(2, 2\)"),
        ("box_class", np.ones(2, np.int32), r"box_class: expected shape \(1,\).*found \(2,\)"),
        (
            "box_class",
            np.array([0], np.int32),
            r"box_class: expected class indices in 1\.\.1.*0\.\.0",
        ),
        (
            "box_class",
            np.array([2], np.int32),
            r"box_class: expected class indices in 1\.\.1.*2\.\.2",
        ),
        (
            "class_ids",
            np.array([3, 1], np.uint16),
            r"class_ids: expected class_ids\[0\] == 0.*== 3",
        ),
        ("class_ids", np.array([], np.uint16), r"class_ids: .*empty"),
        (
            "gt",
            np.full((3, 4), 2, np.int32),
            r"gt: expected truth class indices in -1\.\.1.*2\.\.2",
        ),
        (
            "gt",
            np.full((3, 4), -2, np.int32),
            r"gt: expected truth class indices in -1\.\.1.*-2\.\.-2",
        ),
        ("lo", np.array([[0, np.nan]], np.float32), r"lo: .*NaN at \[box, channel\] = \[0, 1\]"),
        (
            "hi",
            np.array([[np.nan, 1]], np.float32),
            r"hi: .*NaN at \[box, channel\] = \[0, 0\].*\+inf",
        ),
    ],
)
def test_inconsistent_inputs_are_refused(name, value, pattern):
    case = _good_case()
    case[name] = value
    with pytest.raises(ValueError, match=pattern):
        classify_confusion(**case)


@pytest.mark.parametrize(
    ("n_threads", "error"), [(0, ValueError), (-1, ValueError), (1.5, TypeError), (True, TypeError)]
)
def test_bad_thread_count_is_refused(n_threads, error):
    with pytest.raises(error, match="n_threads: expected a positive int"):
        classify_confusion(**_good_case(), n_threads=n_threads)


# ---------------------------------------------------------------- properties

# A few exact values make ties with the bounds and NaN/Inf frequent.
_EDGES = [0.0, 0.25, 0.5, 1.0, -0.0, np.inf, -np.inf]
_plane_values = st.one_of(
    st.sampled_from([*_EDGES, np.nan]), st.floats(-2, 2, width=32, allow_subnormal=False)
)
_bound_values = st.one_of(
    st.sampled_from(_EDGES), st.floats(-2, 2, width=32, allow_subnormal=False)
)


@st.composite
def cases(draw, min_height=1):
    n_channels = draw(st.integers(0, 3))
    height = draw(st.integers(min_height, 6))
    width = draw(st.integers(1, 6))
    n_classes = draw(st.integers(1, 5))
    n_boxes = 0 if n_classes == 1 else draw(st.integers(0, 5))
    planes = draw(hnp.arrays(np.float32, (n_channels, height, width), elements=_plane_values))
    lo = draw(hnp.arrays(np.float32, (n_boxes, n_channels), elements=_bound_values))
    hi = draw(hnp.arrays(np.float32, (n_boxes, n_channels), elements=_bound_values))
    # Mostly ordered boxes so matches happen; some stay as drawn (possibly empty).
    if draw(st.booleans()):
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    box_class = draw(
        hnp.arrays(np.int32, (n_boxes,), elements=st.integers(1, max(1, n_classes - 1)))
    )
    ids = draw(
        st.lists(st.integers(1, 65535), min_size=n_classes - 1, max_size=n_classes - 1, unique=True)
    )
    class_ids = np.array([0, *ids], np.uint16)
    valid = draw(hnp.arrays(np.bool_, (height, width), elements=st.booleans() | st.just(True)))
    gt = draw(hnp.arrays(np.int32, (height, width), elements=st.integers(-1, n_classes - 1)))
    return dict(
        planes=planes, valid=valid, lo=lo, hi=hi, box_class=box_class, class_ids=class_ids, gt=gt
    )


_settings = settings(max_examples=100, deadline=None)


@_settings
@given(case=cases(), n_threads=st.integers(1, 4))
def test_property_kernel_equals_oracle(case, n_threads):
    assert_matches_oracle(case, overlaps=True, n_threads=n_threads)


@_settings
@given(case=cases())
def test_property_totals_and_row_sums(case):
    got = classify_confusion(**case)
    gt = case["gt"]
    n_classes = case["class_ids"].shape[0]
    assert got.confusion.sum() == np.count_nonzero(gt != -1)
    truth_hist = np.bincount(gt[gt != -1], minlength=n_classes)
    np.testing.assert_array_equal(got.confusion.sum(axis=1), truth_hist)


@_settings
@given(case=cases(min_height=2), data=st.data())
def test_property_halves_add_up_to_the_whole(case, data):
    height = case["valid"].shape[0]
    cut = data.draw(st.integers(1, height - 1), label="cut")
    whole = classify_confusion(**case)

    def part(rows):
        sub = dict(case)
        for key in ("valid", "gt"):
            sub[key] = np.ascontiguousarray(case[key][rows])
        sub["planes"] = np.ascontiguousarray(case["planes"][:, rows])
        return classify_confusion(**sub)

    top, bottom = part(slice(0, cut)), part(slice(cut, None))
    np.testing.assert_array_equal(top.confusion + bottom.confusion, whole.confusion)
    np.testing.assert_array_equal(np.concatenate([top.labels, bottom.labels]), whole.labels)


@_settings
@given(case=cases())
def test_property_prediction_as_truth_is_diagonal(case):
    got = classify_confusion(**case)
    # class_ids are unique, so labels map back to predicted indices.
    lookup = {int(v): i for i, v in enumerate(case["class_ids"])}
    pred = np.vectorize(lookup.__getitem__, otypes=[np.int32])(got.labels)
    rescored = classify_confusion(**dict(case, gt=np.ascontiguousarray(pred)))
    confusion = rescored.confusion
    np.testing.assert_array_equal(confusion, np.diag(np.diag(confusion)))
    assert confusion.sum() == pred.size


@_settings
@given(case=cases(), seed=st.integers(0, 2**32 - 1))
def test_property_permuting_pixels_changes_nothing(case, seed):
    height, width = case["valid"].shape
    order = np.random.default_rng(seed).permutation(height * width)
    shuffled = dict(case)
    shuffled["planes"] = np.ascontiguousarray(
        case["planes"].reshape(-1, height * width)[:, order].reshape(case["planes"].shape)
    )
    for key in ("valid", "gt"):
        shuffled[key] = np.ascontiguousarray(case[key].reshape(-1)[order].reshape(height, width))
    a = classify_confusion(**case, overlaps=True)
    b = classify_confusion(**shuffled, overlaps=True)
    np.testing.assert_array_equal(a.confusion, b.confusion)
    np.testing.assert_array_equal(a.overlap, b.overlap)
    np.testing.assert_array_equal(a.labels.reshape(-1)[order], b.labels.reshape(-1))
