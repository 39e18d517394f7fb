"""numba kernels for element-wise scalar decodes and masked range statistics; no input checks here.

Each mirrors a numpy expression in ``gbuftools/profiles/ops.py`` or
``gbuftools/decode.py`` operation for operation in the same float type, so the
results are bit-identical; ``tests/kernels/test_scalar_kernels.py`` holds them
against those numpy versions.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._chunks import span
from gbuftools.kernels._config import NJIT, PARALLEL_NJIT

_F32_RO = types.Array(types.float32, 1, "C", readonly=True)
_F32_RW = types.Array(types.float32, 1, "C")
_I64_RW = types.Array(types.int64, 1, "C")

# Chunk partials (counts, minima) are arrays the caller allocates and reduces: an array
# created or reduced inside a parallel kernel becomes a parfor of its own, and under the
# OpenMP threading layer such a kernel cost ~24 ms per call here instead of ~1 ms.


@njit([types.void(_F32_RO, types.float32, types.Array(t, 1, "C"), _I64_RW)
       for t in (types.uint32, types.uint16, types.uint8)], **PARALLEL_NJIT)
def unorm_codes(x: NDArray[np.float32], scale: np.float32, out: NDArray[np.uint32], bad: NDArray[np.int64]) -> None:
    """UNORM codes floor(x * scale + 0.5) clipped to [0, scale], in float32 as ops._codes
    computes them for up to 12 bits; ``bad[t]`` counts chunk t's values outside the accepted
    domain (non-finite, or beyond [0, 1] by more than 1e-3), whose codes are meaningless."""
    n = x.shape[0]
    n_chunks = bad.shape[0]
    half = np.float32(0.5)
    lo = np.float32(-1e-3)
    hi = np.float32(1.0 + 1e-3)
    zero = np.float32(0.0)
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        xs = x[start:stop]
        os_ = out[start:stop]
        count = 0
        for i in range(xs.shape[0]):
            v = xs[i]
            # NaN fails both comparisons, so it counts as outside.
            count += np.int64(not (v >= lo and v <= hi))
            c = np.floor(v * scale + half)
            c = min(max(c, zero), scale)
            os_[i] = c if c == c else zero
        bad[t] = count


@njit(types.void(_F32_RO, types.float32, _F32_RW, _I64_RW), **PARALLEL_NJIT)
def reversed_z(d: NDArray[np.float32], near: np.float32, out: NDArray[np.float32], bad: NDArray[np.int64]) -> None:
    """Planar depth near / d (inf where d == 0) in float32; ``bad[t]`` counts chunk t's
    device depths that are not finite or negative."""
    n = d.shape[0]
    n_chunks = bad.shape[0]
    zero = np.float32(0.0)
    inf = np.float32(np.inf)
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        ds = d[start:stop]
        os_ = out[start:stop]
        count = 0
        for i in range(ds.shape[0]):
            v = ds[i]
            count += np.int64(not (v >= zero and v < inf))
            os_[i] = near / v if v > zero else inf
        bad[t] = count


@njit(**NJIT)
def _order_key(b: np.int32) -> np.int32:
    """A float32's bits as an int32 whose order is the float order (see _span_stats)."""
    return b ^ ((b >> 31) & np.int32(0x7FFFFFFF))


@njit(**NJIT)
def _unkey(lo: np.int32, hi: np.int32) -> tuple[float, float]:
    """The floats of a (min, max) pair of order keys (see _span_stats); a neutral key that
    survived means no valid number: +inf / -inf."""
    keys = np.array([lo, hi], np.int32)
    keys ^= (keys >> 31) & np.int32(0x7FFFFFFF)
    values = keys.view(np.float32)
    return (np.float64(values[0]) if lo != np.int32(0x7FFFFFFF) else np.inf,
            np.float64(values[1]) if hi != np.int32(-0x80000000) else -np.inf)


@njit(**NJIT)
def _span_stats(x: NDArray[np.float32], valid: NDArray[np.bool_], out: NDArray[np.float64]) -> None:
    # A helper of its own: written inline in the prange body, numba's parfor pass takes
    # the running min/max for reductions of the outer loop and fails.
    #
    # Min and max run over int32 keys that order like the floats (sign-magnitude bits
    # flipped for negatives): without fastmath LLVM will not vectorise a float min/max
    # reduction, but it does an integer one. NaN and invalid pixels take the neutral key.
    count = 0
    lo = np.int32(0x7FFFFFFF)
    hi = np.int32(-0x80000000)
    bits = x.view(np.int32)
    for i in range(x.shape[0]):
        key = _order_key(bits[i])
        nan = x[i] != x[i]
        take = valid[i] and not nan
        count += np.int64(valid[i] and nan)
        lo = min(lo, key if take else np.int32(0x7FFFFFFF))
        hi = max(hi, key if take else np.int32(-0x80000000))
    out[0] = count
    out[1], out[2] = _unkey(lo, hi)


@njit(types.void(_F32_RO, types.Array(types.boolean, 1, "C", readonly=True), types.Array(types.float64, 2, "C")),
      **PARALLEL_NJIT)
def masked_stats(x: NDArray[np.float32], valid: NDArray[np.bool_], parts: NDArray[np.float64]) -> None:
    """Per chunk t, ``parts[t]`` = (NaN count, min, max) of ``x`` over the pixels where
    ``valid``; min and max skip NaN and are +inf / -inf when no valid value is a number."""
    n = x.shape[0]
    n_chunks = parts.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        _span_stats(x[start:stop], valid[start:stop], parts[t])


