"""numba kernel for fused box classification and confusion counting; no input checks here.

Inputs arrive flattened to pixels (``planes`` is ``(C, N)``, the rest ``(N,)``)
and already validated by :func:`gbuftools.kernels.classify_confusion`.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from typing import Any

import numba
import numpy as np
from numba import njit, prange, types
from numpy.typing import NDArray

from gbuftools.kernels._chunks import span
from gbuftools.kernels._config import NJIT, PARALLEL_NJIT

# Pixels are classified in blocks so each box/channel test is a straight loop
# over contiguous memory that LLVM vectorises, instead of a per-pixel loop with
# an early exit that it cannot.  Every inner loop indexes a 1-D slice with its
# range variable: numba then proves the index non-negative and drops the
# negative-index wraparound, which otherwise blocks vectorisation.
_BLOCK = 512

# Sub-histograms per chunk, interleaved by pixel index (cell * N_SUB + j % N_SUB):
# consecutive pixels with the same (truth, prediction) cell then increment
# different memory words, which avoids the store-forwarding stalls that
# shared/reference/perf_notes.md measured at 1.5-2.3x.
N_SUB = 4


def _ro(dtype: types.Type, ndim: int) -> types.Array:
    # Read-only in the signature so arrays from np.frombuffer or read-only
    # memmaps dispatch too; numba converts writable arrays to read-only ones.
    return types.Array(dtype, ndim, "C", readonly=True)


def _rw(dtype: types.Type, ndim: int) -> types.Array:
    return types.Array(dtype, ndim, "C")


CLASSIFY_SIGNATURE = types.void(
    _ro(types.float32, 2),  # planes (C, N)
    _ro(types.boolean, 1),  # valid (N,)
    _ro(types.float32, 2),  # lo (B, C)
    _ro(types.float32, 2),  # hi (B, C)
    _ro(types.int32, 1),  # box_class (B,)
    _ro(types.uint16, 1),  # class_ids (K,)
    _ro(types.int32, 1),  # gt (N,), or (0,) when not scoring
    _rw(types.uint16, 1),  # labels out (N,)
    _rw(types.int64, 2),  # confusion partials (n_chunks, >= (K*K + 1) * N_SUB), or (n_chunks, 0)
    _rw(types.int64, 3),  # overlap partials (n_chunks, K, K), or (n_chunks, 0, 0)
    types.int64,  # n_chunks
    types.boolean,  # score
    types.boolean,  # overlaps
)


@njit(**NJIT)
def _emit_block(
    pred: NDArray[np.int32],
    class_ids: NDArray[np.uint16],
    labels_blk: NDArray[np.uint16],
    gt_blk: NDArray[np.int32],
    hist: NDArray[np.int64],
    slot: NDArray[np.int64],
    m: int,
    score: bool,
    n_classes: int,
    ignored_cell: int,
) -> None:
    """Write a block's labels and add its (truth, prediction) pairs to the histogram.

    Shared by every classification kernel, so they count in exactly one way.
    """
    for j in range(m):
        labels_blk[j] = class_ids[pred[j]]
    if score:
        for j in range(m):
            g = gt_blk[j]
            cell = g * n_classes + pred[j] if g >= 0 else ignored_cell
            slot[j] = cell * N_SUB + (j & (N_SUB - 1))
        for j in range(m):
            hist[slot[j]] += 1


@njit(**NJIT)
def _classify_span(
    planes: NDArray[np.float32],
    valid: NDArray[np.bool_],
    lo: NDArray[np.float32],
    hi: NDArray[np.float32],
    box_class: NDArray[np.int32],
    class_ids: NDArray[np.uint16],
    gt: NDArray[np.int32],
    labels: NDArray[np.uint16],
    hist: NDArray[np.int64],
    ovl: NDArray[np.int64],
    start: int,
    stop: int,
    score: bool,
    overlaps: bool,
) -> None:
    n_channels = planes.shape[0]
    n_boxes = lo.shape[0]
    n_classes = class_ids.shape[0]
    # Ignored pixels (gt == -1) are counted into one extra cell that the caller
    # drops, so the histogram loop has no data-dependent branch.
    ignored_cell = n_classes * n_classes
    pred = np.empty(_BLOCK, np.int32)
    inside = np.empty(_BLOCK, np.uint8)
    slot = np.empty(_BLOCK, np.int64)
    # Marks the last pixel that counted each class, so a pixel matching several
    # boxes of one other class adds 1 to the overlap cell, not one per box.
    seen = np.full(n_classes if overlaps else 1, -1, np.int64)

    for s in range(start, stop, _BLOCK):
        e = min(s + _BLOCK, stop)
        m = e - s
        valid_blk = valid[s:e]
        for j in range(m):
            pred[j] = 0
        # Walking the boxes from last to first and overwriting on a match leaves
        # the first matching box's class: "first wins" without an early exit.
        for b in range(n_boxes - 1, -1, -1):
            for j in range(m):
                inside[j] = valid_blk[j]
            for c in range(n_channels):
                lob = lo[b, c]
                hib = hi[b, c]
                # A channel the box does not bound ([-inf, inf]) is not tested, so a
                # NaN there cannot exclude the pixel.
                if lob == -np.inf and hib == np.inf:
                    continue
                row = planes[c, s:e]
                for j in range(m):
                    x = row[j]
                    # IEEE: any comparison with NaN is False, so NaN fails every
                    # bounded interval, even one with an infinite side.
                    inside[j] = inside[j] & np.uint8((x >= lob) & (x <= hib))
            cls = box_class[b]
            for j in range(m):
                pred[j] = cls if inside[j] else pred[j]

        _emit_block(pred, class_ids, labels[s:e], gt[s:e] if score else gt, hist, slot, m, score,
                    n_classes, ignored_cell)

        if overlaps:
            for j in range(m):
                win = pred[j]
                # An unmatched valid pixel matched no box, so it cannot overlap.
                if win == 0:
                    continue
                i = s + j
                for b in range(n_boxes):
                    cls = box_class[b]
                    if cls == win or seen[cls] == i:
                        continue
                    hit = True
                    for c in range(n_channels):
                        if lo[b, c] == -np.inf and hi[b, c] == np.inf:
                            continue
                        x = planes[c, i]
                        if not (x >= lo[b, c] and x <= hi[b, c]):
                            hit = False
                            break
                    if hit:
                        seen[cls] = i
                        ovl[win, cls] += 1


@njit(CLASSIFY_SIGNATURE, **PARALLEL_NJIT)
def classify_kernel(
    planes: NDArray[np.float32],
    valid: NDArray[np.bool_],
    lo: NDArray[np.float32],
    hi: NDArray[np.float32],
    box_class: NDArray[np.int32],
    class_ids: NDArray[np.uint16],
    gt: NDArray[np.int32],
    labels: NDArray[np.uint16],
    conf_parts: NDArray[np.int64],
    overlap_parts: NDArray[np.int64],
    n_chunks: int,
    score: bool,
    overlaps: bool,
) -> None:
    """Classify pixels into ``labels`` and count into per-chunk partial matrices.

    Chunk ``t`` covers one contiguous span of pixels and writes only
    ``conf_parts[t]`` and ``overlap_parts[t]``, so no two threads share a
    counter; the caller sums the partials.  The chunk count is a parameter
    (never ``numba.get_num_threads()``, which would disable the cache).
    """
    n = labels.shape[0]
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        _classify_span(
            planes,
            valid,
            lo,
            hi,
            box_class,
            class_ids,
            gt,
            labels,
            conf_parts[t],
            overlap_parts[t],
            start,
            stop,
            score,
            overlaps,
        )


# De Bruijn sequence for the index of the lowest set bit of a 64-bit word: the
# first matching box is the lowest set bit of the pixel's box mask.
_DEBRUIJN_INT = 0x03F79D71B4CB0A89
_DEBRUIJN = np.uint64(_DEBRUIJN_INT)
_DEBRUIJN_INDEX = np.zeros(64, np.int32)
for _i in range(64):
    _DEBRUIJN_INDEX[(((1 << _i) * _DEBRUIJN_INT) & (2**64 - 1)) >> 58] = _i


@njit(**NJIT)
def _keep_word(v: np.float32, lo: np.float32, hi: np.float32, fine_lo: np.float32, fine_hi: np.float32,
               boxes: np.uint64, none: np.uint64, flag_word: np.uint64) -> np.uint64:
    """The table word a kept plane's value contributes: all boxes where lo < v < hi, with the
    (inverted) flag bit where v lies in [fine_lo, fine_hi]. The words are of the tables' type
    (uint8 to uint64), as in :func:`_lut_mask`."""
    # Non-short-circuit tests, so that the loop has no branch to keep it from vectorising.
    kept = (v > lo) & (v < hi)
    fine = (v >= fine_lo) & (v <= fine_hi)
    return (boxes if kept else none) | (flag_word if fine else none)


@njit(**NJIT)
def _lut_mask(codes: tuple[NDArray[np.uint16], ...], luts: NDArray[np.uint64], full: np.uint64,
              valid: NDArray[np.bool_], keep_x: NDArray[np.float32], keep_bounds: NDArray[np.float32],
              s: int, e: int, mask: NDArray[np.uint64], flag_word: np.uint64) -> None:
    """mask[:e - s] = the AND of pixels s..e's table words, all-ones to start where valid.

    ``flag_word`` (0, or one spare bit of the table words) is set in the tables for codes
    the decoder must look at *not* (the caller inverts it): the same AND then leaves it
    clear exactly where some channel's code carries the mark, so no second accumulator
    is needed. An invalid pixel starts from the flag bit alone: it matches no box but is
    still checked. An empty ``valid`` starts every pixel valid. A non-empty ``keep_x`` is a
    float plane that validity also tests, in the same pass: a pixel stays valid where
    ``keep_bounds[0] < x < keep_bounds[1]``, and is flagged where x lies outside
    ``[keep_bounds[2], keep_bounds[3]]`` (NaN included)."""
    m = e - s
    if valid.shape[0] > 0:
        valid_blk = valid[s:e]
        for j in range(m):
            mask[j] = full if valid_blk[j] else flag_word
    if keep_x.shape[0] > 0:
        x = keep_x[s:e]
        lo, hi, fine_lo, fine_hi = keep_bounds[0], keep_bounds[1], keep_bounds[2], keep_bounds[3]
        boxes = full & ~flag_word
        none = flag_word ^ flag_word
        if valid.shape[0] > 0:
            for j in range(m):
                mask[j] &= _keep_word(x[j], lo, hi, fine_lo, fine_hi, boxes, none, flag_word)
        else:
            # The plane's words start the mask when no validity array does: a pass less.
            for j in range(m):
                mask[j] = _keep_word(x[j], lo, hi, fine_lo, fine_hi, boxes, none, flag_word)
    elif valid.shape[0] == 0:
        for j in range(m):
            mask[j] = full
    # A homogeneous tuple is indexed at run time, so these loops serve any count. Channels go four
    # at a time (then two, then one): each pass loads and stores the block's words once, and
    # with one pass per channel those loads and stores cost more than the table loads did
    # (the whole kernel over four channels of a 1080p frame, one thread: 7.2-7.7 ms, against 8.5-9.0).
    n_codes = len(codes)
    c = 0
    while c + 4 <= n_codes:
        r0, r1, r2, r3 = codes[c][s:e], codes[c + 1][s:e], codes[c + 2][s:e], codes[c + 3][s:e]
        t0, t1, t2, t3 = luts[c], luts[c + 1], luts[c + 2], luts[c + 3]
        for j in range(m):
            mask[j] &= t0[r0[j]] & t1[r1[j]] & t2[r2[j]] & t3[r3[j]]
        c += 4
    if c + 2 <= n_codes:
        r0, r1 = codes[c][s:e], codes[c + 1][s:e]
        t0, t1 = luts[c], luts[c + 1]
        for j in range(m):
            mask[j] &= t0[r0[j]] & t1[r1[j]]
        c += 2
    if c < n_codes:
        r0 = codes[c][s:e]
        t0 = luts[c]
        for j in range(m):
            mask[j] &= t0[r0[j]]


@njit(**NJIT)
def _lut_pred(mask: NDArray[np.uint64], box_class: NDArray[np.int32], first: NDArray[np.int32], m: int,
              pred: NDArray[np.int32], flag_word: np.uint64) -> int:
    """pred[:m] = the class index of each mask (its lowest box bit: first box wins, 0 for
    none); returns how many masks have the flag bit clear (a marked code). ``box_class``
    has 65 entries, the last 0 (for no box). Branch-free: whether a pixel matches any box
    is as random as the pixels, and with a branch on it 4 boxes (about half the pixels
    matching) cost twice what 1 or 16 boxes did in bench_lut.py; now they cost the same.
    8-bit words take their class from ``first`` (one load); wider ones from their lowest bit."""
    empty = flag_word ^ flag_word
    n = 0
    if flag_word != empty:
        for j in range(m):
            n += (mask[j] & flag_word) == empty
    if first.shape[0] > 0:
        for j in range(m):
            pred[j] = first[mask[j]]
        return n
    keep = ~flag_word
    for j in range(m):
        w = np.uint64(mask[j] & keep)
        low = w & (~w + np.uint64(1))
        # For w == 0 the index is 0, a real box: its class is loaded and not used.
        # w == 0 indexes the 65th entry rather than selecting 0: LLVM turns a select fed by a
        # load into a branch.
        pred[j] = box_class[_DEBRUIJN_INDEX[(low * _DEBRUIJN) >> np.uint64(58)] + 64 * np.int64(w == 0)]
    return n


@njit(**PARALLEL_NJIT)
def lut_planes_kernel(
    codes: tuple[NDArray[np.uint16], ...],
    luts: NDArray[np.uint64],
    full: np.uint64,
    valid: NDArray[np.bool_],
    keep_x: NDArray[np.float32],
    keep_bounds: NDArray[np.float32],
    box_class: NDArray[np.int32],
    first: NDArray[np.int32],
    word_labels: NDArray[np.uint16],
    class_ids: NDArray[np.uint16],
    gt: NDArray[np.int32],
    gt_codes: NDArray[np.uint8],
    gt_cells: NDArray[np.int32],
    word_cells: NDArray[np.uint32],
    labels: NDArray[np.uint16],
    conf_parts: NDArray[np.int64],
    flag_word: np.uint64,
    flag_parts: NDArray[np.int64],
    n_chunks: int,
    score: bool,
) -> None:
    """Classify by per-channel lookup tables: a pixel's box mask is the AND of one table
    word per channel (bit b set where the code lies in box b), so the cost does not grow
    with the number of boxes (up to 64).

    ``codes`` is a tuple of per-channel code arrays (all uint8 or all uint16), as a
    reader returns them, so no (C, N) copy is made; ``luts`` is (C, L) of the narrowest
    unsigned type that holds a bit per box (uint8 for up to 8 boxes: eight times less
    table to keep in cache), ``full`` its all-ones word, its ``flag_word`` bit inverted
    (see :func:`_lut_mask`). For 8-bit words ``first`` and ``word_labels`` give the class
    index and the label id of every word, one load each instead of a bit search (empty
    for wider words). Truth is ``gt`` (class indices) or, when ``gt`` is empty and
    ``gt_codes`` is not, the stored codes of an id channel with ``gt_cells``, the first
    histogram cell of every code's class (truth index times the class count; the first
    ignored cell for -1), so no index array is made. With 8-bit words, 8-bit truth codes and at
    most 127 classes (so that every cell times N_SUB fits 16 bits), ``word_cells`` (else empty)
    holds, for every pair of truth code and word at code * 256 + word, the word's label id in
    its high 16 bits and the pair's cell (times N_SUB) in its low 16: one load per pixel for
    both the label and the histogram. Chunk t counts into
    ``flag_parts[t, 0]`` the pixels where a channel's code carries the flag. ``valid`` may be
    empty (every pixel starts valid) and ``keep_x`` a float plane validity also tests (empty for
    none; see :func:`_lut_mask`). Compiled on first use for each channel count, code type and
    word type, then cached."""
    n = labels.shape[0]
    n_classes = class_ids.shape[0]
    ignored_cell = n_classes * n_classes
    by_code = gt.shape[0] == 0 and gt_codes.shape[0] > 0
    by_word = by_code and first.shape[0] > 0
    empty = flag_word ^ flag_word
    for t in prange(n_chunks):
        start, stop = span(t, n, n_chunks)
        hist = conf_parts[t]
        mask = np.empty(_BLOCK, luts.dtype)
        pred = np.empty(_BLOCK, np.int32)
        slot = np.empty(_BLOCK, np.int64)
        truth = np.empty(_BLOCK, np.int32)
        flagged = 0
        for s in range(start, stop, _BLOCK):
            e = min(s + _BLOCK, stop)
            m = e - s
            _lut_mask(codes, luts, full, valid, keep_x, keep_bounds, s, e, mask, flag_word)
            if by_word:
                # The common case in table loads: label and histogram cell per pixel, with no
                # branch, multiply or bit search. The flag count has a loop of its own: counted in
                # the histogram's loop it held that loop back, and apart it vectorises.
                if flag_word != empty:
                    for j in range(m):
                        flagged += (mask[j] & flag_word) == empty
                gc = gt_codes[s:e]
                labels_blk = labels[s:e]
                if word_cells.shape[0] > 0:
                    for j in range(m):
                        both = word_cells[(np.int64(gc[j]) << 8) | np.int64(mask[j])]
                        labels_blk[j] = both >> np.uint32(16)
                        hist[np.int64(both & np.uint32(0xFFFF)) + (j & (N_SUB - 1))] += 1
                else:
                    for j in range(m):
                        w = mask[j]
                        labels_blk[j] = word_labels[w]
                        hist[(gt_cells[gc[j]] + first[w]) * N_SUB + (j & (N_SUB - 1))] += 1
                continue
            flagged += _lut_pred(mask, box_class, first, m, pred, flag_word)
            if by_code:
                gc = gt_codes[s:e]
                for j in range(m):
                    # gt_cells holds truth * K: back to the index _emit_block expects.
                    c = gt_cells[gc[j]]
                    truth[j] = c // n_classes if c < ignored_cell else -1
                gt_blk = truth
            else:
                gt_blk = gt[s:e] if score else gt
            _emit_block(pred, class_ids, labels[s:e], gt_blk, hist, slot, m, score, n_classes, ignored_cell)
        flag_parts[t, 0] += flagged


LutPrep = tuple[Any, ...]


def lut_prep(luts: NDArray[Any], box_class: NDArray[np.int32], class_ids: NDArray[np.uint16],
             gt_table: NDArray[np.int32] | None, gt_code_type: np.dtype[Any] | None,
             flag_bit: int | None) -> LutPrep:
    """What :func:`lut_planes_kernel` takes besides the frame's arrays, from the rule set's tables
    and the truth table alone: the same for every frame of a run, so callers may keep it."""
    n_classes = class_ids.shape[0]
    if gt_table is None:
        gt_cells = _readonly_empty(np.int32)
    else:
        gt_cells = _readonly(np.where(gt_table >= 0, gt_table * np.int32(n_classes),
                                      np.int32(n_classes * n_classes)).astype(np.int32))
    full = luts.dtype.type(np.iinfo(luts.dtype).max)
    flag_word = luts.dtype.type(0 if flag_bit is None else 1 << flag_bit)
    if flag_bit is not None:
        luts = _readonly(luts ^ flag_word)
    word_cells = _readonly_empty(np.uint32)
    if luts.dtype == np.uint8:
        first = _first_class(box_class)
        word_labels = _readonly(class_ids[first])
        # For 16-bit truth codes the pairs would be 16.7 M cells, and a histogram of more than
        # 127 classes has cells beyond 16 bits: the kernel then adds the two and loads the label.
        if gt_code_type == np.uint8 and gt_cells.shape[0] and (n_classes * n_classes + n_classes) * N_SUB <= 1 << 16:
            word_cells = _word_cells(gt_cells[:256].tobytes(), first.tobytes(), word_labels.tobytes())
        first = _readonly(first)
    else:
        first, word_labels = _readonly_empty(np.int32), _readonly_empty(np.uint16)
    return luts, full, _with_no_box(box_class), first, word_labels, gt_cells, word_cells, flag_word


def run_lut_planes(
    codes: tuple[NDArray[np.uint16], ...],
    prep: LutPrep,
    valid: NDArray[np.bool_] | None,
    class_ids: NDArray[np.uint16],
    gt: NDArray[np.int32] | None,
    n_chunks: int,
    gt_codes: NDArray[np.uint8] | None = None,
    flag_bit: int | None = None,
    keep: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None,
) -> tuple[NDArray[np.uint16], NDArray[np.int64] | None, int | None, int | None]:
    """Run :func:`lut_planes_kernel` with :func:`lut_prep`'s tables; return flat labels, the
    summed matrix, the ignored count and, with ``flag_bit``, the count of pixels whose codes
    carry that bit in some channel (or whose ``keep`` value lies outside its fine bounds).
    ``valid`` None starts every pixel valid; ``keep`` is the float plane validity also tests
    and its four bounds (see :func:`_lut_mask`)."""
    n_classes = class_ids.shape[0]
    score = gt is not None or gt_codes is not None
    labels = np.empty(codes[0].shape[0], np.uint16)
    conf_parts = _confusion_parts(n_classes, n_chunks, score)
    if gt is None:
        gt = _readonly_empty(np.int32)
    if gt_codes is None:
        gt_codes = _readonly_empty(np.uint8)
    if valid is None:
        valid = _readonly_empty(np.bool_)
    keep_x, keep_bounds = (_readonly_empty(np.float32), _readonly_empty(np.float32)) if keep is None else keep
    luts, full, box_class, first, word_labels, gt_cells, word_cells, flag_word = prep
    flag_parts = np.zeros((n_chunks, 1), np.int64)
    with threads(n_chunks):
        lut_planes_kernel(codes, luts, full, valid, keep_x, keep_bounds, box_class, first, word_labels, class_ids,
                          gt, gt_codes, gt_cells, word_cells, labels, conf_parts, flag_word, flag_parts, n_chunks,
                          score)
    flagged = None if flag_bit is None else int(flag_parts.sum())
    if not score:
        return labels, None, None, flagged
    return labels, _sum_confusion(conf_parts, n_classes), _ignored(conf_parts, n_classes), flagged


@functools.lru_cache(maxsize=16)
def _word_cells(gt_cells: bytes, first: bytes, word_labels: bytes) -> NDArray[np.uint32]:
    """For every (8-bit truth code, 8-bit word) pair, at code * 256 + word: the word's label id
    in the high 16 bits, and in the low 16 the histogram cell times N_SUB (the truth code's
    first cell plus the word's class). Made once per truth table and rule set (65 536
    entries), keyed by their bytes."""
    cells = np.frombuffer(gt_cells, np.int32)[:, None] + np.frombuffer(first, np.int32)[None, :]
    labels = np.frombuffer(word_labels, np.uint16).astype(np.uint32)[None, :]
    return _readonly(((labels << np.uint32(16)) | (cells * np.int32(N_SUB)).astype(np.uint32)).reshape(-1))


def _with_no_box(box_class: NDArray[np.int32]) -> NDArray[np.int32]:
    """``box_class`` in 65 entries, the rest 0: index 64 is "no box" (see :func:`_lut_pred`)."""
    out = np.zeros(65, np.int32)
    out[:box_class.shape[0]] = box_class
    return _readonly(out)


def _first_class(box_class: NDArray[np.int32]) -> NDArray[np.int32]:
    """The class index of every 8-bit table word: that of its lowest box bit, 0 for none
    (a flag bit above the boxes is no box)."""
    words = np.arange(256)
    boxes = words & ((1 << box_class.shape[0]) - 1)
    out = np.zeros(256, np.int32)
    hit = boxes != 0
    lowest = np.log2(boxes[hit] & -boxes[hit]).astype(np.int64)
    out[hit] = box_class[lowest]
    return out


def _readonly(a: NDArray[Any]) -> NDArray[Any]:
    view = a.view()
    view.flags.writeable = False
    return view


def default_thread_count() -> int:
    """Return numba's current thread count for the calling thread."""
    return int(numba.get_num_threads())


