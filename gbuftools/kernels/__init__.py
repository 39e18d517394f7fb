"""Typed entry points to the numba kernels: validate every input, never cast, then call them.

This package is the only part of gbuftools that uses numba; it imports nothing
else from gbuftools.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gbuftools._memo import ByIdentity
from gbuftools.kernels._classify import (
    LutPrep,
    _readonly_empty,
    default_thread_count,
    lut_prep,
    run_classify,
    run_lut_planes,
)
from gbuftools.kernels._classify import threads as _threads_ctx

__all__ = [
    "ClassifyResult",
    "KeepPlane",
    "and_keep",
    "boundary_counts",
    "boundary_offsets",
    "build_luts",
    "classify_confusion",
    "classify_confusion_lut",
    "classify_planes_lut",
    "flag_counts",
    "gather_codes",
    "gather_components",
    "gather_int",
    "gather_normalize3",
    "int_range",
    "interval_keep",
    "masked_stats",
    "narrow_luts",
    "normalize3",
    "octahedral_decode",
    "pack_keep",
    "reversed_z_depth",
    "step_bytes",
    "step_starts",
    "unorm_codes",
    "vector_stats",
]


@dataclass(frozen=True, slots=True)
class KeepPlane:
    """A float plane that validity tests inside :func:`classify_planes_lut`'s pass: a pixel
    stays valid only where ``lo < x < hi``, and is flagged (counted in ``flagged``) where
    ``x`` lies outside ``[fine_lo, fine_hi]``, NaN included. Bounds are taken as float32."""

    x: NDArray[np.float32]
    lo: float
    hi: float
    fine_lo: float
    fine_hi: float


@dataclass(frozen=True, slots=True)
class ClassifyResult:
    """Output of :func:`classify_confusion`.

    Attributes
    ----------
    labels : ndarray of uint16, shape (H, W)
        Label id of every pixel (``class_ids[predicted index]``; 0 = unlabelled).
    confusion : ndarray of int64, shape (K, K), or None
        ``confusion[t, p]`` counts pixels whose truth index is ``t`` and whose
        predicted index is ``p``.  None when no ``gt`` was given.
    overlap : ndarray of int64, shape (K, K), or None
        ``overlap[a, b]`` counts valid pixels whose winning class index is
        ``a`` and that also fall in a box of class ``b != a``.  The diagonal
        and row 0 are always zero.  None unless ``overlaps=True``.
    ignored : int or None
        Pixels whose truth index is -1, which ``confusion`` leaves out. None when no
        ``gt`` was given.
    flagged : int or None
        Pixels where some channel's code carries :func:`classify_planes_lut`'s
        ``flag_bit``; None without one.
    """

    labels: NDArray[np.uint16]
    confusion: NDArray[np.int64] | None
    overlap: NDArray[np.int64] | None
    ignored: int | None = None
    flagged: int | None = None


def _check_array(
    name: str, arr: object, dtype: type[np.generic], ndim: int, shape_doc: str
) -> NDArray[Any]:
    # The dtype's name is looked up only for a message: it is not free, and this runs on every kernel call.
    if not isinstance(arr, np.ndarray):
        want = np.dtype(dtype).name
        raise TypeError(
            f"{name}: expected a numpy.ndarray of {want} with shape {shape_doc}, found "
            f"{type(arr).__name__}; convert it with np.asarray({name}, dtype=np.{want})"
        )
    if arr.dtype != np.dtype(dtype):
        want = np.dtype(dtype).name
        raise TypeError(
            f"{name}: expected dtype {want} (native byte order), found {arr.dtype.str} "
            f"({arr.dtype.name}); inputs are never cast silently, convert explicitly with "
            f"{name}.astype(np.{want}) if that conversion is what you mean"
        )
    if arr.ndim != ndim:
        raise ValueError(
            f"{name}: expected {ndim} dimensions with shape {shape_doc}, found {arr.ndim} "
            f"dimensions with shape {arr.shape}"
        )
    if not arr.flags.c_contiguous:
        raise ValueError(
            f"{name}: expected a C-contiguous array, found strides {arr.strides} for shape "
            f"{arr.shape} (a slice, transpose or channel view); pass np.ascontiguousarray({name})"
        )
    if not arr.flags.aligned:
        raise ValueError(
            f"{name}: expected memory aligned to its {arr.dtype.itemsize}-byte items, found an "
            f"unaligned buffer; pass a copy made with np.array({name}, copy=True)"
        )
    return arr


def _check_shape(name: str, arr: NDArray[Any], expected: tuple[int, ...], why: str) -> None:
    if arr.shape != expected:
        raise ValueError(f"{name}: expected shape {expected} ({why}), found {arr.shape}")


def classify_confusion(
    planes: NDArray[np.float32],
    valid: NDArray[np.bool_],
    lo: NDArray[np.float32],
    hi: NDArray[np.float32],
    box_class: NDArray[np.int32],
    class_ids: NDArray[np.uint16],
    gt: NDArray[np.int32] | None,
    *,
    overlaps: bool = False,
    n_threads: int | None = None,
) -> ClassifyResult:
    """Label every pixel by the first box that contains it and count a confusion matrix.

    A pixel is classified by testing the boxes in array order: the first box
    ``b`` with ``lo[b, c] <= planes[c, y, x] <= hi[b, c]`` for every channel
    ``c`` (closed intervals) wins, giving predicted index ``box_class[b]`` and
    label ``class_ids[box_class[b]]``.  A channel whose interval is
    ``[-inf, inf]`` is not bounded by the box and not tested; a NaN value fails
    every interval that bounds its channel, even one with an infinite side.  Pixels that
    are not ``valid``, or that match no box, get index 0 and label 0.

    Parameters
    ----------
    planes : ndarray of float32, shape (C, H, W), C-contiguous
        One plane per channel tested by the boxes.  ``C == 0`` is allowed (every
        box then contains every valid pixel).
    valid : ndarray of bool, shape (H, W), C-contiguous
        Pixels to classify; the others are labelled 0.
    lo, hi : ndarray of float32, shape (B, C), C-contiguous
        Inclusive bounds of each box; use ``-inf`` / ``+inf`` for an unbounded
        side.  NaN bounds are refused.  ``B == 0`` is allowed, and a box with
        ``lo > hi`` on some channel is legal and matches nothing.
    box_class : ndarray of int32, shape (B,)
        Class index (1..K-1) of each box.  Boxes are in priority order.
    class_ids : ndarray of uint16, shape (K,)
        Label id written for each class index; ``class_ids[0]`` must be 0.
        Classes without boxes are allowed.
    gt : ndarray of int32, shape (H, W), C-contiguous, or None
        Truth class index (0..K-1) of each pixel, or -1 to leave the pixel out
        of the confusion matrix.  None skips scoring.
    overlaps : bool, default False
        Also count, over valid pixels (whatever ``gt`` says), how often a
        pixel's winning class coexists with a matching box of another class.
    n_threads : int or None, default None
        Number of contiguous pixel chunks, each counted into its own partial
        matrix, and the number of threads that run them (capped at numba's
        ``NUMBA_NUM_THREADS``).  None uses ``numba.get_num_threads()``.  The
        result is identical for every value.

    Returns
    -------
    ClassifyResult
        ``labels`` (uint16, (H, W)), ``confusion`` (int64, (K, K), rows = truth
        index, columns = predicted index, or None) and ``overlap`` (int64,
        (K, K), or None).

    Raises
    ------
    TypeError
        An input is not an ndarray or has the wrong dtype (nothing is cast).
    ValueError
        Wrong number of dimensions, disagreeing shapes, a non-contiguous or
        unaligned array, NaN bounds, ``box_class`` outside 1..K-1, ``gt``
        outside -1..K-1, ``class_ids[0] != 0`` or a bad ``n_threads``.

    Examples
    --------
    >>> import numpy as np
    >>> planes = np.array([[[0.1, 0.5, 0.9]]], dtype=np.float32)
    >>> r = classify_confusion(
    ...     planes, np.ones((1, 3), bool),
    ...     lo=np.array([[0.4]], np.float32), hi=np.array([[np.inf]], np.float32),
    ...     box_class=np.array([1], np.int32), class_ids=np.array([0, 7], np.uint16),
    ...     gt=np.array([[0, 1, 0]], np.int32))
    >>> r.labels.tolist()
    [[0, 7, 7]]
    >>> r.confusion.tolist()
    [[1, 1], [0, 1]]
    """
    planes = _check_array("planes", planes, np.float32, 3, "(C, H, W)")
    n_channels, height, width = planes.shape
    valid = _check_array("valid", valid, np.bool_, 2, "(H, W)")
    _check_shape("valid", valid, (height, width), "(H, W) of planes")
    lo = _check_array("lo", lo, np.float32, 2, "(B, C)")
    n_boxes = lo.shape[0]
    _check_shape("lo", lo, (n_boxes, n_channels), f"(B, C) with C = {n_channels} planes")
    hi = _check_array("hi", hi, np.float32, 2, "(B, C)")
    _check_shape("hi", hi, lo.shape, "the shape of lo")
    box_class = _check_array("box_class", box_class, np.int32, 1, "(B,)")
    _check_shape("box_class", box_class, (n_boxes,), "one class index per row of lo/hi")
    n_classes = _check_classes(class_ids, box_class)
    for name, bound in (("lo", lo), ("hi", hi)):
        if np.isnan(bound).any():
            where = tuple(int(v) for v in np.argwhere(np.isnan(bound))[0])
            raise ValueError(
                f"{name}: expected finite or infinite bounds, found NaN at [box, channel] = "
                f"{list(where)}; use -inf (lo) or +inf (hi) for an unbounded side"
            )
    gt = _check_gt(gt, (height, width), n_classes)
    if not isinstance(overlaps, (bool, np.bool_)):
        raise TypeError(f"overlaps: expected a bool, found {type(overlaps).__name__}")
    n_threads = _thread_count(n_threads)

    n_pixels = height * width
    labels, confusion, overlap, ignored = run_classify(
        planes.reshape(n_channels, n_pixels),
        valid.reshape(n_pixels),
        lo,
        hi,
        box_class,
        class_ids,
        None if gt is None else gt.reshape(n_pixels),
        int(n_threads),
        bool(overlaps),
    )
    return ClassifyResult(
        labels=labels.reshape(height, width), confusion=confusion, overlap=overlap, ignored=ignored
    )


def _check_classes(class_ids: Any, box_class: NDArray[np.int32]) -> int:
    """Validate ``class_ids`` and that every box names a class index; return K."""
    class_ids = _check_array("class_ids", class_ids, np.uint16, 1, "(K,)")
    n_classes = class_ids.shape[0]
    if n_classes == 0 or class_ids[0] != 0:
        found = "an empty array" if n_classes == 0 else f"class_ids[0] == {int(class_ids[0])}"
        raise ValueError(
            f"class_ids: expected class_ids[0] == 0 (index 0 is the unlabelled class), found "
            f"{found}; put the unlabelled id 0 first"
        )
    if box_class.size:
        bmin, bmax = int(box_class.min()), int(box_class.max())
        if bmin < 1 or bmax > n_classes - 1:
            raise ValueError(
                f"box_class: expected class indices in 1..{n_classes - 1} (K = {n_classes} "
                f"class_ids; index 0 is reserved for unlabelled), found values in {bmin}..{bmax}; "
                "map class ids to indices into class_ids, not to label ids"
            )
    return n_classes


def _check_gt(gt: Any, shape: tuple[int, int], n_classes: int) -> NDArray[np.int32] | None:
    if gt is None:
        return None
    gt = _check_array("gt", gt, np.int32, 2, "(H, W)")
    _check_shape("gt", gt, shape, "(H, W) of the frame")
    if gt.size:
        gmin, gmax = int_range(gt)
        if gmin < -1 or gmax > n_classes - 1:
            raise ValueError(
                f"gt: expected truth class indices in -1..{n_classes - 1} (-1 = ignore, "
                f"K = {n_classes}), found values in {gmin}..{gmax}; map truth label ids to "
                "class indices and mark ignored pixels with -1"
            )
    return gt


def int_range(x: NDArray[np.int32], *, n_threads: int | None = None) -> tuple[int, int]:
    """``(min, max)`` of a non-empty int32 array in one parallel pass."""
    from gbuftools.kernels._scalar import int_range as kernel

    flat = np.ascontiguousarray(x).reshape(-1)
    if flat.dtype != np.int32 or flat.size == 0:
        raise TypeError(f"x: expected a non-empty int32 array, found {flat.dtype} of size {flat.size}")
    parts = np.empty((_thread_count(n_threads), 2), np.int64)
    view = flat.view()
    view.flags.writeable = False
    with _threads_ctx(parts.shape[0]):
        kernel(view, parts)
    return int(parts[:, 0].min()), int(parts[:, 1].max())


def _check_coded_gt(gt: Any, codes: Any, table: Any, shape: tuple[int, int],
                    n_classes: int) -> tuple[NDArray[Any], NDArray[np.int32]]:
    if gt is not None or codes is None or table is None:
        raise TypeError("gt_codes, gt_table: give both, and no gt")
    codes = _codes_arg(codes)
    _check_shape("gt_codes", codes, shape, "(H, W) of the frame")
    table = _check_array("gt_table", table, np.int32, 1, "(codes,)")
    if table.shape[0] < _n_codes(codes.dtype):
        raise ValueError(f"gt_table: needs an entry for every {codes.dtype} code, found {table.shape[0]}")
    lo, hi = int(table.min()), int(table.max())
    if lo < -1 or hi > n_classes - 1:
        raise ValueError(f"gt_table: expected class indices in -1..{n_classes - 1}, found {lo}..{hi}")
    return codes, table


# Codes each unsigned code type holds; np.iinfo builds its answer anew on every call, and the
# checks below run on every kernel call.
_N_CODES = {np.dtype(np.uint8): 256, np.dtype(np.uint16): 65536, np.dtype(np.uint32): 2**32}


def _n_codes(dtype: Any) -> int:
    n = _N_CODES.get(dtype)
    return int(np.iinfo(dtype).max) + 1 if n is None else n


def _thread_count(n_threads: Any) -> int:
    if n_threads is None:
        return default_thread_count()
    if isinstance(n_threads, (bool, np.bool_)):
        raise TypeError(f"n_threads: expected a positive int or None, found bool {n_threads!r}")
    try:
        n = operator.index(n_threads)
    except TypeError as err:
        raise TypeError(
            f"n_threads: expected a positive int or None, found {type(n_threads).__name__}"
        ) from err
    if n < 1:
        raise ValueError(f"n_threads: expected a positive int or None, found {n}")
    return n


LUT_SIZE = 65536
MAX_LUT_BOXES = 64
# lut_prep's tables per rule set, truth table, truth code type and flag bit.
_LUT_PREPS = ByIdentity(8)
_LUT_WORDS = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.uint32), np.dtype(np.uint64))


def narrow_luts(luts: NDArray[np.uint64], n_boxes: int) -> NDArray[Any]:
    """The tables of :func:`build_luts` in the narrowest word with a bit per box: a smaller
    table keeps more of itself in cache, and the labels are the same."""
    for word in _LUT_WORDS:
        if n_boxes <= word.itemsize * 8:
            return np.ascontiguousarray(luts.astype(word))
    raise ValueError(f"n_boxes: lookup tables hold at most {MAX_LUT_BOXES} boxes, found {n_boxes}")


def build_luts(lo: NDArray[np.float32], hi: NDArray[np.float32],
               values: list[NDArray[np.float32]]) -> NDArray[np.uint64]:
    """Per-channel box tables for :func:`classify_confusion_lut`.

    ``values[c][k]`` is the canonical value that stored code ``k`` of channel
    ``c`` decodes to (any per-channel decode, exactly as the decoder computes
    it; NaN for codes that cannot occur). Bit ``b`` of ``luts[c, k]`` is set when
    that value lies in box ``b``'s interval for channel ``c``, or when box ``b``
    leaves the channel unbounded. Because the test is done on the decoded value
    of every possible code, the tables are exact: the same labels as comparing
    decoded floats, and bounds fall between codes the layout can hold.
    """
    n_boxes, n_channels = lo.shape
    if n_boxes > MAX_LUT_BOXES:
        raise ValueError(f"lo: lookup tables hold at most {MAX_LUT_BOXES} boxes, found {n_boxes}; "
                         "use classify_confusion for more")
    if len(values) != n_channels:
        raise ValueError(f"values: expected one table per channel ({n_channels}), found {len(values)}")
    luts = np.zeros((n_channels, LUT_SIZE), np.uint64)
    for c, table in enumerate(values):
        table = np.asarray(table, dtype=np.float32)
        if table.shape != (LUT_SIZE,):
            raise ValueError(f"values[{c}]: expected shape ({LUT_SIZE},), found {table.shape}")
        for b in range(n_boxes):
            unbounded = lo[b, c] == -np.inf and hi[b, c] == np.inf
            inside = np.ones(LUT_SIZE, bool) if unbounded else (table >= lo[b, c]) & (table <= hi[b, c])
            luts[c] |= inside.astype(np.uint64) << np.uint64(b)
    return luts


def classify_confusion_lut(
    codes: NDArray[np.uint16],
    luts: NDArray[np.uint64],
    valid: NDArray[np.bool_],
    box_class: NDArray[np.int32],
    class_ids: NDArray[np.uint16],
    gt: NDArray[np.int32] | None,
    *,
    n_threads: int | None = None,
) -> ClassifyResult:
    """Label pixels from their stored codes through per-channel box tables, and count a confusion.

    The same semantics as :func:`classify_confusion` (first box wins, invalid
    pixels unlabelled, ``gt == -1`` ignored, rows = truth) for up to 64 boxes,
    at a cost that does not depend on the number of boxes: a pixel's box mask
    is the AND of one 64-bit table word per channel, the lowest set bit its box.

    Parameters
    ----------
    codes : ndarray of uint16, shape (C, H, W)
        The stored code of each channel (8/10/16-bit integers, or the bits of a
        half float), C-contiguous.
    luts : ndarray of uint64, shape (C, 65536)
        From :func:`build_luts`.
    valid, box_class, class_ids, gt, n_threads
        As for :func:`classify_confusion`; ``box_class`` has at most 64 boxes.
    """
    codes = _check_array("codes", codes, np.uint16, 3, "(C, H, W)")
    return classify_planes_lut(tuple(codes), luts, valid, box_class, class_ids, gt, n_threads=n_threads)


def flag_counts(codes: tuple[NDArray[Any], ...], flags: tuple[NDArray[np.uint8], ...],
                valid: NDArray[np.bool_] | None, *, n_threads: int | None = None) -> list[tuple[int, int]]:
    """Per channel, ``(n_any, n_valid)``: pixels anywhere whose code has bit 0 of
    ``flags[c][code]`` set, and pixels where ``valid`` (None: anywhere) whose code has bit 1
    set. One parallel pass over all channels; ``flags[c]`` lists every code of ``codes[c]``."""
    from gbuftools.kernels._gather import flag_counts_planes

    if not isinstance(codes, tuple) or len(codes) != len(flags):
        raise TypeError("codes, flags: expected tuples of equal length")
    if not codes:
        return []
    codes = tuple(_codes_arg(c) for c in codes)
    for c, (f, cd) in enumerate(zip(flags, codes, strict=True)):
        if f.dtype != np.uint8 or f.ndim != 1 or f.shape[0] < _n_codes(cd.dtype):
            raise TypeError(f"flags[{c}]: expected uint8 with an entry per {cd.dtype} code, found "
                            f"{f.dtype} {f.shape}")
        if cd.shape != codes[0].shape or (valid is not None and cd.shape != valid.shape):
            raise TypeError(f"codes[{c}]: expected shape {codes[0].shape if valid is None else valid.shape}, "
                            f"found {cd.shape}")
    if valid is not None and valid.dtype != np.bool_:
        raise TypeError(f"valid: expected bool, found {valid.dtype}")
    n_chunks = _thread_count(n_threads)
    flat_valid = _readonly_empty(np.bool_) if valid is None else _readonly(np.ascontiguousarray(valid).reshape(-1))
    out: list[tuple[int, int]] = [(0, 0)] * len(codes)
    # One pass per code type (8-bit stencil, half material codes) rather than widening
    # the narrow codes into a copy.
    for dtype in dict.fromkeys(c.dtype for c in codes):
        group = [i for i, c in enumerate(codes) if c.dtype == dtype]
        n_codes = np.iinfo(dtype).max + 1
        table = np.ascontiguousarray(np.stack([flags[i][:n_codes] for i in group]))
        parts = np.zeros((n_chunks, len(group), 2), np.int64)
        with _threads_ctx(n_chunks):
            flag_counts_planes(tuple(_readonly(codes[i].reshape(-1)) for i in group), _readonly(table),
                               flat_valid, parts)
        for i, (a, v) in zip(group, parts.sum(axis=0), strict=True):
            out[i] = (int(a), int(v))
    return out


def pack_keep(keep: NDArray[np.bool_], marks: NDArray[Any] | None, n_codes: int) -> NDArray[np.uint8]:
    """The table :func:`and_keep` reads: bit 0 set for a code ``keep`` keeps, bit 1 for one
    ``marks`` marks (non-zero), over the first ``n_codes`` codes (256 or 65536)."""
    if keep.dtype != np.bool_ or keep.ndim != 1 or keep.shape[0] < n_codes:
        raise TypeError(f"keep: expected bool with an entry per code ({n_codes}), found {keep.dtype} {keep.shape}")
    table = keep[:n_codes].astype(np.uint8)
    if marks is not None:
        if marks.ndim != 1 or marks.shape[0] < n_codes:
            raise TypeError(f"marks: expected an entry per code ({n_codes}), found shape {marks.shape}")
        table |= (marks[:n_codes] != 0).astype(np.uint8) << 1
    table.flags.writeable = False
    return table


def and_keep(valid: NDArray[np.bool_], codes: NDArray[Any], keep: NDArray[np.bool_] | None = None,
             marks: NDArray[Any] | None = None, *, packed: NDArray[np.uint8] | None = None,
             overwrite: bool = False, n_threads: int | None = None) -> int:
    """In place, ``valid &= keep[codes]`` (``valid`` C-contiguous bool, ``keep`` one entry per
    code), or with ``overwrite`` ``valid[...] = keep[codes]`` whatever ``valid`` held (np.empty
    will do); returns how many pixels hold a code that ``marks`` (same length, non-zero =
    marked) marks, counted in the same pass, or 0 without ``marks``. ``packed``, the table
    :func:`pack_keep` makes of them, stands for both when a caller keeps it across frames."""
    from gbuftools.kernels._gather import and_keep as kernel

    codes = _codes_arg(codes)
    if valid.dtype != np.bool_ or not valid.flags.c_contiguous or valid.shape != codes.shape:
        raise TypeError(f"valid: expected C-contiguous bool of shape {codes.shape}")
    n_codes = _n_codes(codes.dtype)
    if packed is None:
        if keep is None:
            raise TypeError("and_keep: pass keep (and marks), or packed")
        packed = pack_keep(keep, marks, n_codes)
    elif keep is not None or marks is not None:
        raise TypeError("and_keep: pass keep (and marks), or packed, not both")
    elif packed.dtype != np.uint8 or packed.ndim != 1 or packed.shape[0] != n_codes:
        raise TypeError(f"packed: expected uint8 with an entry per {codes.dtype} code, found {packed.dtype} "
                        f"{packed.shape}")
    marked = np.zeros(_thread_count(n_threads), np.int64)
    with _threads_ctx(marked.shape[0]):
        kernel(valid.reshape(-1), codes.reshape(-1), _readonly(packed), marked, overwrite)
    return int(marked.sum())


def gather_int(table: NDArray[np.int32], codes: NDArray[Any], *, n_threads: int | None = None) -> NDArray[np.int32]:
    """``table[codes]`` for an int32 or int8 table with an entry for every code, in the table's type."""
    from gbuftools.kernels._gather import gather_int as kernel

    codes = _codes_arg(codes)
    if table.dtype not in (np.int32, np.int8) or table.ndim != 1 or table.shape[0] < _n_codes(codes.dtype):
        raise TypeError(f"table: expected int32 or int8 with an entry per {codes.dtype} code, found {table.dtype} "
                        f"{table.shape}")
    out = np.empty(codes.size, table.dtype)
    with _threads_ctx(_thread_count(n_threads)) as n:
        kernel(np.ascontiguousarray(table), codes.reshape(-1), out, n)
    return out.reshape(codes.shape)


