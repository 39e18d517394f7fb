"""numba kernels over stored codes: decode through a value table, flag checks, validity tests.

Every kernel splits the pixels into ``n_chunks`` contiguous spans, one per prange
iteration, and indexes each span's own slices with the loop variable (numba then
drops the negative-index wraparound, which otherwise blocks vectorisation).
Per-chunk results go into arrays the caller allocates and reduces: an array made
or reduced inside a parallel kernel becomes a parfor of its own, and under the
OpenMP threading layer such a kernel cost ~24 ms per call here instead of ~1 ms.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._chunks import span
from gbuftools.kernels._config import PARALLEL_NJIT


def _ro(dtype: types.Type) -> types.Array:
    return types.Array(dtype, 1, "C", readonly=True)


def _rw(dtype: types.Type) -> types.Array:
    return types.Array(dtype, 1, "C")


def _gather_sig(table: types.Type, codes: types.Type) -> types.Signature:
    return types.void(_ro(table), _ro(codes), _rw(table), _rw(types.boolean), table)


@njit([_gather_sig(table, codes) for table in (types.float32, types.uint32) for codes in (types.uint16, types.uint8)],
      **PARALLEL_NJIT)
def gather(table: NDArray[np.float32], codes: NDArray[np.uint16], out: NDArray[np.float32],
           bad: NDArray[np.bool_], marker: np.float32) -> None:
    """out = table[codes]; ``bad[t]`` when chunk t gathered a refused code: NaN in a float
    table (pass NaN as ``marker``, which nothing equals), ``marker`` (0xFFFFFFFF) in an
    integer one, where ``v != v`` never holds."""
    n = codes.shape[0]
    n_chunks = bad.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        cs = codes[start:stop]
        os_ = out[start:stop]
        flag = False
        for i in range(cs.shape[0]):
            v = table[cs[i]]
            os_[i] = v
            flag |= (v != v) | (v == marker)
        bad[t] = flag


@njit(**PARALLEL_NJIT)
def gather_interleaved(tables: NDArray[np.float32], codes: tuple[NDArray[np.uint16], ...], out: NDArray[np.float32],
                       bad: NDArray[np.bool_]) -> None:
    """out[:, c] = tables[c][codes[c]] for every component c, straight into the interleaved
    (N, C) layout of a vector channel; ``bad[t]`` when chunk t gathered a NaN (a refused
    code). Compiled on first use per component count and code type."""
    n = out.shape[0]
    n_chunks = bad.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        flag = False
        for c in range(len(codes)):
            cs = codes[c][start:stop]
            table = tables[c]
            for i in range(cs.shape[0]):
                v = table[cs[i]]
                out[start + i, c] = v
                flag |= v != v
        bad[t] = flag


@njit(**PARALLEL_NJIT)
def flag_counts_planes(codes: tuple[NDArray[np.uint16], ...], flags: NDArray[np.uint8], valid: NDArray[np.bool_],
                       parts: NDArray[np.int64]) -> None:
    """Per chunk t and channel c, into ``parts[t, c]``: (pixels whose code has bit 0 of
    ``flags[c, code]``, anywhere; valid pixels whose code has bit 1, or with an empty
    ``valid`` every pixel whose code has it). Compiled on first use per channel count and
    code type."""
    n = codes[0].shape[0]
    n_chunks = parts.shape[0]
    everywhere = valid.shape[0] == 0
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        for c in range(len(codes)):
            row = codes[c][start:stop]
            table = flags[c]
            a = 0
            v = 0
            if everywhere:
                for i in range(row.shape[0]):
                    f = table[row[i]]
                    a += f & 1
                    v += f >> 1
            else:
                vs = valid[start:stop]
                for i in range(row.shape[0]):
                    f = table[row[i]]
                    a += f & 1
                    v += (f >> 1) & vs[i]
            parts[t, c, 0] = a
            parts[t, c, 1] = v


def _keep_sig(codes: types.Type) -> types.Signature:
    return types.void(_rw(types.boolean), _ro(codes), _ro(types.uint8), _rw(types.int64), types.boolean)


@njit([_keep_sig(types.uint16), _keep_sig(types.uint8)], **PARALLEL_NJIT)
def and_keep(valid: NDArray[np.bool_], codes: NDArray[np.uint16], table: NDArray[np.uint8],
             marked: NDArray[np.int64], overwrite: bool) -> None:
    """valid &= bit 0 of table[codes], or with ``overwrite`` valid = it, ignoring what
    ``valid`` held (the first test of a mask, which then needs neither filling with True nor
    reading): a validity predicate of a coded channel, without its
    values; ``marked[t]`` counts chunk t's codes whose bit 1 is set (codes to check)."""
    n = valid.shape[0]
    n_chunks = marked.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        vs = valid[start:stop]
        cs = codes[start:stop]
        count = 0
        # Two loops rather than a select per pixel: the overwriting one never loads ``valid``.
        if overwrite:
            for i in range(cs.shape[0]):
                k = table[cs[i]]
                vs[i] = (k & 1) != 0
                count += k >> 1
        else:
            for i in range(cs.shape[0]):
                k = table[cs[i]]
                vs[i] = vs[i] & ((k & 1) != 0)
                count += k >> 1
        marked[t] = count


@njit([types.void(_ro(i), _ro(c), _rw(i), types.int64) for i in (types.int32, types.int8)
       for c in (types.uint16, types.uint8)], **PARALLEL_NJIT)
def gather_int(table: NDArray[np.int32], codes: NDArray[np.uint16], out: NDArray[np.int32], n_chunks: int) -> None:
    """out = table[codes] for an int32 or int8 table (class indices of every code)."""
    n = codes.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        cs = codes[start:stop]
        os_ = out[start:stop]
        for i in range(cs.shape[0]):
            os_[i] = table[cs[i]]
