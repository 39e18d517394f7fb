"""numba kernels for the boundary F-measure: boundary flags of prediction and truth, then tolerance matches.

Inputs arrive already validated by :func:`gbuftools.kernels.boundary_counts`; no checks here.
Two passes, each a parallel loop over chunks of rows: (1) boundary flags, one byte per pixel,
from the label ids and truth indices (int32, or int8 for a quarter of the reads) as they are (no
class map is made); (2) for each boundary pixel, a search of the tolerance disk in the other
map's flags.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._config import NJIT, PARALLEL_NJIT

# Per-chunk counts are rows of ``parts``, which the caller allocates and sums: an array
# made or reduced inside a parallel kernel becomes a parfor of its own and cost ~24 ms a
# call under the OpenMP threading layer here.

PRED_BIT = np.uint8(1)
TRUE_BIT = np.uint8(2)


def _ro(dtype: types.Type, ndim: int) -> types.Array:
    return types.Array(dtype, ndim, "C", readonly=True)


def _rw(dtype: types.Type, ndim: int) -> types.Array:
    return types.Array(dtype, ndim, "C")


@njit(**NJIT)
def _row_flags(p: NDArray[np.uint16], g: NDArray[np.int32], po: NDArray[np.uint16], go: NDArray[np.int32],
               out: NDArray[np.uint8], a: int, b: int, o: int) -> None:
    """``out[j]`` gains PRED_BIT where pixel j and its neighbour j + o of row (po, go) are both kept
    (truth >= 0) and their label ids differ, TRUE_BIT where their truth indices differ."""
    for j in range(a, b):
        gi = g[j]
        gj = go[j + o]
        both = (gi >= 0) & (gj >= 0)
        out[j] |= (PRED_BIT * np.uint8(both & (p[j] != po[j + o]))) | (TRUE_BIT * np.uint8(both & (gi != gj)))


@njit(**NJIT)
def _rows_flags(pred: NDArray[np.uint16], truth: NDArray[np.int32], known: NDArray[np.uint8],
                flags: NDArray[np.uint8], part: NDArray[np.int64], y0: int, y1: int) -> None:
    height, width = truth.shape
    top = part.shape[0] - 2  # the largest truth index, K - 1
    n_bad_id = 0
    n_bad_truth = 0
    for y in range(y0, y1):
        p = pred[y]
        g = truth[y]
        out = flags[y * width:(y + 1) * width]
        for x in range(width):
            out[x] = 0
            n_bad_truth += (g[x] < -1) | (g[x] > top)
        for x in range(width):
            n_bad_id += 1 - known[p[x]]
        # Left and right neighbours within the row, then the rows above and below.
        _row_flags(p, g, p, g, out, 1, width, -1)
        _row_flags(p, g, p, g, out, 0, width - 1, 1)
        if y > 0:
            _row_flags(p, g, pred[y - 1], truth[y - 1], out, 0, width, 0)
        if y + 1 < height:
            _row_flags(p, g, pred[y + 1], truth[y + 1], out, 0, width, 0)
    part[top + 1, 0] = n_bad_id
    part[top + 1, 1] = n_bad_truth


@njit([types.void(_ro(types.uint16, 2), _ro(t, 2), _ro(types.uint8, 1), _rw(types.uint8, 1), _rw(types.int64, 3))
       for t in (types.int32, types.int8)], **PARALLEL_NJIT)
def boundary_flags(pred: NDArray[np.uint16], truth: NDArray[np.int32], known: NDArray[np.uint8],
                   flags: NDArray[np.uint8], parts: NDArray[np.int64]) -> None:
    """``flags[y * W + x]``: PRED_BIT for a boundary pixel of the prediction, TRUE_BIT of the truth.

    A pixel whose truth is >= 0 (kept) is a boundary pixel when a kept 4-neighbour inside the
    image holds another label id (prediction) or truth index (truth); ignored pixels (< 0) take
    no part. Chunk t counts label ids that ``known`` marks 0 in ``parts[t, K, 0]`` and truth
    values outside -1..K-1 in ``parts[t, K, 1]``.
    """
    height = truth.shape[0]
    n_chunks = parts.shape[0]
    step = (height + n_chunks - 1) // n_chunks
    for t in prange(n_chunks):
        y0 = min(height, t * step)
        _rows_flags(pred, truth, known, flags, parts[t], y0, min(height, y0 + step))


@njit(**NJIT)
def _near(labels: NDArray[np.int32], flags: NDArray[np.uint8], bit: np.uint8, value: int, y: int, x: int,
          dy: NDArray[np.int32], dx: NDArray[np.int32]) -> bool:
    """Whether a pixel within the offsets (dy, dx) of (y, x) is a boundary pixel (``bit`` of
    ``flags``) of ``labels`` holding ``value``: a true boundary of class k, or a predicted one
    of label id k."""
    height, width = labels.shape
    for i in range(dy.shape[0]):
        yy = y + dy[i]
        xx = x + dx[i]
        if 0 <= yy < height and 0 <= xx < width and (flags[yy * width + xx] & bit) and labels[yy, xx] == value:
            return True
    return False


@njit(**NJIT)
def _rows_counts(pred: NDArray[np.uint16], truth: NDArray[np.int32], flags: NDArray[np.uint8],
                 class_ids: NDArray[np.uint16], id_index: NDArray[np.int32], dy: NDArray[np.int32],
                 dx: NDArray[np.int32], part: NDArray[np.int64], y0: int, y1: int) -> None:
    width = truth.shape[1]
    # Boundary pixels are a few per cent of a frame: skip eight flag bytes at a time.
    words = flags.view(np.uint64)
    i = y0 * width
    stop = y1 * width
    while i < stop:
        if (i & 7) == 0 and i + 8 <= stop and words[i >> 3] == 0:
            i += 8
            continue
        f = flags[i]
        if f != 0:
            y = i // width
            x = i - y * width
            if f & PRED_BIT:
                k = id_index[pred[y, x]]
                part[k, 1] += 1
                part[k, 0] += _near(truth, flags, TRUE_BIT, k, y, x, dy, dx)
            if f & TRUE_BIT:
                k = truth[y, x]
                part[k, 3] += 1
                part[k, 2] += _near(pred, flags, PRED_BIT, class_ids[k], y, x, dy, dx)
        i += 1


@njit([types.void(_ro(types.uint16, 2), _ro(t, 2), _ro(types.uint8, 1), _ro(types.uint16, 1),
                  _ro(types.int32, 1), _ro(types.int32, 1), _ro(types.int32, 1), _rw(types.int64, 3))
       for t in (types.int32, types.int8)], **PARALLEL_NJIT)
def boundary_match(pred: NDArray[np.uint16], truth: NDArray[np.int32], flags: NDArray[np.uint8],
                   class_ids: NDArray[np.uint16], id_index: NDArray[np.int32], dy: NDArray[np.int32],
                   dx: NDArray[np.int32], parts: NDArray[np.int64]) -> None:
    """Per chunk c and class index k, ``parts[c, k]`` = (predicted boundary pixels of class k with
    a true one of class k at one of the offsets ``(dy, dx)``, predicted boundary pixels, true
    boundary pixels with a predicted one at an offset, true boundary pixels). ``flags`` is
    padded to a multiple of 8 bytes with zeros."""
    height = truth.shape[0]
    n_chunks = parts.shape[0]
    step = (height + n_chunks - 1) // n_chunks
    for c in prange(n_chunks):
        y0 = min(height, c * step)
        _rows_counts(pred, truth, flags, class_ids, id_index, dy, dx, parts[c], y0, min(height, y0 + step))