def _codes_arg(codes: Any) -> NDArray[Any]:
    if not isinstance(codes, np.ndarray) or codes.dtype not in (np.uint8, np.uint16):
        raise TypeError(f"codes: expected uint8 or uint16, found {getattr(codes, 'dtype', type(codes).__name__)}")
    return np.ascontiguousarray(codes)


def gather_codes(table: NDArray[Any], codes: NDArray[Any], *,
                 n_threads: int | None = None) -> tuple[NDArray[Any], bool]:
    """Decode stored codes through a value table: ``(table[codes], any refused)``.

    ``table`` is float32 (NaN marks a code the decode chain refuses) or uint32
    (0xFFFFFFFF marks one), with an entry for every possible code; ``codes`` is
    uint8 or uint16 of any shape, C-contiguous.
    """
    from gbuftools.kernels._gather import gather

    if table.dtype not in (np.float32, np.uint32) or table.ndim != 1 or not table.flags.c_contiguous:
        raise TypeError(f"table: expected a 1-D C-contiguous float32 or uint32 array, found {table.dtype} "
                        f"with shape {table.shape}")
    if codes.dtype not in (np.uint8, np.uint16) or not codes.flags.c_contiguous:
        raise TypeError(f"codes: expected C-contiguous uint8 or uint16, found {codes.dtype}; "
                        "view half floats as uint16")
    if table.shape[0] < _n_codes(codes.dtype):
        raise ValueError(f"table: needs {np.iinfo(codes.dtype).max + 1} entries for {codes.dtype} codes, "
                         f"found {table.shape[0]}")
    flat = codes.reshape(-1)
    out = np.empty(flat.shape[0], table.dtype)
    marker = np.float32(np.nan) if table.dtype == np.float32 else np.uint32(0xFFFFFFFF)
    bad = np.zeros(_thread_count(n_threads), np.bool_)
    with _threads_ctx(bad.shape[0]):
        gather(table, flat, out, bad, marker)
    return out.reshape(codes.shape), bool(bad.any())


