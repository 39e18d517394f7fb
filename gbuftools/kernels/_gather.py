"""numba kernels that decode stored codes through a value table in one parallel pass."""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._config import PARALLEL_NJIT


def _sig(table: types.Type, codes: types.Type) -> types.Signature:
    return types.boolean(types.Array(table, 1, "C", readonly=True), types.Array(codes, 1, "C", readonly=True),
                         types.Array(table, 1, "C"), types.int64)


@njit([_sig(types.float32, types.uint16), _sig(types.float32, types.uint8)], **PARALLEL_NJIT)
def gather_float(table: NDArray[np.float32], codes: NDArray[np.uint16], out: NDArray[np.float32],
                 n_chunks: int) -> bool:
    """out = table[codes]; True when any gathered value is NaN (a code the chain refuses)."""
    n = codes.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    bad = np.zeros(n_chunks, np.bool_)
    for t in prange(n_chunks):
        flag = False
        for i in range(t * step, min(n, (t + 1) * step)):
            v = table[codes[i]]
            out[i] = v
            flag |= v != v
        bad[t] = flag
    return bool(bad.any())


@njit([_sig(types.uint32, types.uint16), _sig(types.uint32, types.uint8)], **PARALLEL_NJIT)
def gather_uint(table: NDArray[np.uint32], codes: NDArray[np.uint16], out: NDArray[np.uint32],
                n_chunks: int) -> bool:
    """out = table[codes]; True when any gathered value is the refusal marker 0xFFFFFFFF."""
    n = codes.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    bad = np.zeros(n_chunks, np.bool_)
    marker = np.uint32(0xFFFFFFFF)
    for t in prange(n_chunks):
        flag = False
        for i in range(t * step, min(n, (t + 1) * step)):
            v = table[codes[i]]
            out[i] = v
            flag |= v == marker
        bad[t] = flag
    return bool(bad.any())


@njit(**PARALLEL_NJIT)
def flag_counts_planes(codes: tuple[NDArray[np.uint16], ...], flags: NDArray[np.uint8], valid: NDArray[np.bool_],
                       parts: NDArray[np.int64], n_chunks: int) -> None:
    """Per channel c, into ``parts[t, c]``: (pixels whose code has bit 0 of ``flags[c, code]``,
    anywhere; valid pixels whose code has bit 1). One pass over every channel's codes;
    compiled on first use per channel count and code type."""
    n = valid.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    for t in prange(n_chunks):
        for c in range(len(codes)):
            row = codes[c]
            table = flags[c]
            a = 0
            v = 0
            for i in range(t * step, min(n, (t + 1) * step)):
                f = table[row[i]]
                a += f & 1
                v += (f >> 1) & valid[i]
            parts[t, c, 0] = a
            parts[t, c, 1] = v


def _keep_sig(codes: types.Type) -> types.Signature:
    return types.void(types.Array(types.boolean, 1, "C"), types.Array(codes, 1, "C", readonly=True),
                      types.Array(types.boolean, 1, "C", readonly=True), types.int64)


@njit([_keep_sig(types.uint16), _keep_sig(types.uint8)], **PARALLEL_NJIT)
def and_keep(valid: NDArray[np.bool_], codes: NDArray[np.uint16], keep: NDArray[np.bool_], n_chunks: int) -> None:
    """valid &= keep[codes]: a validity predicate of a coded channel, without its values."""
    n = valid.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    for t in prange(n_chunks):
        for i in range(t * step, min(n, (t + 1) * step)):
            valid[i] = valid[i] & keep[codes[i]]


@njit([types.void(types.Array(types.int32, 1, "C", readonly=True), types.Array(c, 1, "C", readonly=True),
                  types.Array(types.int32, 1, "C"), types.int64) for c in (types.uint16, types.uint8)],
      **PARALLEL_NJIT)
def gather_int(table: NDArray[np.int32], codes: NDArray[np.uint16], out: NDArray[np.int32], n_chunks: int) -> None:
    """out = table[codes] for an int32 table (class indices of every code)."""
    n = codes.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    for t in prange(n_chunks):
        for i in range(t * step, min(n, (t + 1) * step)):
            out[i] = table[codes[i]]