def run_classify(
    planes: NDArray[np.float32],
    valid: NDArray[np.bool_],
    lo: NDArray[np.float32],
    hi: NDArray[np.float32],
    box_class: NDArray[np.int32],
    class_ids: NDArray[np.uint16],
    gt: NDArray[np.int32] | None,
    n_chunks: int,
    overlaps: bool,
) -> tuple[NDArray[np.uint16], NDArray[np.int64] | None, NDArray[np.int64] | None, int | None]:
    """Run :func:`classify_kernel` on ``n_chunks`` chunks; return flat labels, summed matrices
    (confusion, overlap) and the ignored count."""
    n_classes = class_ids.shape[0]
    score = gt is not None
    labels = np.empty(valid.shape[0], np.uint16)
    conf_parts = _confusion_parts(n_classes, n_chunks, score)
    side = n_classes if overlaps else 0
    overlap_parts = np.zeros((n_chunks, side, side), np.int64)
    with threads(n_chunks):
        classify_kernel(planes, valid, lo, hi, box_class, class_ids,
                        gt if score else np.empty(0, np.int32), labels, conf_parts, overlap_parts,
                        n_chunks, score, overlaps)
    overlap = overlap_parts.sum(axis=0) if overlaps else None
    if not score:
        return labels, None, overlap, None
    return labels, _sum_confusion(conf_parts, n_classes), overlap, _ignored(conf_parts, n_classes)