def gather_components(tables: list[NDArray[np.float32]], codes: list[NDArray[Any]], *,
                      n_threads: int | None = None) -> tuple[NDArray[np.float32], bool]:
    """A vector channel from its components' codes: ``(out, any refused)`` with ``out[..., c]
    = tables[c][codes[c]]``, gathered straight into the (..., C) layout (no per-plane arrays
    stacked afterwards). Tables are float32 with NaN for refused codes; codes share one
    shape and one type, uint8 or uint16."""
    from gbuftools.kernels._gather import gather_interleaved

    if not codes or len(tables) != len(codes):
        raise ValueError(f"codes: expected one array per table ({len(tables)}), found {len(codes)}")
    kind, shape = codes[0].dtype, codes[0].shape
    if kind not in (np.uint8, np.uint16) or any(c.dtype != kind or c.shape != shape for c in codes):
        raise TypeError(f"codes: expected uint8 or uint16 arrays of one type and shape, found "
                        f"{[(str(c.dtype), c.shape) for c in codes]}")
    stacked = np.ascontiguousarray(np.stack(tables), dtype=np.float32)
    if stacked.ndim != 2 or stacked.shape[1] < np.iinfo(kind).max + 1:
        raise ValueError(f"tables: expected {np.iinfo(kind).max + 1} float32 entries each, found {stacked.shape}")
    flat = tuple(np.ascontiguousarray(c).reshape(-1) for c in codes)
    out = np.empty((flat[0].shape[0], len(codes)), np.float32)
    bad = np.zeros(_thread_count(n_threads), np.bool_)
    with _threads_ctx(bad.shape[0]):
        gather_interleaved(stacked, flat, out, bad)
    return out.reshape(*shape, len(codes)), bool(bad.any())


