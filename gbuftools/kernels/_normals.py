"""numba kernels that make unit vectors: the octahedral decode, and normalize, alone or fused with a gather."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._chunks import span
from gbuftools.kernels._config import NJIT, PARALLEL_NJIT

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


@njit(**NJIT)
def _unit_block(x: NDArray[np.float32], y: NDArray[np.float32], z: NDArray[np.float32],
                out: NDArray[np.float32]) -> bool:
    """normalize_kernel's arithmetic on component planes, into interleaved ``out`` (3 N,);
    whether a length was NaN. Selects instead of branches, and planes rather than rows, let
    LLVM vectorise the square root and the divisions."""
    zero = np.float32(0.0)
    nan = False
    for i in range(x.shape[0]):
        a = x[i]
        b = y[i]
        c = z[i]
        s = np.float32(math.sqrt(a * a + b * b + c * c))
        nan |= s != s
        scale = s > zero
        fill = zero if s == s else s
        out[3 * i] = a / s if scale else fill
        out[3 * i + 1] = b / s if scale else fill
        out[3 * i + 2] = c / s if scale else fill
    return nan


@njit(**NJIT)
def _sample_block(x: NDArray[np.float32], y: NDArray[np.float32], z: NDArray[np.float32], first: int, step: int,
                  sample_v: NDArray[np.float32], sample_len: NDArray[np.float32]) -> None:
    """Into column k of ``sample_v`` (3, K) and ``sample_len[k]``: the vector of planes x, y, z
    (pixels first, first + 1, ...) at pixel k * step, and its length, for each such k < K."""
    for k in range((first + step - 1) // step, min((first + x.shape[0] + step - 1) // step, sample_len.shape[0])):
        i = k * step - first
        a = x[i]
        b = y[i]
        c = z[i]
        sample_v[0, k] = a
        sample_v[1, k] = b
        sample_v[2, k] = c
        sample_len[k] = np.float32(math.sqrt(a * a + b * b + c * c))


def _gather_normalize_sig(codes: types.Type) -> types.Signature:
    table = types.Array(types.float32, 1, "C", readonly=True)
    plane = types.Array(codes, 1, "C", readonly=True)
    return types.void(types.UniTuple(table, 3), types.UniTuple(plane, 3), types.Array(types.float32, 1, "C"),
                      types.Array(types.float32, 3, "C"), types.int64, types.Array(types.float32, 2, "C"),
                      types.Array(types.float32, 1, "C"), types.Array(types.boolean, 1, "C"))


@njit([_gather_normalize_sig(types.uint16), _gather_normalize_sig(types.uint8)], **PARALLEL_NJIT)
def gather_normalize_kernel(tables: tuple[NDArray[np.float32], ...], codes: tuple[NDArray[np.uint16], ...],
                            out: NDArray[np.float32], scratch: NDArray[np.float32], step: int,
                            sample_v: NDArray[np.float32], sample_len: NDArray[np.float32],
                            bad: NDArray[np.bool_]) -> None:
    """v = (tables[0][codes[0]], tables[1][codes[1]], tables[2][codes[2]]) per pixel, normalised
    as normalize_kernel does it into interleaved ``out`` (3 N,), without v in memory; ``bad[t]``
    when chunk t met a NaN component (a refused code). Each chunk gathers blocks of
    ``scratch.shape[2]`` pixels into its ``scratch[t]`` planes, then normalises them. With
    ``step`` > 0, column k of ``sample_v`` (3, K) and ``sample_len[k]`` get v and its length at
    pixel k * step, for k < K: taken from the block in cache, not by reading the codes again."""
    n = codes[0].shape[0]
    n_chunks = bad.shape[0]
    block = scratch.shape[2]
    t0, t1, t2 = tables
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        x = scratch[t, 0]
        y = scratch[t, 1]
        z = scratch[t, 2]
        nan = False
        for first in range(start, stop, block):
            m = min(stop, first + block) - first
            c0 = codes[0][first:first + m]
            c1 = codes[1][first:first + m]
            c2 = codes[2][first:first + m]
            for i in range(m):
                x[i] = t0[c0[i]]
                y[i] = t1[c1[i]]
                z[i] = t2[c2[i]]
            nan |= _unit_block(x[:m], y[:m], z[:m], out[3 * first:3 * (first + m)])
            if step > 0:
                _sample_block(x[:m], y[:m], z[:m], first, step, sample_v, sample_len)
        bad[t] = nan
