"""numba kernel turning float colour components into display bytes through per-class step tables."""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._chunks import span
from gbuftools.kernels._config import PARALLEL_NJIT


@njit(types.void(types.Array(types.float32, 2, "C", readonly=True), types.int64,
                 types.Array(types.uint16, 1, "C", readonly=True), types.Array(types.int32, 1, "C", readonly=True),
                 types.Array(types.float32, 4, "C", readonly=True), types.float32,
                 types.Array(types.uint8, 2, "C"), types.int64), **PARALLEL_NJIT)
def step_bytes(x: NDArray[np.float32], step: int, labels: NDArray[np.uint16], row_of: NDArray[np.int32],
               steps: NDArray[np.float32], knee: np.float32, out: NDArray[np.uint8], n_chunks: int) -> None:
    """out[i, c] = how many of steps[row_of[labels[i]], c, piece] are <= v, where v is
    x[i * step, c] clipped to [0, 1] (NaN as 0) and piece is 0 for v <= knee, else 1.

    Each table row is sorted, so a branch-free binary search counts it in 8 steps."""
    n = labels.shape[0]
    zero = np.float32(0.0)
    one = np.float32(1.0)
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        for i in range(start, stop):
            row = row_of[labels[i]]
            for c in range(out.shape[1]):
                v = x[i * step, c]
                v = min(max(v, zero), one) if v == v else zero
                table = steps[row, c, np.int64(v > knee)]
                pos = 0
                width = 128
                while width:
                    pos += width if table[pos + width - 1] <= v else 0
                    width >>= 1
                out[i, c] = pos