@njit(**NJIT)
def _span_interval_keep(x: NDArray[np.float32], keep_lo: np.float32, keep_hi: np.float32, ok_lo: np.float32,
                        ok_hi: np.float32, valid: NDArray[np.bool_], out: NDArray[np.float64]) -> None:
    count = 0
    lo = np.int32(0x7FFFFFFF)
    hi = np.int32(-0x80000000)
    bits = x.view(np.int32)
    for i in range(x.shape[0]):
        v = x[i]
        key = _order_key(bits[i])
        # NaN fails every comparison: outside [ok_lo, ok_hi] and never kept. Bitwise & and ~
        # instead of and/not: no short-circuit branches, so the loop vectorises.
        count += np.int64(~((v >= ok_lo) & (v <= ok_hi)) & 1)
        take = valid[i] & (v > keep_lo) & (v < keep_hi)
        valid[i] = take
        lo = min(lo, key if take else np.int32(0x7FFFFFFF))
        hi = max(hi, key if take else np.int32(-0x80000000))
    out[0] = count
    out[1], out[2] = _unkey(lo, hi)


@njit(types.void(_F32_RO, types.float32, types.float32, types.float32, types.float32,
                 types.Array(types.boolean, 1, "C"), types.Array(types.float64, 2, "C")), **PARALLEL_NJIT)
def interval_keep(x: NDArray[np.float32], keep_lo: np.float32, keep_hi: np.float32, ok_lo: np.float32,
                  ok_hi: np.float32, valid: NDArray[np.bool_], parts: NDArray[np.float64]) -> None:
    """valid &= keep_lo < x < keep_hi, and per chunk t ``parts[t]`` = (values outside
    [ok_lo, ok_hi], NaN included, anywhere; min and max of x over the pixels still valid,
    +inf / -inf when none): the validity an op's output would give, from its input."""
    n = x.shape[0]
    n_chunks = parts.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        _span_interval_keep(x[start:stop], keep_lo, keep_hi, ok_lo, ok_hi, valid[start:stop], parts[t])


@njit(types.void(types.Array(types.int32, 1, "C", readonly=True), types.Array(types.int64, 2, "C")),
      **PARALLEL_NJIT)
def int_range(x: NDArray[np.int32], parts: NDArray[np.int64]) -> None:
    """Per chunk t, ``parts[t]`` = (min, max) of ``x`` (an empty chunk leaves the neutral pair)."""
    n = x.shape[0]
    n_chunks = parts.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        xs = x[start:stop]
        lo = np.int32(0x7FFFFFFF)
        hi = np.int32(-0x80000000)
        for i in range(xs.shape[0]):
            lo = min(lo, xs[i])
            hi = max(hi, xs[i])
        parts[t, 0] = lo
        parts[t, 1] = hi


@njit(**NJIT)
def _span_vector_stats(x: NDArray[np.float32], valid: NDArray[np.bool_], out: NDArray[np.float64]) -> None:
    # Branch-free, with min and max kept as integer order keys: a float min/max chain through
    # one accumulator is not vectorised without fastmath, and a branch per pixel and per
    # component stops vectorisation too. Three components (normals, colours) get a loop of their
    # own. Keys order -0.0 below 0.0, so the sign of a zero bound is not that of the first zero.
    nan_pixels = 0
    short = 0
    top = np.int32(0x7FFFFFFF)
    bottom = np.int32(-0x80000000)
    lo, hi = top, bottom
    quarter = np.float32(0.25)
    bits = x.view(np.int32)
    if x.shape[1] == 3:
        for i in range(x.shape[0]):
            ok = valid[i]
            a = x[i, 0]
            b = x[i, 1]
            c = x[i, 2]
            ka = _order_key(bits[i, 0])
            kb = _order_key(bits[i, 1])
            kc = _order_key(bits[i, 2])
            ta = ok & (a == a)
            tb = ok & (b == b)
            tc = ok & (c == c)
            lo = min(lo, min(ka if ta else top, min(kb if tb else top, kc if tc else top)))
            hi = max(hi, max(ka if ta else bottom, max(kb if tb else bottom, kc if tc else bottom)))
            numbers = (a == a) & (b == b) & (c == c)
            nan_pixels += np.int64(ok & ~numbers)
            # With a NaN component the sum is NaN and the pixel is not counted short anyway.
            short += np.int64(ok & numbers & ((a * a + b * b) + c * c < quarter))
    else:
        for i in range(x.shape[0]):
            ok = valid[i]
            numbers = True
            squares = np.float32(0.0)
            for k in range(x.shape[1]):
                v = x[i, k]
                key = _order_key(bits[i, k])
                take = ok & (v == v)
                numbers &= v == v
                lo = min(lo, key if take else top)
                hi = max(hi, key if take else bottom)
                squares += v * v
            nan_pixels += np.int64(ok & ~numbers)
            short += np.int64(ok & numbers & (squares < quarter))
    out[0] = nan_pixels
    out[1], out[2] = _unkey(lo, hi)
    out[3] = short


@njit(types.void(types.Array(types.float32, 2, "C", readonly=True), types.Array(types.boolean, 1, "C", readonly=True),
                 types.Array(types.float64, 2, "C")), **PARALLEL_NJIT)
def vector_stats(x: NDArray[np.float32], valid: NDArray[np.bool_], parts: NDArray[np.float64]) -> None:
    """Per chunk t, ``parts[t]`` = (pixels with a NaN component, min and max of the other
    components, pixels whose squared length is below 0.25) over the rows of ``x`` (N, C) where
    ``valid``; min and max are +inf / -inf when no valid component is a number."""
    n = x.shape[0]
    n_chunks = parts.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        _span_vector_stats(x[start:stop], valid[start:stop], parts[t])
