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


@njit(**NJIT)
def _unit(a: np.float32, b: np.float32, c: np.float32) -> tuple[np.float32, np.float32, np.float32, np.float32]:
    """(a, b, c) scaled to unit length in float32, and its length: a zero vector stays zero, and
    one with a NaN component (its length NaN) becomes NaN, so that it is reported as NaN and not
    as a zero normal. Selects rather than branches, so that loops over it vectorise."""
    zero = np.float32(0.0)
    s = np.float32(math.sqrt(a * a + b * b + c * c))
    scale = s > zero
    fill = zero if s == s else s
    return (a / s if scale else fill, b / s if scale else fill, c / s if scale else fill, s)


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
    for t in prange(n_chunks):
        for i in range(t * step, min(n, (t + 1) * step)):
            out[i, 0], out[i, 1], out[i, 2], length[i] = _unit(v[i, 0], v[i, 1], v[i, 2])


@njit(**NJIT)
def _unit_block(x: NDArray[np.float32], y: NDArray[np.float32], z: NDArray[np.float32],
                out: NDArray[np.float32]) -> bool:
    """normalize_kernel's arithmetic on component planes, into interleaved ``out`` (3 N,);
    whether a length was NaN. Planes rather than rows let LLVM vectorise the square root and
    the divisions."""
    nan = False
    for i in range(x.shape[0]):
        out[3 * i], out[3 * i + 1], out[3 * i + 2], s = _unit(x[i], y[i], z[i])
        nan |= s != s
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