def _confusion_parts(n_classes: int, n_chunks: int, score: bool) -> NDArray[np.int64]:
    """Per-chunk histogram rows: K*K cells plus K for ignored pixels, N_SUB copies each.

    Ignored pixels go to cell K*K, or to K*K + prediction in the table kernel (which adds
    the prediction to every truth's first cell without a branch); all K are summed.
    Each row is padded by whole 64-byte lines so two threads never write to one
    cache line (false sharing) at a row boundary.
    """
    used = (n_classes * n_classes + n_classes) * N_SUB
    row = (-(-used // 8) + 8) * 8 if score else 0
    return np.zeros((n_chunks, row), np.int64)


def _readonly_empty(dtype: type) -> NDArray[np.generic]:
    # The type of a real (read-only) argument, so an absent one adds no compilation.
    a = np.empty(0, dtype)
    a.flags.writeable = False
    return a


def _ignored(conf_parts: NDArray[np.int64], n_classes: int) -> int:
    """Pixels counted into the ignored cells (truth -1), which the matrix leaves out."""
    cell = n_classes * n_classes
    return int(conf_parts[:, cell * N_SUB:(cell + n_classes) * N_SUB].sum())


def _sum_confusion(conf_parts: NDArray[np.int64], n_classes: int) -> NDArray[np.int64]:
    """Integer sums in a fixed order: exact and identical at any thread count."""
    n_cells = n_classes * n_classes
    cells = conf_parts[:, :n_cells * N_SUB].reshape(conf_parts.shape[0], n_cells, N_SUB).sum(axis=(0, 2))
    return cells.reshape(n_classes, n_classes)


@contextlib.contextmanager
def threads(n_chunks: int) -> Iterator[int]:
    """numba's thread count set to ``min(n_chunks, NUMBA_NUM_THREADS)`` for a call, then
    restored (numba keeps it per calling thread, so this is safe from a thread pool).
    Yields the chunk count."""
    previous = numba.get_num_threads()
    wanted = max(1, min(n_chunks, numba.config.NUMBA_NUM_THREADS))
    if wanted == previous:
        # The usual case (the chunk count is the current thread count): a set is a call into
        # the threading layer, paid twice per kernel for nothing.
        yield n_chunks
        return
    numba.set_num_threads(wanted)
    try:
        yield n_chunks
    finally:
        numba.set_num_threads(previous)
