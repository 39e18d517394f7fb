"""How the parallel kernels split N items into contiguous chunks, one per prange iteration."""

from __future__ import annotations

from numba import njit

from gbuftools.kernels._config import NJIT


@njit(**NJIT)
def span(t: int, n: int, n_chunks: int) -> tuple[int, int]:
    """[start, stop) of chunk t of ``n_chunks`` equal chunks over n items (the last may be short)."""
    step = (n + n_chunks - 1) // n_chunks
    start = min(n, t * step)
    return start, min(n, start + step)
