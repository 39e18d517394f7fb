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

from gbuftools.kernels._config import NJIT, PARALLEL_NJIT

_F32_RO = types.Array(types.float32, 1, "C", readonly=True)
_F32_RW = types.Array(types.float32, 1, "C")


@njit(types.int64(_F32_RO, types.float32, types.Array(types.uint32, 1, "C"), types.int64), **PARALLEL_NJIT)
def unorm_codes(x: NDArray[np.float32], scale: np.float32, out: NDArray[np.uint32], n_chunks: int) -> int:
    """UNORM codes floor(x * scale + 0.5) clipped to [0, scale], in float32 as ops._codes
    computes them for up to 12 bits; returns how many values lie outside the accepted
    domain (non-finite, or beyond [0, 1] by more than 1e-3), whose codes are meaningless."""
    n = x.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    bad = np.zeros(n_chunks, np.int64)
    half = np.float32(0.5)
    lo = np.float32(-1e-3)
    hi = np.float32(1.0 + 1e-3)
    zero = np.float32(0.0)
    for t in prange(n_chunks):
        count = 0
        for i in range(t * step, min(n, (t + 1) * step)):
            v = x[i]
            # NaN fails both comparisons, so it counts as outside.
            count += 0 if (v >= lo and v <= hi) else 1
            c = np.floor(v * scale + half)
            c = min(max(c, zero), scale)
            out[i] = np.uint32(c) if c == c else np.uint32(0)
        bad[t] = count
    return int(bad.sum())


@njit(types.int64(_F32_RO, types.float32, _F32_RW, types.int64), **PARALLEL_NJIT)
def reversed_z(d: NDArray[np.float32], near: np.float32, out: NDArray[np.float32], n_chunks: int) -> int:
    """Planar depth near / d (inf where d == 0) in float32; returns the count of
    device depths that are not finite or negative."""
    n = d.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    bad = np.zeros(n_chunks, np.int64)
    zero = np.float32(0.0)
    inf = np.float32(np.inf)
    for t in prange(n_chunks):
        count = 0
        for i in range(t * step, min(n, (t + 1) * step)):
            v = d[i]
            count += 0 if (v >= zero and v < inf) else 1
            out[i] = near / v if v > zero else inf
        bad[t] = count
    return int(bad.sum())


@njit(**NJIT)
def _span_stats(x: NDArray[np.float32], valid: NDArray[np.bool_], start: int, stop: int,
                out: NDArray[np.float64]) -> None:
    # A helper of its own: written inline in the prange body, numba's parfor pass takes
    # the running min/max for reductions of the outer loop and fails.
    count = 0
    lo = np.float32(np.inf)
    hi = np.float32(-np.inf)
    for i in range(start, stop):
        if valid[i]:
            v = x[i]
            if v != v:
                count += 1
            else:
                lo = min(lo, v)
                hi = max(hi, v)
    out[0] = count
    out[1] = lo
    out[2] = hi


@njit(types.UniTuple(types.float64, 3)(_F32_RO, types.Array(types.boolean, 1, "C", readonly=True), types.int64),
      **PARALLEL_NJIT)
def masked_stats(x: NDArray[np.float32], valid: NDArray[np.bool_], n_chunks: int) -> tuple[float, float, float]:
    """(NaN count, min, max) of ``x`` over the pixels where ``valid``; min and max skip
    NaN and are +inf / -inf when no valid value is a number."""
    n = x.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    parts = np.empty((n_chunks, 3), np.float64)
    for t in prange(n_chunks):
        _span_stats(x, valid, min(n, t * step), min(n, (t + 1) * step), parts[t])
    return parts[:, 0].sum(), parts[:, 1].min(), parts[:, 2].max()