def octahedral_decode(p: NDArray[np.float32], *, n_threads: int | None = None) -> NDArray[np.float32]:
    """Octahedral decode of ``p`` (..., 2) in [-1, 1] to unit vectors (..., 3), float32.

    The lower hemisphere is folded back (each of x, y moves towards zero by
    max(-z, 0)) and the result normalised; a zero vector stays zero.
    """
    from gbuftools.kernels._normals import octahedral_kernel

    if not isinstance(p, np.ndarray) or p.dtype != np.float32 or p.shape[-1:] != (2,):
        raise TypeError(f"p: expected float32 (..., 2), found {getattr(p, 'dtype', type(p).__name__)} "
                        f"with shape {getattr(p, 'shape', None)}")
    flat = np.ascontiguousarray(p).reshape(-1, 2)
    out = np.empty((flat.shape[0], 3), np.float32)
    with _threads_ctx(_thread_count(n_threads)) as n:
        octahedral_kernel(flat, out, n)
    return out.reshape(*p.shape[:-1], 3)


def normalize3(v: NDArray[np.float32], *, n_threads: int | None = None) -> tuple[NDArray[np.float32],
                                                                                 NDArray[np.float32]]:
    """``(v / |v|, |v|)`` for float32 vectors ``v`` (..., 3), in float32 with the length summed
    as x*x + y*y + z*z: zero vectors stay zero, a vector with a NaN component becomes NaN."""
    from gbuftools.kernels._normals import normalize_kernel

    if not isinstance(v, np.ndarray) or v.dtype != np.float32 or v.shape[-1:] != (3,):
        raise TypeError(f"v: expected float32 (..., 3), found {getattr(v, 'dtype', type(v).__name__)} "
                        f"with shape {getattr(v, 'shape', None)}")
    flat = np.ascontiguousarray(v).reshape(-1, 3)
    out = np.empty_like(flat)
    length = np.empty(flat.shape[0], np.float32)
    with _threads_ctx(_thread_count(n_threads)) as n:
        normalize_kernel(flat, out, length, n)
    return out.reshape(v.shape), length.reshape(v.shape[:-1])


