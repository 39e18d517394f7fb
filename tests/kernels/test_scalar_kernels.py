"""The element-wise decode kernels and code-table kernels against their numpy oracles, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gbuftools import kernels
from gbuftools.profiles.ops import _codes
from tests.reference import (
    classify_confusion_lut_reference,
    interval_keep_reference,
    keep_finite_stats_reference,
    masked_stats_reference,
    reversed_z_reference,
    unorm_codes_reference,
)

# Values a capture can hold, and the ones it should not: codes, ties, overshoots, NaN, Inf. Sampled
# elements are mapped to float32 throughout: hypothesis refuses one a float32 array cannot hold
# exactly (1e-45 is stored as 1.4e-45); recent releases raise InvalidArgument rather than round it.
_floats = st.one_of(
    st.floats(-0.0625, 1.0625, width=32),
    st.integers(0, 4095).map(lambda k: np.float32(k / 4095)),
    st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, 1.001, -0.001, 0.5 / 255, 2.5 / 255]).map(np.float32),
)
_arrays = arrays(np.float32, st.integers(0, 300), elements=_floats)


@settings(max_examples=150, deadline=None)
@given(x=_arrays, bits=st.integers(1, 12), threads=st.integers(1, 3))
def test_unorm_codes_match_the_oracle_and_the_ops_codes(x: np.ndarray, bits: int, threads: int) -> None:
    codes, outside = kernels.unorm_codes(x, bits, n_threads=threads)
    want, want_outside = unorm_codes_reference(x, bits)
    assert outside == want_outside
    assert np.array_equal(codes, want)
    inside = (x >= np.float32(-1e-3)) & (x <= np.float32(1 + 1e-3))
    # Where the op accepts the values, its numpy codes are the kernel's.
    assert np.array_equal(codes[inside], _codes(x[inside], bits))


_depths = st.one_of(st.floats(0, 1, width=32), st.floats(0.0009765625, 1024, width=32),
                    st.sampled_from([0.0, -0.0, -1e-7, np.nan, np.inf, -np.inf, 1e-38, 1e-45]).map(np.float32))


@settings(max_examples=100, deadline=None)
@given(d=arrays(np.float32, st.integers(0, 300), elements=_depths),
       near=st.floats(0.0009765625, 1024, width=32), threads=st.integers(1, 3))
def test_reversed_z_matches_the_oracle(d: np.ndarray, near: float, threads: int) -> None:
    out, bad = kernels.reversed_z_depth(d, near, n_threads=threads)
    want, want_bad = reversed_z_reference(d, near)
    assert bad == want_bad
    ok = np.isfinite(d) & (d >= 0)
    assert np.array_equal(out[ok], want[ok])


@settings(max_examples=100, deadline=None)
@given(data=st.data(), n=st.integers(0, 400), threads=st.integers(1, 3))
def test_masked_stats_match_the_oracle(data: st.DataObject, n: int, threads: int) -> None:
    x = data.draw(arrays(np.float32, n, elements=st.one_of(st.floats(-1e6, 1e6, width=32),
                                                           st.sampled_from([np.nan, np.inf, -np.inf]))))
    valid = data.draw(arrays(np.bool_, n))
    assert kernels.masked_stats(x, valid, n_threads=threads) == masked_stats_reference(x, valid)


@settings(max_examples=100, deadline=None)
@given(data=st.data(), n=st.integers(0, 400), threads=st.integers(1, 3))
def test_keeping_finite_values_matches_the_oracle(data: st.DataObject, n: int, threads: int) -> None:
    x = data.draw(arrays(np.float32, n, elements=st.one_of(
        st.floats(-1e6, 1e6, width=32), st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-45]).map(np.float32))))
    valid = data.draw(arrays(np.bool_, n))
    want_valid, lo, hi = keep_finite_stats_reference(x, valid)
    got = valid.copy()
    assert kernels.interval_keep(x, got, keep=(-np.inf, np.inf), ok=(-np.inf, np.inf), n_threads=threads)[1:] \
        == (lo, hi)
    assert np.array_equal(got, want_valid)


_bounds = st.one_of(st.floats(-2, 2, width=32), st.sampled_from([-np.inf, np.inf, 0.0, 3.4028235e38, -3.4028235e38]))


@settings(max_examples=150, deadline=None)
@given(data=st.data(), n=st.integers(0, 400), threads=st.integers(1, 3), keep=st.tuples(_bounds, _bounds),
       ok=st.tuples(_bounds, _bounds))
def test_interval_keep_matches_the_oracle(data: st.DataObject, n: int, threads: int,
                                          keep: tuple[float, float], ok: tuple[float, float]) -> None:
    x = data.draw(arrays(np.float32, n, elements=st.one_of(
        st.floats(-2, 2, width=32), st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-45]).map(np.float32))))
    valid = data.draw(arrays(np.bool_, n))
    want_valid, outside, lo, hi = interval_keep_reference(x, valid, keep, ok)
    got = valid.copy()
    assert kernels.interval_keep(x, got, keep=keep, ok=ok, n_threads=threads) == (outside, lo, hi)
    assert np.array_equal(got, want_valid)


def test_interval_keep_refuses_a_read_only_mask() -> None:
    valid = np.ones(4, bool)
    valid.flags.writeable = False
    with pytest.raises(TypeError, match="writeable"):
        kernels.interval_keep(np.zeros(4, np.float32), valid, keep=(0, 1), ok=(0, 1))


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_flag_counts_and_keep_and_gather_int_match_numpy(dtype: type, threads: int) -> None:
    rng = np.random.default_rng(threads)
    n_codes = np.iinfo(dtype).max + 1
    codes = rng.integers(0, n_codes, (37, 53)).astype(dtype)
    valid = rng.random(codes.shape) < 0.6
    flags = rng.integers(0, 4, n_codes).astype(np.uint8)
    f = flags[codes]
    other = rng.integers(0, 256, codes.shape).astype(np.uint8)
    other_flags = rng.integers(0, 4, 256).astype(np.uint8)
    g = other_flags[other]
    assert kernels.flag_counts((codes, other), (flags, other_flags), valid, n_threads=threads) == [
        (int((f & 1).sum()), int(((f >> 1) & 1)[valid].sum())),
        (int((g & 1).sum()), int(((g >> 1) & 1)[valid].sum()))]
    # Without a mask (validity not computed yet) bit 1 is counted anywhere too.
    assert kernels.flag_counts((codes, other), (flags, other_flags), None, n_threads=threads) == [
        (int((f & 1).sum()), int(((f >> 1) & 1).sum())), (int((g & 1).sum()), int(((g >> 1) & 1).sum()))]
    keep = rng.random(n_codes) < 0.5
    out = valid.copy()
    assert kernels.and_keep(out, codes, keep, n_threads=threads) == 0
    assert np.array_equal(out, valid & keep[codes])
    out = valid.copy()
    # Marks are counted over every pixel (refusals hold anywhere), in the same pass.
    assert kernels.and_keep(out, codes, keep, flags, n_threads=threads) == int((flags[codes] != 0).sum())
    assert np.array_equal(out, valid & keep[codes])
    # overwrite ignores what the mask held (here its negation), so np.empty will do.
    out = ~valid
    marked = kernels.and_keep(out, codes, keep, flags, overwrite=True, n_threads=threads)
    assert marked == int((flags[codes] != 0).sum())
    assert np.array_equal(out, keep[codes])
    # A packed table kept across frames stands for keep and marks.
    out = valid.copy()
    packed = kernels.pack_keep(keep, flags, n_codes)
    assert kernels.and_keep(out, codes, packed=packed, n_threads=threads) == int((flags[codes] != 0).sum())
    assert np.array_equal(out, valid & keep[codes])
    with pytest.raises(TypeError, match="not both"):
        kernels.and_keep(out, codes, keep, packed=packed)
    with pytest.raises(TypeError, match="packed: expected uint8 with an entry per"):
        kernels.and_keep(out, codes, packed=packed[:-1].copy())
    table = rng.integers(-1, 7, n_codes).astype(np.int32)
    assert np.array_equal(kernels.gather_int(table, codes, n_threads=threads), table[codes])
    narrow = kernels.gather_int(table.astype(np.int8), codes, n_threads=threads)
    assert narrow.dtype == np.int8 and np.array_equal(narrow, table[codes])


@settings(max_examples=60, deadline=None)
@given(data=st.data(), n_channels=st.integers(1, 4), n_boxes=st.integers(0, 64), threads=st.integers(1, 3),
       eight_bit=st.booleans())
def test_lut_over_separate_planes_matches_the_oracle(data: st.DataObject, n_channels: int, n_boxes: int,
                                                     threads: int, eight_bit: bool) -> None:
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    h, w = 17, 29
    top = 256 if eight_bit else 65536
    codes = rng.integers(0, top, (n_channels, h, w)).astype(np.uint8 if eight_bit else np.uint16)
    values = [rng.random(65536).astype(np.float32) for _ in range(n_channels)]
    lo = rng.random((n_boxes, n_channels)).astype(np.float32) * 0.6
    hi = lo + rng.random((n_boxes, n_channels)).astype(np.float32) * 0.6
    free = rng.random((n_boxes, n_channels)) < 0.2
    lo[free], hi[free] = -np.inf, np.inf
    n_classes = int(rng.integers(1, 6))
    box_class = rng.integers(1, n_classes + 1, n_boxes).astype(np.int32)
    class_ids = np.arange(n_classes + 1, dtype=np.uint16) * 3
    valid = rng.random((h, w)) < 0.8
    gt = rng.integers(-1, n_classes + 1, (h, w)).astype(np.int32)
    luts = kernels.build_luts(lo, hi, values)
    got = kernels.classify_planes_lut(tuple(codes), luts, valid, box_class, class_ids, gt, n_threads=threads)
    labels, confusion = classify_confusion_lut_reference(codes.astype(np.int64), values, lo, hi, box_class,
                                                         class_ids, gt, valid)
    assert np.array_equal(got.labels, labels)
    assert np.array_equal(got.confusion, confusion)
    assert got.ignored == int((gt < 0).sum())
    # The same truth as stored codes and a per-code class table, looked up in the kernel.
    gt_table = rng.integers(-1, n_classes + 1, 256).astype(np.int32)
    gt_codes = rng.integers(0, 256, (h, w)).astype(np.uint8)
    by_code = kernels.classify_planes_lut(tuple(codes), luts, valid, box_class, class_ids, None,
                                          gt_codes=gt_codes, gt_table=gt_table, n_threads=threads)
    _, want = classify_confusion_lut_reference(codes.astype(np.int64), values, lo, hi, box_class, class_ids,
                                               gt_table[gt_codes], valid)
    assert np.array_equal(by_code.labels, labels) and np.array_equal(by_code.confusion, want)
    assert by_code.ignored == int((gt_table[gt_codes] < 0).sum())
    # Narrow words (uint8 up to 8 boxes) take the kernel's per-word tables instead of the bit search.
    narrow = kernels.classify_planes_lut(tuple(codes), kernels.narrow_luts(luts, n_boxes), valid, box_class,
                                         class_ids, None, gt_codes=gt_codes, gt_table=gt_table, n_threads=threads)
    assert np.array_equal(narrow.labels, labels) and np.array_equal(narrow.confusion, want)
    assert narrow.ignored == by_code.ignored
    # Read-only tables take the path that keeps lut_prep's share per rule set: the same results, twice.
    kept = [a.copy() for a in (kernels.narrow_luts(luts, n_boxes), box_class, class_ids, gt_table)]
    for a in kept:
        a.flags.writeable = False
    for _ in range(2):
        again = kernels.classify_planes_lut(tuple(codes), kept[0], valid, kept[1], kept[2], None, gt_codes=gt_codes,
                                            gt_table=kept[3], n_threads=threads)
        assert np.array_equal(again.labels, labels) and np.array_equal(again.confusion, want)
    # 16-bit truth codes (a half-float stencil's bits) with narrow words: each pixel's cell from two loads.
    wide_table = rng.integers(-1, n_classes + 1, 65536).astype(np.int32)
    wide_codes = rng.integers(0, 65536, (h, w)).astype(np.uint16)
    wide = kernels.classify_planes_lut(tuple(codes), kernels.narrow_luts(luts, n_boxes), valid, box_class,
                                       class_ids, None, gt_codes=wide_codes, gt_table=wide_table, n_threads=threads)
    _, want = classify_confusion_lut_reference(codes.astype(np.int64), values, lo, hi, box_class, class_ids,
                                               wide_table[wide_codes], valid)
    assert np.array_equal(wide.labels, labels) and np.array_equal(wide.confusion, want)


@settings(max_examples=30, deadline=None)
@given(data=st.data(), n_channels=st.sampled_from([7, 9]), n_classes=st.sampled_from([2, 127, 128]),
       threads=st.integers(1, 3), with_valid=st.booleans())
def test_lut_words_over_many_channels_and_classes_match_the_oracle(data: st.DataObject, n_channels: int,
                                                                   n_classes: int, threads: int,
                                                                   with_valid: bool) -> None:
    # The table loads go four channels a pass, then two, then one: 7 and 9 channels take every
    # kind of pass, and a repeated one. Up to 127 classes, 8-bit words take label and histogram
    # cell from one packed load per pixel (the cells fit 16 bits); at 128 they no longer do, and
    # the kernel adds the truth code's cell to the word's class. Label ids reach 65535 here.
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    h, w = 11, 23
    n_boxes = 7
    codes = rng.integers(0, 65536, (n_channels, h, w)).astype(np.uint16)
    values = [rng.random(65536).astype(np.float32) for _ in range(n_channels)]
    lo = rng.random((n_boxes, n_channels)).astype(np.float32) * 0.3
    hi = lo + 0.75
    box_class = rng.integers(1, n_classes, n_boxes).astype(np.int32)
    class_ids = np.concatenate([[0], np.sort(rng.choice(np.arange(1, 65535), n_classes - 2, replace=False)),
                                [65535]]).astype(np.uint16)
    box_class[0] = n_classes - 1
    valid = rng.random((h, w)) < 0.8 if with_valid else None
    gt_table = rng.integers(-1, n_classes, 256).astype(np.int32)
    gt_codes = rng.integers(0, 256, (h, w)).astype(np.uint8)
    luts = kernels.narrow_luts(kernels.build_luts(lo, hi, values), n_boxes)
    got = kernels.classify_planes_lut(tuple(codes), luts, valid, box_class, class_ids, None, gt_codes=gt_codes,
                                      gt_table=gt_table, n_threads=threads)
    labels, confusion = classify_confusion_lut_reference(codes.astype(np.int64), values, lo, hi, box_class,
                                                         class_ids, gt_table[gt_codes],
                                                         np.ones((h, w), bool) if valid is None else valid)
    assert luts.dtype == np.uint8
    assert np.array_equal(got.labels, labels) and np.array_equal(got.confusion, confusion)
    assert got.ignored == int((gt_table[gt_codes] < 0).sum())


@settings(max_examples=60, deadline=None)
@given(data=st.data(), n_channels=st.integers(1, 3), n_boxes=st.integers(1, 63), threads=st.integers(1, 3),
       with_valid=st.booleans(), coded_truth=st.booleans())
def test_validity_tested_in_the_lut_pass_matches_the_oracle(data: st.DataObject, n_channels: int, n_boxes: int,
                                                            threads: int, with_valid: bool, coded_truth: bool) -> None:
    # A float plane that validity tests inside the pass (a depth's interval): the labels and
    # confusion of the oracle on the mask valid & lo < x < hi, and flagged counts the pixels
    # whose value lies outside [fine_lo, fine_hi] with those that carry a marked code.
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    h, w = 13, 37
    codes = rng.integers(0, 65536, (n_channels, h, w)).astype(np.uint16)
    values = [rng.random(65536).astype(np.float32) for _ in range(n_channels)]
    lo = rng.random((n_boxes, n_channels)).astype(np.float32) * 0.5
    hi = lo + 0.5
    box_class = rng.integers(1, 4, n_boxes).astype(np.int32)
    class_ids = np.arange(4, dtype=np.uint16) * 2
    luts = kernels.build_luts(lo, hi, values)
    marked = rng.random(65536) < 0.001
    luts[0] |= marked.astype(np.uint64) << np.uint64(n_boxes)
    special = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0, 1e-45, -1.0, 0.5, 1.0, 2.0, 3.0], np.float32)
    x = np.where(rng.random((h, w)) < 0.5, rng.choice(special, (h, w)),
                 rng.normal(1, 1.5, (h, w))).astype(np.float32)
    # The kept interval and the fine one independently: reversed-Z's lies inside its fine one,
    # far_to_inf's reaches below it (-inf) while its fine one reaches above (inf).
    edges = st.sampled_from([-np.inf, -1.0, 0.0, 0.5, 2.0, np.inf])
    kept, fine_bounds = (sorted(data.draw(st.lists(edges, min_size=2, max_size=2))) for _ in range(2))
    keep = kernels.KeepPlane(x, kept[0], kept[1], fine_bounds[0], fine_bounds[1])
    valid = rng.random((h, w)) < 0.8 if with_valid else None
    gt_table = rng.integers(-1, 4, 256).astype(np.int32)
    gt_codes = rng.integers(0, 256, (h, w)).astype(np.uint8)
    truth = dict(gt_codes=gt_codes, gt_table=gt_table) if coded_truth else {}
    got = kernels.classify_planes_lut(tuple(codes), kernels.narrow_luts(luts, n_boxes + 1), valid, box_class,
                                      class_ids, None if coded_truth else gt_table[gt_codes], flag_bit=n_boxes,
                                      keep=keep, n_threads=threads, **truth)
    with np.errstate(invalid="ignore"):
        mask = (np.ones((h, w), bool) if valid is None else valid) & (x > keep.lo) & (x < keep.hi)
        fine = (x >= keep.fine_lo) & (x <= keep.fine_hi)
    labels, confusion = classify_confusion_lut_reference(codes.astype(np.int64), values, lo, hi, box_class,
                                                         class_ids, gt_table[gt_codes], mask)
    assert np.array_equal(got.labels, labels) and np.array_equal(got.confusion, confusion)
    assert got.flagged == int((~fine | marked[codes[0]]).sum())


def test_a_kept_plane_is_checked() -> None:
    codes = (np.zeros((2, 2), np.uint16),)
    luts = np.zeros((1, kernels.LUT_SIZE), np.uint8)
    args = (codes, luts, None, np.ones(1, np.int32), np.arange(2, dtype=np.uint16), None)
    with pytest.raises(ValueError, match="need a flag_bit"):
        kernels.classify_planes_lut(*args, keep=kernels.KeepPlane(np.zeros((2, 2), np.float32), 0, 1, 0, 1))
    with pytest.raises(TypeError, match=r"keep\.x: expected dtype float32"):
        kernels.classify_planes_lut(*args, flag_bit=1, keep=kernels.KeepPlane(np.zeros((2, 2)), 0, 1, 0, 1))
    with pytest.raises(ValueError, match=r"keep\.x"):
        kernels.classify_planes_lut(*args, flag_bit=1, keep=kernels.KeepPlane(np.zeros((2, 3), np.float32), 0, 1, 0, 1))
    # Without a mask or a plane every pixel starts valid.
    got = kernels.classify_planes_lut(codes, np.ones((1, kernels.LUT_SIZE), np.uint8), *args[2:])
    assert got.labels.tolist() == [[1, 1], [1, 1]]


def test_lut_tables_changed_between_calls_are_used_as_changed() -> None:
    # Writable tables may change between frames, so nothing made from them is kept.
    codes = (np.arange(4, dtype=np.uint8).reshape(2, 2),)
    # uint8 words and 8-bit truth codes: labels and histogram cells come from per-word tables
    # made from class_ids and gt_table ahead of the pass.
    luts = kernels.narrow_luts(kernels.build_luts(np.zeros((1, 1), np.float32), np.full((1, 1), 1.5, np.float32),
                                                  [np.arange(kernels.LUT_SIZE, dtype=np.float32)]), 1)
    assert luts.dtype == np.uint8
    box_class, class_ids, valid = np.array([1], np.int32), np.array([0, 5], np.uint16), np.ones((2, 2), bool)
    gt_codes, gt_table = np.zeros((2, 2), np.uint8), np.zeros(256, np.int32)

    def run() -> tuple[list[list[int]], list[list[int]]]:
        got = kernels.classify_planes_lut(codes, luts, valid, box_class, class_ids, None, gt_codes=gt_codes,
                                          gt_table=gt_table)
        return got.labels.tolist(), got.confusion.tolist()

    assert run() == ([[5, 5], [0, 0]], [[2, 2], [0, 0]])
    class_ids[1] = 9
    gt_table[0] = 1
    assert run() == ([[9, 9], [0, 0]], [[0, 0], [2, 2]])
    # Nor from read-only views of them, which show what is written through the arrays they view.
    base_ids, base_table = class_ids, gt_table
    luts, box_class, class_ids, gt_table = (a.view() for a in (luts, box_class, class_ids, gt_table))
    for a in (luts, box_class, class_ids, gt_table):
        a.flags.writeable = False
    assert run() == ([[9, 9], [0, 0]], [[0, 0], [2, 2]])
    base_ids[1], base_table[0] = 4, 0
    assert run() == ([[4, 4], [0, 0]], [[2, 2], [0, 0]])


def test_kept_lut_tables_are_kept_per_truth_code_type_and_flag_bit() -> None:
    # The same read-only tables with 8- and 16-bit truth codes, and with and without a flag bit:
    # each combination gets the per-word tables it needs, in any order.
    rng = np.random.default_rng(5)
    codes = (rng.integers(0, 256, (6, 7)).astype(np.uint8),)
    codes[0][0, :2] = 3
    values = [np.arange(kernels.LUT_SIZE, dtype=np.float32)]
    luts = kernels.build_luts(np.array([[0], [100]], np.float32), np.array([[99.5], [255]], np.float32), values)
    # Code 3 is marked in the tables (the bit above both boxes), as decode marks codes to check.
    luts[0, 3] |= np.uint64(1 << 2)
    tables = [kernels.narrow_luts(luts, 3), np.array([1, 2], np.int32), np.array([0, 7, 9], np.uint16),
              rng.integers(-1, 3, 65536).astype(np.int32)]
    for t in tables:
        t.flags.writeable = False
    valid = rng.random((6, 7)) < 0.9
    valid[0, :2] = True
    narrow = rng.integers(0, 256, (6, 7)).astype(np.uint8)
    runs = [(narrow, None), (narrow.astype(np.uint16) * 257, None), (narrow, 2), (narrow.astype(np.uint16) * 257, 2)]
    want = {}
    for gt_codes, flag_bit in runs:
        # Writable copies are never kept: the reference for each combination.
        fresh = [t.copy() for t in tables]
        got = kernels.classify_planes_lut(codes, fresh[0], valid, fresh[1], fresh[2], None, gt_codes=gt_codes,
                                          gt_table=fresh[3], flag_bit=flag_bit)
        want[(gt_codes.dtype.str, flag_bit)] = (got.labels.tolist(), got.confusion.tolist(), got.flagged)
    assert len({str(v[1]) for v in want.values()}) == 2  # the code type changes the truth of some pixels
    assert [v[2] for v in want.values()] == [None, None, 2, 2]  # the marked code's two valid pixels
    for gt_codes, flag_bit in [*runs, *runs[::-1]]:
        got = kernels.classify_planes_lut(codes, tables[0], valid, tables[1], tables[2], None, gt_codes=gt_codes,
                                          gt_table=tables[3], flag_bit=flag_bit)
        assert (got.labels.tolist(), got.confusion.tolist(), got.flagged) == want[(gt_codes.dtype.str, flag_bit)]


def test_coded_truth_is_checked() -> None:
    args = ((np.zeros((2, 2), np.uint8),), np.zeros((1, 65536), np.uint8), np.ones((2, 2), bool),
            np.ones(1, np.int32), np.arange(2, dtype=np.uint16), None)
    with pytest.raises(ValueError, match=r"class indices in -1\.\.1, found 0\.\.2"):
        kernels.classify_planes_lut(*args, gt_codes=np.zeros((2, 2), np.uint8),
                                    gt_table=np.arange(256, dtype=np.int32) % 3)
    with pytest.raises(ValueError, match="every uint8 code"):
        kernels.classify_planes_lut(*args, gt_codes=np.zeros((2, 2), np.uint8), gt_table=np.zeros(10, np.int32))
    with pytest.raises(TypeError, match="give both"):
        kernels.classify_planes_lut(*args, gt_codes=np.zeros((2, 2), np.uint8))


def test_planes_of_mixed_code_types_are_refused() -> None:
    a = np.zeros((2, 2), np.uint8)
    b = np.zeros((2, 2), np.uint16)
    with pytest.raises(TypeError, match="all uint8 or all uint16"):
        kernels.classify_planes_lut((a, b), np.zeros((2, 65536), np.uint64), np.ones((2, 2), bool),
                                    np.zeros(0, np.int32), np.zeros(1, np.uint16), None)


@settings(max_examples=60, deadline=None)
@given(x=arrays(np.int32, st.integers(1, 300)), threads=st.integers(1, 3))
def test_int_range_matches_numpy(x: np.ndarray, threads: int) -> None:
    assert kernels.int_range(x, n_threads=threads) == (int(x.min()), int(x.max()))


@pytest.mark.parametrize("n_boxes", [1, 8, 9, 16, 17, 33, 64])
def test_narrow_tables_give_the_same_labels(n_boxes: int) -> None:
    rng = np.random.default_rng(n_boxes)
    codes = tuple(rng.integers(0, 65536, (23, 31)).astype(np.uint16) for _ in range(2))
    values = [rng.random(65536).astype(np.float32) for _ in range(2)]
    lo = rng.random((n_boxes, 2)).astype(np.float32) * 0.5
    hi = lo + 0.5
    luts = kernels.build_luts(lo, hi, values)
    narrow = kernels.narrow_luts(luts, n_boxes)
    assert narrow.dtype.itemsize * 8 >= n_boxes and (n_boxes > 8 or narrow.dtype == np.uint8)
    box_class = rng.integers(1, 4, n_boxes).astype(np.int32)
    args = (np.ones((23, 31), bool), box_class, np.arange(4, dtype=np.uint16), np.zeros((23, 31), np.int32))
    wide = kernels.classify_planes_lut(codes, luts, *args)
    small = kernels.classify_planes_lut(codes, narrow, *args)
    assert np.array_equal(wide.labels, small.labels) and np.array_equal(wide.confusion, small.confusion)
    with pytest.raises(ValueError, match="hold at most"):
        kernels.classify_planes_lut(codes, narrow, args[0], np.ones(narrow.dtype.itemsize * 8 + 1, np.int32),
                                    *args[2:])


@pytest.mark.parametrize("n_boxes", [1, 7, 8, 31, 63])
@pytest.mark.parametrize("threads", [1, 2])
def test_a_spare_table_bit_counts_marked_codes_and_is_no_box(n_boxes: int, threads: int) -> None:
    rng = np.random.default_rng(n_boxes)
    h, w = 29, 31
    codes = tuple(rng.integers(0, 65536, (h, w)).astype(np.uint16) for _ in range(3))
    values = [rng.random(65536).astype(np.float32) for _ in range(3)]
    lo = rng.random((n_boxes, 3)).astype(np.float32) * 0.5
    hi = lo + 0.5
    luts = kernels.build_luts(lo, hi, values)
    marked = [rng.random(65536) < 0.01 for _ in range(3)]
    with_bit = luts.copy()
    for c in range(3):
        with_bit[c] |= marked[c].astype(np.uint64) << np.uint64(n_boxes)
    box_class = rng.integers(1, 4, n_boxes).astype(np.int32)
    args = (rng.random((h, w)) < 0.8, box_class, np.arange(4, dtype=np.uint16), None)
    plain = kernels.classify_planes_lut(codes, kernels.narrow_luts(luts, n_boxes), *args, n_threads=threads)
    flagged = kernels.classify_planes_lut(codes, kernels.narrow_luts(with_bit, n_boxes + 1), *args,
                                          flag_bit=n_boxes, n_threads=threads)
    assert np.array_equal(plain.labels, flagged.labels)
    n_marked = int(np.logical_or.reduce([marked[c][codes[c]] for c in range(3)]).sum())
    assert flagged.flagged == n_marked > 0
    # With coded truth too (per-word tables up to 7 boxes and the bit, the bit search above): the
    # confusion and count of the class-index truth, the same marks.
    gt_table = rng.integers(-1, 4, 256).astype(np.int32)
    gt_codes = rng.integers(0, 256, (h, w)).astype(np.uint8)
    want = kernels.classify_planes_lut(codes, kernels.narrow_luts(luts, n_boxes), *args[:3], gt_table[gt_codes],
                                       n_threads=threads)
    by_code = kernels.classify_planes_lut(codes, kernels.narrow_luts(with_bit, n_boxes + 1), *args[:3], None,
                                          gt_codes=gt_codes, gt_table=gt_table, flag_bit=n_boxes, n_threads=threads)
    assert np.array_equal(by_code.labels, plain.labels) and np.array_equal(by_code.confusion, want.confusion)
    assert by_code.ignored == want.ignored == int((gt_table[gt_codes] < 0).sum())
    assert by_code.flagged == n_marked
    with pytest.raises(ValueError, match="flag_bit"):
        kernels.classify_planes_lut(codes, kernels.narrow_luts(luts, n_boxes), *args, flag_bit=n_boxes - 1)
