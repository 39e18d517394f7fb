"""The lookup-table kernel against the float oracle: exact for any per-channel decode of the codes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gbuftools.kernels import LUT_SIZE, build_luts, classify_confusion, classify_confusion_lut, gather_codes
from tests.reference import classify_confusion_lut_reference

HALF = np.arange(LUT_SIZE, dtype=np.uint32).astype(np.uint16).view(np.float16).astype(np.float32)
UNORM8 = np.full(LUT_SIZE, np.nan, np.float32)
UNORM8[:256] = np.arange(256, dtype=np.float32) / np.float32(255)
SMOOTH8 = np.where(np.isnan(UNORM8), np.nan, np.float32(1) - UNORM8).astype(np.float32)


def run_both(codes, values, lo, hi, box_class, class_ids, gt, valid, n_threads=2):
    luts = build_luts(lo, hi, values)
    got = classify_confusion_lut(codes, luts, valid, box_class, class_ids, gt, n_threads=n_threads)
    labels, confusion = classify_confusion_lut_reference(codes, values, lo, hi, box_class, class_ids,
                                                         gt, valid)
    assert np.array_equal(got.labels, labels)
    if gt is None:
        assert got.confusion is None
    else:
        assert np.array_equal(got.confusion, confusion)
    return got


def test_half_codes_at_the_bounds_nan_and_inf() -> None:
    values = np.array([0.25, 0.5, 0.75, np.nan, np.inf, -np.inf, 0.5], np.float16)
    codes = values.view(np.uint16).reshape(1, 1, -1).copy()
    lo = np.array([[0.25], [0.5]], np.float32)
    hi = np.array([[0.5], [np.inf]], np.float32)
    got = run_both(codes, [HALF], lo, hi, np.array([1, 2], np.int32), np.array([0, 10, 20], np.uint16),
                   np.zeros((1, 7), np.int32), np.ones((1, 7), bool))
    assert got.labels.tolist() == [[10, 10, 20, 0, 20, 0, 10]]


def test_a_decode_chain_is_applied_through_the_table() -> None:
    # Unity-style smoothness in 8 bits: roughness = 1 - code/255, bounded [0.2, 0.4].
    codes = np.arange(256, dtype=np.uint16).reshape(1, 1, 256)
    lo, hi = np.array([[0.2]], np.float32), np.array([[0.4]], np.float32)
    got = run_both(codes, [SMOOTH8], lo, hi, np.array([1], np.int32), np.array([0, 1], np.uint16), None,
                   np.ones((1, 256), bool))
    inside = np.nonzero(got.labels[0])[0]
    # Bounds snap to codes: exactly the codes whose float32 decode is inside, one run of
    # them. (1 - 204/255 is 0.19999999 in float32, just below the bound 0.2.)
    assert inside.tolist() == list(range(153, 204))


def test_equals_the_compare_kernel_on_decoded_planes() -> None:
    rng = np.random.default_rng(3)
    codes = rng.integers(0, 256, (3, 40, 50)).astype(np.uint16)
    planes = np.stack([UNORM8[codes[c]] for c in range(3)])
    lo = rng.random((16, 3)).astype(np.float32) * 0.6
    hi = (lo + rng.random((16, 3)).astype(np.float32) * 0.5).astype(np.float32)
    lo[rng.random((16, 3)) < 0.3] = -np.inf
    box_class = rng.integers(1, 5, 16).astype(np.int32)
    class_ids = np.array([0, 3, 5, 7, 9], np.uint16)
    gt = rng.integers(-1, 5, (40, 50)).astype(np.int32)
    valid = rng.random((40, 50)) < 0.9
    a = run_both(codes, [UNORM8] * 3, lo, hi, box_class, class_ids, gt, valid)
    b = classify_confusion(planes, valid, lo, hi, box_class, class_ids, gt)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.confusion, b.confusion)


def test_identical_at_every_thread_count() -> None:
    rng = np.random.default_rng(5)
    codes = rng.integers(0, LUT_SIZE, (2, 64, 64)).astype(np.uint16)
    lo = np.array([[-1.0, 0.0], [0.5, -np.inf]], np.float32)
    hi = np.array([[1.0, np.inf], [2.0, 4.0]], np.float32)
    args = (codes, build_luts(lo, hi, [HALF, HALF]), np.ones((64, 64), bool), np.array([1, 2], np.int32),
            np.array([0, 1, 2], np.uint16), rng.integers(0, 3, (64, 64)).astype(np.int32))
    ref = classify_confusion_lut(*args, n_threads=1)
    for n in (2, 3, 7):
        got = classify_confusion_lut(*args, n_threads=n)
        assert np.array_equal(got.labels, ref.labels) and np.array_equal(got.confusion, ref.confusion)


def test_sixty_four_boxes_and_refusals() -> None:
    lo = np.linspace(0, 0.98, 64, dtype=np.float32).reshape(64, 1)
    hi = (lo + np.float32(0.02)).astype(np.float32)
    box_class = (np.arange(64) % 3 + 1).astype(np.int32)
    codes = np.arange(256, dtype=np.uint16).reshape(1, 16, 16)
    run_both(codes, [UNORM8], lo, hi, box_class, np.array([0, 1, 2, 3], np.uint16),
             np.zeros((16, 16), np.int32), np.ones((16, 16), bool))
    with pytest.raises(ValueError, match="at most 64 boxes"):
        build_luts(np.zeros((65, 1), np.float32), np.ones((65, 1), np.float32), [UNORM8])
    with pytest.raises(TypeError, match="codes: expected dtype uint16"):
        classify_confusion_lut(codes.astype(np.int32), build_luts(lo, hi, [UNORM8]), np.ones((16, 16), bool),
                               box_class, np.array([0, 1, 2, 3], np.uint16), None)
    with pytest.raises(ValueError, match="luts: expected shape"):
        classify_confusion_lut(codes, np.zeros((2, LUT_SIZE), np.uint64), np.ones((16, 16), bool),
                               box_class, np.array([0, 1, 2, 3], np.uint16), None)


@given(st.integers(0, 2**32 - 1), st.integers(1, 64), st.integers(1, 3), st.booleans())
def test_matches_the_oracle_on_random_frames(seed: int, n_boxes: int, n_channels: int, half: bool) -> None:
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(1, 9)), int(rng.integers(1, 9))
    table = HALF if half else UNORM8
    high = LUT_SIZE if half else 256
    codes = rng.integers(0, high, (n_channels, h, w)).astype(np.uint16)
    lo = rng.choice(np.array([-np.inf, 0.0, 0.25, 0.5, 1.0], np.float32), (n_boxes, n_channels))
    hi = np.maximum(lo, rng.choice(np.array([0.0, 0.5, 1.0, np.inf], np.float32), (n_boxes, n_channels)))
    k = int(rng.integers(2, 6))
    box_class = rng.integers(1, k, n_boxes).astype(np.int32)
    class_ids = np.array([0, *rng.choice(np.arange(1, 60000), k - 1, replace=False)], np.uint16)
    gt = rng.integers(-1, k, (h, w)).astype(np.int32)
    valid = rng.random((h, w)) < 0.8
    run_both(codes, [table] * n_channels, lo.astype(np.float32), hi.astype(np.float32), box_class,
             class_ids, gt, valid, n_threads=int(rng.integers(1, 4)))


@given(st.integers(0, 2**32 - 1), st.sampled_from([np.uint8, np.uint16]), st.booleans(), st.integers(1, 4))
def test_gather_codes_equals_numpy_take(seed: int, code_type: type, integer: bool, n_threads: int) -> None:
    rng = np.random.default_rng(seed)
    size = np.iinfo(code_type).max + 1
    if integer:
        table = rng.integers(0, 2**32 - 1, size, dtype=np.uint64).astype(np.uint32)
        marker_present = bool(rng.random() < 0.3)
        if marker_present:
            table[int(rng.integers(0, size))] = 0xFFFFFFFF
    else:
        table = rng.standard_normal(size).astype(np.float32)
        marker_present = bool(rng.random() < 0.3)
        if marker_present:
            table[int(rng.integers(0, size))] = np.nan
    codes = rng.integers(0, size, (int(rng.integers(1, 40)), int(rng.integers(1, 40)))).astype(code_type)
    out, refused = gather_codes(table, codes, n_threads=n_threads)
    want = table[codes]
    assert np.array_equal(out, want, equal_nan=True)
    expected = bool(np.isnan(want).any()) if not integer else bool((want == 0xFFFFFFFF).any())
    assert refused == expected


@given(st.integers(0, 2**32 - 1), st.integers(1, 4))
def test_octahedral_kernel_equals_the_numpy_oracle(seed: int, n_threads: int) -> None:
    from gbuftools.kernels import octahedral_decode
    from tests.reference import octahedral_decode_reference

    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (int(rng.integers(1, 30)), int(rng.integers(1, 30)), 2)).astype(np.float32)
    p[0, 0] = 0.0  # the pole
    got = octahedral_decode(p, n_threads=n_threads)
    want = octahedral_decode_reference(p)
    assert got.shape == (*p.shape[:-1], 3)
    assert np.abs(got - want).max() <= 2e-7
    assert np.allclose(np.linalg.norm(got.astype(np.float64), axis=-1), 1, atol=1e-6)


@given(st.integers(0, 2**32 - 1), st.integers(1, 4))
def test_normalize_kernel_equals_the_numpy_oracle(seed: int, n_threads: int) -> None:
    from gbuftools.kernels import normalize3
    from tests.reference import normalize3_reference

    rng = np.random.default_rng(seed)
    v = rng.uniform(-1, 1, (int(rng.integers(1, 30)), int(rng.integers(1, 30)), 3)).astype(np.float32)
    v[0, 0] = 0.0  # a cleared pixel
    v[-1, -1, 1] = np.nan
    got, length = normalize3(v, n_threads=n_threads)
    want, want_length = normalize3_reference(v)
    assert got.shape == v.shape and length.shape == v.shape[:-1]
    assert np.array_equal(got, want, equal_nan=True) and np.array_equal(length, want_length, equal_nan=True)


@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.integers(2, 4))
def test_vector_stats_kernel_equals_the_numpy_oracle(seed: int, n_threads: int, components: int) -> None:
    from gbuftools.kernels import vector_stats
    from tests.reference import vector_stats_reference

    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 30)), int(rng.integers(1, 30)))
    x = rng.uniform(-1, 1, (*shape, components)).astype(np.float32)
    x[rng.random(x.shape) < 0.05] = np.nan
    x[rng.random(shape) < 0.1] *= np.float32(0.1)  # short vectors
    # Infinities and signed zeros, which the kernel orders by their bits (a zero bound's sign is
    # not compared: -0.0 == 0.0, and numpy's min keeps whichever zero it meets first).
    special = rng.random(x.shape) < 0.03
    x[special] = rng.choice(np.array([np.inf, -np.inf, 0.0, -0.0], np.float32), size=int(special.sum()))
    valid = rng.random(shape) < rng.choice([0.0, 0.7, 1.0])
    assert vector_stats(x, valid, n_threads=n_threads) == vector_stats_reference(x, valid)


@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.sampled_from([np.uint8, np.uint16]), st.integers(2, 4))
def test_gather_components_equals_indexing_each_table(seed: int, n_threads: int, dtype: type, k: int) -> None:
    from gbuftools.kernels import gather_components

    rng = np.random.default_rng(seed)
    size = np.iinfo(dtype).max + 1
    tables = [rng.random(size, dtype=np.float32) for _ in range(k)]
    shape = (int(rng.integers(1, 30)), int(rng.integers(1, 30)))
    codes = [rng.integers(0, size, shape).astype(dtype) for _ in range(k)]
    got, refused = gather_components(tables, codes, n_threads=n_threads)
    assert np.array_equal(got, np.stack([t[c] for t, c in zip(tables, codes, strict=True)], axis=-1))
    assert not refused
    tables[-1][codes[-1][0, 0]] = np.nan
    assert gather_components(tables, codes, n_threads=n_threads)[1]


@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.sampled_from([np.uint8, np.uint16]), st.integers(0, 40),
       st.integers(1, 70))
def test_gather_normalize_equals_gathering_then_normalizing(seed: int, n_threads: int, dtype: type, step: int,
                                                            block: int) -> None:
    from gbuftools.kernels import gather_normalize3
    from tests.reference import gather_normalize3_reference

    rng = np.random.default_rng(seed)
    size = np.iinfo(dtype).max + 1
    tables = [rng.uniform(-1, 1, size).astype(np.float32) for _ in range(3)]
    # Code 0 is a cleared texel in every component, code 1 zero; the rest of the specials
    # (a square that underflows, infinities, the largest float, a subnormal) land anywhere.
    specials = np.array([-0.0, 1e-30, np.inf, -np.inf, 3.4e38, 1e-45], np.float32)
    for t in tables:
        t[0], t[1] = -1, 0
        t[rng.integers(2, size, specials.size)] = specials
    shape = (int(rng.integers(1, 30)), int(rng.integers(1, 30)))
    cleared, zero = rng.random(shape) < 0.2, rng.random(shape) < 0.1
    codes = [np.where(cleared, 0, np.where(zero, 1, rng.integers(0, size, shape))).astype(dtype) for _ in range(3)]
    if rng.random() < 0.5:
        tables[int(rng.integers(0, 3))][codes[0].flat[int(rng.integers(0, codes[0].size))]] = np.nan
    got = gather_normalize3(tables, codes, sample_step=step, block=block, n_threads=n_threads)
    want = gather_normalize3_reference(tables, codes, step)
    assert got[0].shape == (*shape, 3) and got[1] == want[1]
    for a, b in zip(got[::2], want[::2], strict=True):
        assert np.array_equal(a, b, equal_nan=True)
    assert np.array_equal(got[3], want[3], equal_nan=True)