def gather_normalize3(tables: list[NDArray[np.float32]], codes: list[NDArray[Any]], *, sample_step: int = 0,
                      block: int = 16384, n_threads: int | None = None) -> tuple[NDArray[np.float32], bool,
                                                                                NDArray[np.float32],
                                                                                NDArray[np.float32]]:
    """:func:`normalize3` of the vectors ``v[..., c] = tables[c][codes[c]]`` in one pass, without
    making ``v``: ``(out, any refused, sample_v, sample_len)``. Tables are float32 with NaN for
    refused codes (``out`` is then meaningless); three code arrays share one shape and one type,
    uint8 or uint16. With ``sample_step`` s > 0, ``sample_v[c]`` and ``sample_len`` are
    ``v[..., c]`` and ``|v|`` at flat pixels 0, s, 2s, ... (``v.reshape(-1, 3)[::s, c]``); else
    they are empty. ``block`` pixels are gathered at a time into per-thread planes, which the
    default keeps within a core's L2 cache while it makes few blocks; the result is the same for
    every value."""
    from gbuftools.kernels._normals import gather_normalize_kernel

    if len(tables) != 3 or len(codes) != 3:
        raise ValueError(f"tables, codes: expected three of each, found {len(tables)} and {len(codes)}")
    kind, shape = codes[0].dtype, codes[0].shape
    if kind not in (np.uint8, np.uint16) or any(c.dtype != kind or c.shape != shape for c in codes):
        raise TypeError(f"codes: expected uint8 or uint16 arrays of one type and shape, found "
                        f"{[(str(c.dtype), c.shape) for c in codes]}")
    for i, t in enumerate(tables):
        _check_array(f"tables[{i}]", t, np.float32, 1, "(codes,)")
        if t.shape[0] < _n_codes(kind):
            raise ValueError(f"tables[{i}]: needs {np.iinfo(kind).max + 1} entries for {kind} codes, "
                             f"found {t.shape[0]}")
    if isinstance(sample_step, (bool, np.bool_)) or operator.index(sample_step) < 0:
        raise ValueError(f"sample_step: expected a whole number >= 0, found {sample_step!r}")
    if isinstance(block, (bool, np.bool_)) or operator.index(block) < 1:
        raise ValueError(f"block: expected a whole number >= 1, found {block!r}")
    flat = tuple(_readonly(np.ascontiguousarray(c).reshape(-1)) for c in codes)
    n = flat[0].shape[0]
    n_samples = -(-n // sample_step) if sample_step else 0
    out = np.empty(3 * n, np.float32)
    sample_v = np.empty((3, n_samples), np.float32)
    sample_len = np.empty(n_samples, np.float32)
    bad = np.zeros(_thread_count(n_threads), np.bool_)
    scratch = np.empty((bad.shape[0], 3, min(block, max(n, 1))), np.float32)
    with _threads_ctx(bad.shape[0]):
        gather_normalize_kernel(tuple(_readonly(t) for t in tables), flat, out, scratch, int(sample_step), sample_v,
                                sample_len, bad)
    return out.reshape(*shape, 3), bool(bad.any()), sample_v, sample_len


def classify_planes_lut(
    codes: tuple[NDArray[Any], ...],
    luts: NDArray[np.uint64],
    valid: NDArray[np.bool_] | None,
    box_class: NDArray[np.int32],
    class_ids: NDArray[np.uint16],
    gt: NDArray[np.int32] | None,
    *,
    gt_codes: NDArray[Any] | None = None,
    gt_table: NDArray[np.int32] | None = None,
    flag_bit: int | None = None,
    keep: KeepPlane | None = None,
    n_threads: int | None = None,
) -> ClassifyResult:
    """:func:`classify_confusion_lut` over one code array per channel instead of a stacked one.

    ``codes`` is a tuple of C-contiguous (H, W) arrays, all uint8 or all uint16
    (the stored codes as the reader returned them); no (C, H, W) copy is made.
    Instead of ``gt``, truth may be given as ``gt_codes`` (uint8/uint16 (H, W), the
    stored codes of an id channel) and ``gt_table`` (int32, the class index of every
    code, -1 = ignored), looked up inside the kernel. ``flag_bit`` names a bit of the table
    words that marks codes rather than a box (above the boxes); the result's ``flagged``
    counts the pixels where any channel's code carries it, from the same pass.
    ``valid`` None starts every pixel valid. ``keep`` (which needs ``flag_bit``) is a float
    plane validity also tests in the same pass; its flagged pixels are counted with the
    marked codes. A coded validity test needs no argument: it is one more channel whose
    table word is all boxes for a code it keeps and none for one it does not.
    """
    if not isinstance(codes, tuple) or not codes:
        raise TypeError("codes: expected a non-empty tuple of (H, W) code arrays")
    kinds = {c.dtype for c in codes}
    if len(kinds) != 1 or kinds.pop() not in (np.uint8, np.uint16):
        raise TypeError(f"codes: expected all uint8 or all uint16, found {[str(c.dtype) for c in codes]}")
    shape = codes[0].shape
    for i, c in enumerate(codes):
        _check_array(f"codes[{i}]", c, c.dtype, 2, "(H, W)")
        _check_shape(f"codes[{i}]", c, shape, "(H, W) of codes[0]")
    height, width = shape
    if not isinstance(luts, np.ndarray) or luts.dtype not in _LUT_WORDS:
        raise TypeError(f"luts: expected uint8/16/32/64, found {getattr(luts, 'dtype', type(luts).__name__)}")
    luts = _check_array("luts", luts, luts.dtype, 2, f"(C, {LUT_SIZE})")
    _check_shape("luts", luts, (len(codes), LUT_SIZE), f"one {LUT_SIZE}-entry table per channel")
    if valid is not None:
        valid = _check_array("valid", valid, np.bool_, 2, "(H, W)")
        _check_shape("valid", valid, shape, "(H, W) of codes")
    box_class = _check_array("box_class", box_class, np.int32, 1, "(B,)")
    if box_class.shape[0] > luts.dtype.itemsize * 8:
        raise ValueError(f"box_class: {luts.dtype} tables hold at most {luts.dtype.itemsize * 8} boxes, "
                         f"found {box_class.shape[0]}")
    n_classes = _check_classes(class_ids, box_class)
    gt = _check_gt(gt, shape, n_classes)
    if gt_codes is not None or gt_table is not None:
        gt_codes, gt_table = _check_coded_gt(gt, gt_codes, gt_table, shape, n_classes)
    if flag_bit is not None and not box_class.shape[0] <= flag_bit < luts.dtype.itemsize * 8:
        raise ValueError(f"flag_bit: expected a bit above the {box_class.shape[0]} boxes of {luts.dtype} words, "
                         f"found {flag_bit}")
    kept = None
    if keep is not None:
        if flag_bit is None:
            raise ValueError("keep: a kept plane's flagged pixels need a flag_bit")
        x = _check_array("keep.x", keep.x, np.float32, 2, "(H, W)")
        _check_shape("keep.x", x, shape, "(H, W) of codes")
        kept = (_readonly(x.reshape(-1)),
                _readonly(np.array([keep.lo, keep.hi, keep.fine_lo, keep.fine_hi], np.float32)))
    n_pixels = height * width
    # Read-only views throughout: the kernel is compiled per argument type, and writable
    # and read-only arrays are different types to numba (a mixed tuple would not even be
    # homogeneous), so one type per channel count and code type keeps the cache small.
    tables = (luts, box_class, class_ids, gt_table)
    code_type = None if gt_codes is None else gt_codes.dtype

    def prep() -> LutPrep:
        return lut_prep(_readonly(luts), _readonly(box_class), _readonly(class_ids),
                        None if gt_table is None else _readonly(gt_table), code_type, flag_bit)

    # The rule set's and truth table's share is kept for the next frame when every table is
    # read-only and owns its memory (gbuftools' own cached tables are), taken then as never changing.
    labels, confusion, ignored, flagged = run_lut_planes(
        tuple(_readonly(c.reshape(n_pixels)) for c in codes),
        _LUT_PREPS.get_if_unchanging(tables, (code_type, flag_bit), prep),
        None if valid is None else _readonly(valid.reshape(n_pixels)), _readonly(class_ids),
        None if gt is None else _readonly(gt.reshape(n_pixels)), _thread_count(n_threads),
        None if gt_codes is None else _readonly(gt_codes.reshape(n_pixels)), flag_bit, kept)
    return ClassifyResult(labels=labels.reshape(height, width), confusion=confusion, overlap=None,
                          ignored=ignored, flagged=flagged)


def _readonly(a: NDArray[Any]) -> NDArray[Any]:
    view = a.view()
    view.flags.writeable = False
    return view


def _flat_f32(name: str, x: Any) -> NDArray[np.float32]:
    if not isinstance(x, np.ndarray) or x.dtype != np.float32:
        raise TypeError(f"{name}: expected a float32 array, found {getattr(x, 'dtype', type(x).__name__)}")
    return np.ascontiguousarray(x).reshape(-1)


def unorm_codes(x: NDArray[np.float32], bits: int, *, dtype: type = np.uint32,
                n_threads: int | None = None) -> tuple[NDArray[Any], int]:
    """``(codes, n_outside)``: the n-bit UNORM codes of float32 values (bits <= 12) as
    ``dtype`` (uint32, or uint16/uint8 when they fit), and how many values are non-finite or
    beyond [0, 1] by more than 1e-3 (their codes mean nothing)."""
    from gbuftools.kernels._scalar import unorm_codes as kernel

    if not 1 <= bits <= 12:
        raise ValueError(f"bits: the float32 code kernel handles 1-12 bits, found {bits}")
    n_codes = _N_CODES.get(dtype if isinstance(dtype, np.dtype) else np.dtype(dtype))
    if n_codes is None or 2**bits > n_codes:
        raise ValueError(f"dtype: {np.dtype(dtype)} cannot hold {bits}-bit codes")
    flat = _flat_f32("x", x)
    out = np.empty(flat.shape[0], dtype)
    bad = np.zeros(_thread_count(n_threads), np.int64)
    with _threads_ctx(bad.shape[0]):
        kernel(flat, np.float32(2**bits - 1), out, bad)
    return out.reshape(x.shape), int(bad.sum())


def step_starts(steps: NDArray[np.float32]) -> NDArray[np.uint8]:
    """For :func:`step_bytes`: per table of ``steps`` (rows, C, 2, 255), how many of its entries
    are <= the lowest value of each float32 bucket in [0, 1] (bit patterns that agree above bit 16)."""
    from gbuftools.kernels._overlay import BUCKET_SHIFT, ONE_BITS

    _check_array("steps", steps, np.float32, 4, "(rows, C, 2, 255)")
    lowest = (np.arange((ONE_BITS >> BUCKET_SHIFT) + 1, dtype=np.uint32) << BUCKET_SHIFT)
    tables = steps.view(np.uint32).reshape(-1, steps.shape[-1])
    counts = np.stack([np.searchsorted(t, lowest, side="right") for t in tables])
    return counts.astype(np.uint8).reshape((*steps.shape[:3], lowest.size))


def step_bytes(x: NDArray[np.float32], labels: NDArray[np.uint16], row_of: NDArray[np.int32],
               steps: NDArray[np.float32], knee: float, *, starts: NDArray[np.uint8] | None = None,
               n_threads: int | None = None) -> NDArray[np.uint8]:
    """Display bytes (..., C) of float components ``x`` (labels.shape + (C,), or (C,) for one
    colour under every pixel): each component v, clipped to [0, 1] with NaN as 0, becomes the
    count of entries <= v in ``steps[row_of[label], c, 0 if v <= knee else 1]``.

    ``steps`` (rows, C, 2, 255) holds sorted non-negative thresholds (or +inf): for a function
    that is non-decreasing on [0, knee] and on (knee, 1], entry m - 1 is the smallest v of its
    piece mapped to m or more (+inf when none is), and the count is then the function's byte,
    exactly. ``starts`` is :func:`step_starts` of ``steps``, which a caller keeps with them."""
    from gbuftools.kernels._overlay import step_bytes as kernel

    labels = _check_array("labels", labels, np.uint16, labels.ndim if isinstance(labels, np.ndarray) else 2,
                          "(H, W)")
    _check_array("row_of", row_of, np.int32, 1, "(65536,)")
    _check_shape("row_of", row_of, (65536,), "one row per uint16 label")
    _check_array("steps", steps, np.float32, 4, "(rows, C, 2, 255)")
    if steps.shape[2:] != (2, 255):
        raise ValueError(f"steps: expected shape (rows, C, 2, 255), found {steps.shape}")
    if np.any(np.signbit(steps)) or np.any(np.isnan(steps)) or np.any(steps[..., 1:] < steps[..., :-1]):
        raise ValueError("steps: expected sorted thresholds >= 0 (+inf allowed) in every table")
    if starts is None:
        starts = step_starts(steps)
    elif starts.dtype != np.uint8 or starts.shape[:3] != steps.shape[:3]:
        raise ValueError(f"starts: expected step_starts(steps), found {starts.dtype} {starts.shape}")
    components = steps.shape[1]
    if int(row_of.min()) < 0 or int(row_of.max()) >= steps.shape[0]:
        raise ValueError(f"row_of: expected rows in [0, {steps.shape[0] - 1}], found "
                         f"[{int(row_of.min())}, {int(row_of.max())}]")
    _check_array("x", x, np.float32, x.ndim if isinstance(x, np.ndarray) else 1, "(..., C)")
    if x.shape == (components,):
        flat, step = x.reshape(1, components), 0
    elif x.shape == (*labels.shape, components):
        flat, step = x.reshape(-1, components), 1
    else:
        raise ValueError(f"x: expected shape {(*labels.shape, components)} or ({components},), found {x.shape}")
    out = np.empty((labels.size, components), np.uint8)
    n_chunks = _thread_count(n_threads)
    with _threads_ctx(n_chunks):
        kernel(flat.view(np.uint32), step, labels.reshape(-1), row_of, steps.view(np.uint32), starts,
               np.float32(knee).view(np.uint32), out, n_chunks)
    return out.reshape((*labels.shape, components))


def reversed_z_depth(d: NDArray[np.float32], near: float, *,
                     n_threads: int | None = None) -> tuple[NDArray[np.float32], int]:
    """``(near / d, n_bad)`` in float32, inf where d == 0; ``n_bad`` counts device depths
    that are not finite or are negative."""
    from gbuftools.kernels._scalar import reversed_z

    flat = _flat_f32("d", d)
    out = np.empty(flat.shape[0], np.float32)
    bad = np.zeros(_thread_count(n_threads), np.int64)
    with _threads_ctx(bad.shape[0]):
        reversed_z(flat, np.float32(near), out, bad)
    return out.reshape(d.shape), int(bad.sum())


def masked_stats(x: NDArray[np.float32], valid: NDArray[np.bool_], *,
                 n_threads: int | None = None) -> tuple[int, float, float]:
    """``(NaN count, min, max)`` of a float32 array over the pixels where ``valid``;
    min/max skip NaN and are inf/-inf when no valid pixel holds a number."""
    from gbuftools.kernels._scalar import masked_stats as kernel

    flat = _flat_f32("x", x)
    if not isinstance(valid, np.ndarray) or valid.dtype != np.bool_ or valid.shape != x.shape:
        raise TypeError(f"valid: expected bool of shape {x.shape}, found "
                        f"{getattr(valid, 'dtype', None)} {getattr(valid, 'shape', None)}")
    parts = np.empty((_thread_count(n_threads), 3), np.float64)
    with _threads_ctx(parts.shape[0]):
        kernel(flat, np.ascontiguousarray(valid).reshape(-1), parts)
    return int(parts[:, 0].sum()), float(parts[:, 1].min()), float(parts[:, 2].max())


def vector_stats(x: NDArray[np.float32], valid: NDArray[np.bool_], *,
                 n_threads: int | None = None) -> tuple[int, float, float, int]:
    """``(pixels with a NaN component, min, max, pixels shorter than 0.5)`` of float32 vectors
    ``x`` (..., C) over the pixels where ``valid`` (...): min and max skip NaN components and
    are inf/-inf when no valid pixel holds a number; a length is summed as x*x + y*y + ... in
    float32, over the pixels without NaN."""
    from gbuftools.kernels._scalar import vector_stats as kernel

    if not isinstance(x, np.ndarray) or x.dtype != np.float32 or x.ndim < 2:
        raise TypeError(f"x: expected float32 (..., C), found {getattr(x, 'dtype', type(x).__name__)} "
                        f"with shape {getattr(x, 'shape', None)}")
    if not isinstance(valid, np.ndarray) or valid.dtype != np.bool_ or valid.shape != x.shape[:-1]:
        raise TypeError(f"valid: expected bool of shape {x.shape[:-1]}, found "
                        f"{getattr(valid, 'dtype', None)} {getattr(valid, 'shape', None)}")
    parts = np.empty((_thread_count(n_threads), 4), np.float64)
    with _threads_ctx(parts.shape[0]):
        kernel(np.ascontiguousarray(x).reshape(-1, x.shape[-1]), np.ascontiguousarray(valid).reshape(-1), parts)
    return int(parts[:, 0].sum()), float(parts[:, 1].min()), float(parts[:, 2].max()), int(parts[:, 3].sum())


def interval_keep(x: NDArray[np.float32], valid: NDArray[np.bool_], *, keep: tuple[float, float],
                  ok: tuple[float, float], n_threads: int | None = None) -> tuple[int, float, float]:
    """In place, ``valid &= keep[0] < x < keep[1]``; returns how many values anywhere lie
    outside ``[ok[0], ok[1]]`` (NaN included) and ``(min, max)`` of ``x`` over the pixels still
    valid (inf, -inf when none), from one pass. Bounds are taken as float32."""
    from gbuftools.kernels._scalar import interval_keep as kernel

    flat = _flat_f32("x", x)
    _check_mask(valid, x.shape)
    parts = np.empty((_thread_count(n_threads), 3), np.float64)
    bounds = (np.float32(keep[0]), np.float32(keep[1]), np.float32(ok[0]), np.float32(ok[1]))
    with _threads_ctx(parts.shape[0]):
        kernel(flat, *bounds, valid.reshape(-1), parts)
    return int(parts[:, 0].sum()), float(parts[:, 1].min()), float(parts[:, 2].max())


def _check_mask(valid: Any, shape: tuple[int, ...]) -> None:
    if not isinstance(valid, np.ndarray) or valid.dtype != np.bool_ or valid.shape != shape \
            or not valid.flags.c_contiguous or not valid.flags.writeable:
        raise TypeError(f"valid: expected writeable C-contiguous bool of shape {shape}, found "
                        f"{getattr(valid, 'dtype', None)} {getattr(valid, 'shape', None)}")


def boundary_offsets(tolerance: int) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """``(dy, dx)`` of every pixel offset with ``dy**2 + dx**2 <= tolerance**2``, nearest first."""
    r = np.arange(-tolerance, tolerance + 1)
    dy, dx = (a.ravel() for a in np.meshgrid(r, r, indexing="ij"))
    d2 = dy * dy + dx * dx
    keep = d2 <= tolerance * tolerance
    order = np.argsort(d2[keep], kind="stable")
    return (np.ascontiguousarray(dy[keep][order], np.int32), np.ascontiguousarray(dx[keep][order], np.int32))


def boundary_counts(pred: NDArray[np.uint16], class_ids: NDArray[np.uint16], truth: NDArray[np.int32],
                    tolerance: int, *, ignore: tuple[int, ...] = (), n_threads: int | None = None) -> NDArray[np.int64]:
    """Boundary pixels of each class in prediction and truth, and how many lie near the other's.

    A pixel is a boundary pixel of its class when one of its 4-neighbours inside the
    image holds another class. Pixels whose truth is ignored (-1, or a class index in
    ``ignore``) are cut out of both maps, as if beyond the image: they are never boundary
    pixels and never make a neighbour one. A predicted boundary pixel of class k is
    matched when a true boundary pixel of class k lies within ``tolerance`` pixels in
    Euclidean distance (``dy**2 + dx**2 <= tolerance**2``, the disk of DAVIS' boundary
    measure and of MATLAB's ``bfscore``), and symmetrically for true boundary pixels.
    Matches are not one-to-one.

    Parameters
    ----------
    pred : ndarray of uint16, shape (H, W), C-contiguous
        Predicted label ids (a label map), each one of ``class_ids``.
    class_ids : ndarray of uint16, shape (K,)
        Label id of each class index, distinct, ``class_ids[0] == 0``.
    truth : ndarray of int32 or int8, shape (H, W), C-contiguous
        Truth class indices 0..K-1, -1 = ignored. int8 is a quarter of the bytes to read, for
        up to 127 classes; the counts are the same.
    tolerance : int
        Matching distance in pixels, >= 0 (0: the same pixel).
    ignore : tuple of int
        Class indices whose truth pixels are ignored (``ignore_in_eval`` classes).
    n_threads : int or None
        Row chunks and threads; the result is the same for every value.

    Returns
    -------
    ndarray of int64, shape (K, 4)
        Per class index: matched predicted, predicted, matched true and true boundary pixels.
    """
    from gbuftools.kernels._boundary import boundary_flags, boundary_match

    pred = _check_array("pred", pred, np.uint16, 2, "(H, W)")
    if isinstance(truth, np.ndarray) and truth.dtype not in (np.int32, np.int8):
        raise TypeError(f"truth: expected dtype int32 or int8 class indices, found {truth.dtype.name}; "
                        "inputs are never cast silently")
    truth = _check_array("truth", truth, np.int8 if getattr(truth, "dtype", None) == np.int8 else np.int32, 2,
                         "(H, W)")
    _check_shape("truth", truth, pred.shape, "(H, W) of pred")
    n_classes = _check_classes(class_ids, np.zeros(0, np.int32))
    if np.unique(class_ids).shape[0] != n_classes:
        raise ValueError(f"class_ids: expected distinct label ids, found {class_ids.tolist()}")
    if isinstance(tolerance, (bool, np.bool_)) or not isinstance(tolerance, (int, np.integer)) or tolerance < 0:
        raise ValueError(f"tolerance: expected a whole number of pixels >= 0, found {tolerance!r}")
    bad = [i for i in ignore if not 1 <= i < n_classes]
    if bad:
        raise ValueError(f"ignore: expected class indices in 1..{n_classes - 1}, found {bad}")
    id_index = np.full(LUT_SIZE, -1, np.int32)
    id_index[class_ids] = np.arange(n_classes, dtype=np.int32)
    known = (id_index >= 0).astype(np.uint8)
    if ignore:
        # A copy only for rules with ignore_in_eval classes; the kernel then sees one ignored value.
        truth = np.where(np.isin(truth, ignore), truth.dtype.type(-1), truth)
    dy, dx = boundary_offsets(int(tolerance))
    # Padded to whole 8-byte words, which the match pass skips when all zero.
    flags = np.empty(-(-pred.size // 8) * 8, np.uint8)
    flags[pred.size:] = 0
    parts = np.zeros((_thread_count(n_threads), n_classes + 1, 4), np.int64)
    with _threads_ctx(parts.shape[0]):
        boundary_flags(_readonly(pred), _readonly(truth), _readonly(known), flags, parts)
        n_bad_ids, n_bad_truth = (int(v) for v in parts[:, n_classes, :2].sum(axis=0))
        if n_bad_ids or n_bad_truth:
            raise ValueError(
                f"pred, truth: expected label ids among class_ids {class_ids.tolist()} and truth indices in "
                f"-1..{n_classes - 1}, found {n_bad_ids} pixel(s) with another label id and {n_bad_truth} with "
                "another truth value")
        boundary_match(_readonly(pred), _readonly(truth), _readonly(flags), _readonly(class_ids),
                       _readonly(id_index), _readonly(dy), _readonly(dx), parts)
    return parts[:, :n_classes].sum(axis=0)
