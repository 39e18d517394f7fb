"""The boundary F-measure kernel against its brute-force numpy oracle, and its input checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gbuftools import kernels
from tests.reference import boundary_counts_reference

CLASS_IDS = np.array([0, 3, 7, 12, 40], np.uint16)


@st.composite
def label_maps(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, ...]]:
    """Small prediction/truth pairs over 2-5 classes: per-pixel noise or blocks (so boundaries
    have the runs real masks have), truth with ignored pixels and maybe an ignored class."""
    n_classes = draw(st.integers(2, 5))
    height, width = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    block = draw(st.sampled_from([1, 2, 3]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)

    def blocky(low: int, high: int) -> np.ndarray:
        small = rng.integers(low, high, (-(-height // block), -(-width // block)))
        return np.kron(small, np.ones((block, block), np.int64))[:height, :width]

    pred_index = blocky(0, n_classes)
    truth = blocky(0, n_classes).astype(np.int32)
    truth[rng.random(truth.shape) < draw(st.sampled_from([0.0, 0.1, 0.3]))] = -1
    ignore = tuple(k for k in range(1, n_classes) if draw(st.booleans()) and rng.random() < 0.3)
    class_ids = CLASS_IDS[:n_classes].copy()
    return class_ids[pred_index].astype(np.uint16), class_ids, np.ascontiguousarray(truth), ignore


@settings(max_examples=200, deadline=None)
@given(case=label_maps(), tolerance=st.integers(0, 3), threads=st.integers(1, 3), narrow=st.booleans())
def test_boundary_counts_match_the_oracle(case: tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, ...]],
                                          tolerance: int, threads: int, narrow: bool) -> None:
    pred, class_ids, truth, ignore = case
    # int8 truth, which a coded truth gives the boundary counts, must count the same.
    given_truth = truth.astype(np.int8) if narrow else truth
    got = kernels.boundary_counts(pred, class_ids, given_truth, tolerance, ignore=ignore, n_threads=threads)
    want = boundary_counts_reference(pred, class_ids, truth, tolerance, ignore)
    assert got.dtype == np.int64 and got.shape == (class_ids.shape[0], 4)
    assert np.array_equal(got, want), (got.tolist(), want.tolist())


def test_a_hand_counted_square() -> None:
    # A 3x3 square of class 1 in a 6x6 frame; the prediction moves it one pixel right.
    truth = np.zeros((6, 6), np.int32)
    truth[1:4, 1:4] = 1
    pred = np.zeros((6, 6), np.uint16)
    pred[1:4, 2:5] = 7
    ids = np.array([0, 7], np.uint16)
    # Each square's boundary is its ring of 8 pixels (the centre has only class-1 neighbours).
    # At tolerance 0 the rings share (1,2), (1,3), (3,2) and (3,3): 4 of 8 match each way;
    # at tolerance 1 every ring pixel has one of the other ring's within a pixel.
    assert kernels.boundary_counts(pred, ids, truth, 0)[1].tolist() == [4, 8, 4, 8]
    assert kernels.boundary_counts(pred, ids, truth, 1)[1].tolist() == [8, 8, 8, 8]


def test_ignored_truth_cuts_pixels_out_of_both_maps() -> None:
    truth = np.array([[1, 1, -1, 0]], np.int32)
    pred = np.array([[7, 7, 0, 0]], np.uint16)
    ids = np.array([0, 7], np.uint16)
    # The only change of label is across the ignored pixel: no boundary anywhere.
    assert kernels.boundary_counts(pred, ids, truth, 3).tolist() == [[0, 0, 0, 0], [0, 0, 0, 0]]
    # Marking class 1 ignore_in_eval removes its pixels the same way.
    truth = np.array([[1, 0, 0, 0]], np.int32)
    pred = np.array([[7, 0, 0, 0]], np.uint16)
    assert kernels.boundary_counts(pred, ids, truth, 0)[1].tolist() == [1, 1, 1, 1]
    assert kernels.boundary_counts(pred, ids, truth, 3, ignore=(1,)).sum() == 0


@pytest.mark.parametrize(("kwargs", "needle"), [
    (dict(tolerance=-1), "tolerance"),
    (dict(tolerance=1.5), "tolerance"),
    (dict(tolerance=True), "tolerance"),
    (dict(ignore=(0,)), "ignore"),
    (dict(pred=np.array([[0, 9]], np.uint16)), "label id"),
    (dict(truth=np.array([[0, 2]], np.int32)), "truth"),
    (dict(truth=np.array([[0, -2]], np.int8)), "truth"),
    (dict(truth=np.array([[0, 1]], np.int64)), "dtype int32 or int8"),
    (dict(truth=np.zeros((2, 2), np.int32)), "shape"),
    (dict(class_ids=np.array([0, 7, 7], np.uint16)), "distinct"),
])
def test_bad_inputs_are_refused_naming_the_argument(kwargs: dict[str, object], needle: str) -> None:
    args: dict[str, object] = dict(pred=np.array([[0, 7]], np.uint16), class_ids=np.array([0, 7], np.uint16),
                                   truth=np.array([[0, 1]], np.int32), tolerance=1)
    args.update(kwargs)
    with pytest.raises((TypeError, ValueError), match=needle):
        kernels.boundary_counts(**args)  # type: ignore[arg-type]


def test_offsets_are_the_euclidean_disk() -> None:
    dy, dx = kernels.boundary_offsets(2)
    assert len(dy) == 13  # 5x5 minus the four corners at distance sqrt(8)
    assert (dy[0], dx[0]) == (0, 0)
    assert set(zip(dy.tolist(), dx.tolist(), strict=True)) == {
        (y, x) for y in range(-2, 3) for x in range(-2, 3) if y * y + x * x <= 4}
