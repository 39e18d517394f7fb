"""numba kernel turning float colour components into display bytes through per-class step tables."""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._chunks import span
from gbuftools.kernels._config import PARALLEL_NJIT

# A bucket is the float32 bit patterns that agree above bit 16: 1/128 of a value's magnitude wide,
# narrower than the gap between two bytes of the sRGB encoder anywhere in [0, 1].
BUCKET_SHIFT = 16
ONE_BITS = 0x3F800000
INF_BITS = 0x7F800000


@njit(types.void(types.Array(types.uint32, 2, "C", readonly=True), types.int64,
                 types.Array(types.uint16, 1, "C", readonly=True), types.Array(types.int32, 1, "C", readonly=True),
                 types.Array(types.uint32, 4, "C", readonly=True), types.Array(types.uint8, 4, "C", readonly=True),
                 types.uint32, types.Array(types.uint8, 2, "C"), types.int64), **PARALLEL_NJIT)
def step_bytes(bits: NDArray[np.uint32], step: int, labels: NDArray[np.uint16], row_of: NDArray[np.int32],
               steps: NDArray[np.uint32], starts: NDArray[np.uint8], knee: np.uint32, out: NDArray[np.uint8],
               n_chunks: int) -> None:
    """out[i, c] = how many of steps[row_of[labels[i]], c, piece] are <= v, where v is the
    float32 with bit pattern bits[i * step, c] clipped to [0, 1] (NaN as 0), all compared as bit
    patterns, and piece is 0 for v <= knee, else 1.

    The count starts from starts[row, c, piece, v's bucket], the count at the bucket's lowest
    value, and steps on over the few thresholds inside the bucket."""
    n = labels.shape[0]
    one = np.uint32(ONE_BITS)
    inf = np.uint32(INF_BITS)
    zero = np.uint32(0)
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        for i in range(start, stop):
            row = row_of[labels[i]]
            for c in range(out.shape[1]):
                u = bits[i * step, c]
                # Non-negative floats order as their bit patterns. Above +inf's pattern lie NaN and
                # every negative float (sign bit set), which read as 0; above 1, +inf included, is 1.
                u = zero if u > inf else min(u, one)
                piece = np.int64(u > knee)
                table = steps[row, c, piece]
                pos = np.int64(starts[row, c, piece, u >> BUCKET_SHIFT])
                while pos < 255 and table[pos] <= u:
                    pos += 1
                out[i, c] = pos
