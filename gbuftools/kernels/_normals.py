"""numba kernel for the octahedral unit-vector decode, one parallel pass per frame."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._config import PARALLEL_NJIT

OCT_SIGNATURE = types.void(types.Array(types.float32, 2, "C", readonly=True),
                           types.Array(types.float32, 2, "C"), types.int64)


@njit(OCT_SIGNATURE, **PARALLEL_NJIT)
def octahedral_kernel(p: NDArray[np.float32], out: NDArray[np.float32], n_chunks: int) -> None:
    """(x, y) in [-1, 1]^2 to unit vectors: fold the lower hemisphere, then normalise.

    Zero vectors stay zero, as the normalize op leaves them.
    """
    n = p.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    for t in prange(n_chunks):
        for i in range(t * step, min(n, (t + 1) * step)):
            px = p[i, 0]
            py = p[i, 1]
            z = np.float32(1.0) - abs(px) - abs(py)
            fold = max(-z, np.float32(0.0))
            vx = px - fold if px >= 0 else px + fold
            vy = py - fold if py >= 0 else py + fold
            length = np.float32(math.sqrt(vx * vx + vy * vy + z * z))
            if length > 0:
                out[i, 0] = vx / length
                out[i, 1] = vy / length
                out[i, 2] = z / length
            else:
                out[i, 0] = 0
                out[i, 1] = 0
                out[i, 2] = 0


NORMALIZE_SIGNATURE = types.void(types.Array(types.float32, 2, "C", readonly=True),
                                 types.Array(types.float32, 2, "C"), types.Array(types.float32, 1, "C"),
                                 types.int64)


@njit(NORMALIZE_SIGNATURE, **PARALLEL_NJIT)
def normalize_kernel(v: NDArray[np.float32], out: NDArray[np.float32], length: NDArray[np.float32],
                     n_chunks: int) -> None:
    """Rows of ``v`` (N, 3) scaled to unit length, in float32, and each row's length.

    A zero vector stays zero; a row with a NaN component (its length NaN) becomes NaN, so
    that it is reported as NaN and not as a zero normal.
    """
    n = v.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    zero = np.float32(0.0)
    for t in prange(n_chunks):
        for i in range(t * step, min(n, (t + 1) * step)):
            x = v[i, 0]
            y = v[i, 1]
            z = v[i, 2]
            s = np.float32(math.sqrt(x * x + y * y + z * z))
            length[i] = s
            if s > 0:
                out[i, 0] = x / s
                out[i, 1] = y / s
                out[i, 2] = z / s
            elif s == s:
                out[i, 0] = zero
                out[i, 1] = zero
                out[i, 2] = zero
            else:
                out[i, 0] = s
                out[i, 1] = s
                out[i, 2] = s
