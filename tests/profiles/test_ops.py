"""Every decode op against its inverse encoder, on fixed values and on hypothesis arrays."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gbuftools.profiles.ops import OPS, OpInputError

unit_floats = hnp.arrays(np.float32, hnp.array_shapes(min_dims=1, max_dims=2, max_side=16),
                         elements=st.floats(0, 1, width=32))


def dec(name: str, x: np.ndarray, **p: object) -> np.ndarray:
    spec = OPS[name]
    params = {q.name: q.default for q in spec.params} | p
    return spec.decode(x, params)


def enc(name: str, x: np.ndarray, **p: object) -> np.ndarray:
    spec = OPS[name]
    params = {q.name: q.default for q in spec.params} | p
    return spec.encode(x, params)


def test_every_op_is_documented_with_a_source_and_precision() -> None:
    for spec in OPS.values():
        assert spec.doc and spec.source and spec.precision, spec.name


@pytest.mark.parametrize("bits", [2, 8, 10, 16])
def test_quantize_is_exact_on_codes_from_every_storage(bits: int) -> None:
    scale = 2**bits - 1
    codes = np.arange(scale + 1, dtype=np.float64)
    exact = (codes / scale).astype(np.float32)
    as_half = exact.astype(np.float16).astype(np.float32)
    as_u16 = (np.floor(codes / scale * 65535 + 0.5) / 65535).astype(np.float32)
    # half floats carry 11 significant bits, so they hold codes of up to 10-bit targets exactly.
    stored_forms = (exact, as_u16, as_half) if bits <= 10 else (exact, as_u16)
    for stored in stored_forms:
        assert np.array_equal(dec("quantize", stored, bits=bits), exact)
        assert np.array_equal(dec("unorm_to_uint", stored, bits=bits), codes.astype(np.uint32))


@given(unit_floats, st.sampled_from([2, 8, 10, 16]))
def test_quantize_error_is_at_most_half_a_code(x: np.ndarray, bits: int) -> None:
    q = dec("quantize", x, bits=bits)
    assert np.all(np.abs(q.astype(np.float64) - x) <= 0.5 / (2**bits - 1) + 1e-7)
    assert np.array_equal(dec("quantize", q, bits=bits), q)


def test_unorm_ops_reject_nan_and_out_of_range() -> None:
    with pytest.raises(OpInputError, match="non-finite"):
        dec("quantize", np.array([0.5, np.nan], np.float32), bits=8)
    with pytest.raises(OpInputError, match=r"\[0, 1\]"):
        dec("unorm_to_uint", np.array([0.5, 1.5], np.float32), bits=8)


def test_unorm_to_uint_passes_integer_codes_through() -> None:
    codes = np.array([0, 7, 255], np.uint32)
    assert np.array_equal(dec("unorm_to_uint", codes, bits=8), codes)


@given(hnp.arrays(np.uint32, st.integers(1, 64), elements=st.integers(0, 15)),
       hnp.arrays(np.uint32, st.integers(1, 64), elements=st.integers(0, 15)))
def test_bitfield_and_bitmask_split_a_packed_byte(lo: np.ndarray, hi: np.ndarray) -> None:
    n = min(lo.size, hi.size)
    lo, hi = lo[:n], hi[:n] << 4
    packed = enc("bitfield", lo, lsb=0, width=4) | enc("bitmask", hi, mask=0xF0)
    assert np.array_equal(dec("bitfield", packed, lsb=0, width=4), lo)
    assert np.array_equal(dec("bitmask", packed, mask=0xF0), hi)


def test_bitfield_encode_refuses_values_too_wide() -> None:
    with pytest.raises(OpInputError, match="4 bits"):
        enc("bitfield", np.array([16], np.uint32), lsb=0, width=4)


@given(hnp.arrays(np.float32, st.integers(1, 64), elements=st.floats(-1, 1, width=32)))
def test_unorm_to_snorm_round_trip(x: np.ndarray) -> None:
    assert np.allclose(dec("unorm_to_snorm", enc("unorm_to_snorm", x)), x, atol=1e-7)


@given(hnp.arrays(np.float32, (8, 3), elements=st.floats(-1, 1, width=32)))
def test_normalize_gives_unit_vectors_and_keeps_zero(v: np.ndarray) -> None:
    out = dec("normalize", v)
    length = np.linalg.norm(v.astype(np.float64), axis=-1)
    unit = np.linalg.norm(out.astype(np.float64), axis=-1)
    nonzero = length > 1e-6
    assert np.allclose(unit[nonzero], 1.0, atol=1e-6)
    assert np.all(out[length == 0] == 0)


@given(hnp.arrays(np.float32, st.integers(1, 40), elements=st.sampled_from(
    [0.0, 0.04, 0.05, 0.0500001, 0.06, 1.0, 3e38, np.inf, np.nan]).map(np.float32)),
    st.sampled_from([0.05, 0.04, 0.0, 3.2e38]))
@example(np.array([0.04, 0.06], np.float32), 0.05)  # middle values straddling the limit, their mean above it
@example(np.array([0.0, 0.06], np.float32), 0.05)  # and below it
@example(np.array([0.0, 0.06, 0.06], np.float32), 0.05)
@example(np.array([0.0, 0.0, 0.06], np.float32), 0.05)
@example(np.array([3e38, 3e38], np.float32), 3.2e38)  # below the limit, their mean inf
def test_the_unit_check_median_decides_as_np_median(x: np.ndarray, limit: float) -> None:
    # Ties, values on either side of a limit that float32 cannot hold, overflow, infinities and NaN.
    from gbuftools.profiles.ops import _median_exceeds

    with np.errstate(over="ignore"):
        assert _median_exceeds(x, limit) == (float(np.median(x)) > limit)


def test_srgb_known_values() -> None:
    x = np.array([0.0, 0.04045, 0.5, 1.0], np.float32)
    assert np.allclose(dec("srgb_to_linear", x), [0.0, 0.04045 / 12.92, 0.21404114, 1.0], atol=1e-7)


def test_srgb_round_trip_is_exact_on_every_8bit_code() -> None:
    codes = (np.arange(256) / 255).astype(np.float32)
    linear = dec("srgb_to_linear", codes)
    assert np.array_equal(dec("quantize", enc("srgb_to_linear", linear), bits=8), codes)
    assert np.array_equal(dec("quantize", dec("linear_to_srgb", linear), bits=8), codes)


@given(unit_floats)
def test_srgb_round_trip(x: np.ndarray) -> None:
    assert np.allclose(dec("srgb_to_linear", enc("srgb_to_linear", x)), x, atol=2e-6)


@given(unit_floats)
def test_one_minus_is_its_own_inverse(x: np.ndarray) -> None:
    assert np.allclose(dec("one_minus", enc("one_minus", x)), x, atol=1e-7)


@given(hnp.arrays(np.float32, st.integers(1, 64), elements=st.floats(1.0, 1e6, width=32)),
       st.floats(0.1, 100.0))
def test_reversed_z_round_trip(z: np.ndarray, near: float) -> None:
    z = z * np.float32(near)
    out = dec("reversed_z_to_view_depth", enc("reversed_z_to_view_depth", z, near=near), near=near)
    assert np.allclose(out, z, rtol=1e-6)


def test_reversed_z_sky_is_inf_and_negative_is_an_error() -> None:
    out = dec("reversed_z_to_view_depth", np.array([0.0, 1.0, 0.5], np.float32), near=10.0)
    assert np.array_equal(out, [np.inf, 10.0, 20.0])
    assert enc("reversed_z_to_view_depth", out, near=10.0)[0] == 0
    with pytest.raises(OpInputError, match=">= 0"):
        dec("reversed_z_to_view_depth", np.array([-0.1], np.float32), near=10.0)
    with pytest.raises(OpInputError, match="finite"):
        dec("reversed_z_to_view_depth", np.array([np.nan], np.float32), near=10.0)


@given(hnp.arrays(np.float32, st.integers(1, 64), elements=st.floats(0, 1000, width=32)))
def test_indirect_irradiance_round_trip(lum: np.ndarray) -> None:
    out = dec("decode_indirect_irradiance", enc("decode_indirect_irradiance", lum))
    assert np.allclose(out, lum, rtol=1e-4, atol=1e-6)


def test_indirect_irradiance_8bit_precision_matches_the_stated_2_percent() -> None:
    lum = np.geomspace(0.05, 200, 2000).astype(np.float32)
    stored = dec("quantize", enc("decode_indirect_irradiance", lum), bits=8)
    rel = np.abs(dec("decode_indirect_irradiance", stored) / lum - 1)
    assert rel.max() < 0.025


@given(hnp.arrays(np.float32, st.integers(1, 64), elements=st.floats(-1e4, 1e4, width=32)),
       st.floats(0.01, 100))
def test_scale_round_trip(x: np.ndarray, factor: float) -> None:
    assert np.allclose(dec("scale", enc("scale", x, factor=factor), factor=factor), x,
                       rtol=1e-6, atol=1e-6)


def test_far_to_inf() -> None:
    x = np.array([5.0, 65504.0, np.inf], np.float32)
    assert np.array_equal(dec("far_to_inf", x, threshold=65504.0), [5.0, np.inf, np.inf])
    assert np.array_equal(dec("far_to_inf", enc("far_to_inf", x[:1], threshold=65504.0),
                              threshold=65504.0), [5.0])


@settings(max_examples=30)
@given(hnp.arrays(np.float32, (4, 3), elements=st.floats(-1, 1, width=32) | st.just(np.nan)))
def test_float_ops_never_raise_on_nan_vectors(v: np.ndarray) -> None:
    for name in ("unorm_to_snorm", "normalize", "srgb_to_linear", "one_minus"):
        out = dec(name, v)
        assert out.shape == v.shape and out.dtype == np.float32
