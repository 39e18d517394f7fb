"""Boxes from sampled pixels: decision-tree leaves per class, snapped, merged and chosen greedily.

A box lives in *index space* while it is fitted: per channel a pair of indices into
that channel's grid of values (the stored codes' values when the profile has a code
table, else the training samples' distinct values), ``None`` for an open side. Index
space makes snapping, merging and the "can never match" test exact; the bounds are
turned into short decimals only at the end (:func:`decimal_bounds`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from gbuftools._typing import AnyArray
from gbuftools.channels import split_component
from gbuftools.fit.snap import as_grid, round_hi, round_lo, snap_hi, snap_lo

IBox = tuple[tuple[int | None, int | None], ...]
Bounds = tuple[tuple[str, float, float], ...]


@dataclass(frozen=True, slots=True)
class Grid:
    """The values one channel reference can take: ``exact`` when they are every stored code's value."""

    ref: str
    values: AnyArray
    exact: bool
    _rounded: dict[tuple[str, int], float] = field(default_factory=dict, compare=False, repr=False)

    @property
    def range(self) -> tuple[float, float]:
        channel, _ = split_component(self.ref)
        return channel.lo, channel.hi

    def round(self, side: str, i: int) -> float:
        """The short decimal bound at index ``i`` (memoised: the search asks for the same ones often)."""
        key = (side, i)
        if key not in self._rounded:
            if side == "lo":
                self._rounded[key] = round_lo(self.values, i)
            else:
                self._rounded[key] = round_hi(self.values, i, top=self.range[1] if self.exact else None)
        return self._rounded[key]


def make_grid(ref: str, table: AnyArray | None, samples: AnyArray) -> Grid:
    """The code-table grid when there is one, else the distinct training sample values."""
    if table is not None and table.size:
        return Grid(ref, as_grid(table), True)
    return Grid(ref, as_grid(samples), False)


@dataclass(frozen=True, slots=True)
class ClassFit:
    """The boxes chosen for one class and what the search saw on the training samples."""

    boxes: tuple[IBox, ...]
    leaves: int
    candidates: int
    never_match: int
    train_precision: float
    train_recall: float


def _open(grid: Grid, lo: int | None, hi: int | None) -> tuple[int | None, int | None]:
    """On an exact grid a bound at the first (last) value bounds nothing: make the side open."""
    if grid.exact:
        if lo == 0:
            lo = None
        if hi is not None and hi == grid.values.size - 1:
            hi = None
    return lo, hi


def snap_box(t_lo: AnyArray, t_hi: AnyArray, grids: Sequence[Grid], *, strict_lo: bool = True) -> IBox | None:
    """Snap a tree region ``t_lo < x <= t_hi`` (``t_lo <= x`` unless ``strict_lo``) to grid indices.

    Returns None when some channel holds no grid value inside: the box can never match.
    """
    out = []
    for c, grid in enumerate(grids):
        lo = None if t_lo[c] == -np.inf else snap_lo(grid.values, float(t_lo[c]), strict=strict_lo)
        hi = None if t_hi[c] == np.inf else snap_hi(grid.values, float(t_hi[c]))
        if (t_lo[c] != -np.inf and lo is None) or (t_hi[c] != np.inf and hi is None):
            return None
        if lo is not None and hi is not None and lo > hi:
            return None
        out.append(_open(grid, lo, hi))
    return tuple(out)


def decimal_bounds(box: IBox, grids: Sequence[Grid]) -> Bounds:
    """Short decimal bounds selecting exactly the box's grid values; open sides become the
    channel's range (exact grids) or ±inf, and a channel open on both sides is left out."""
    out = []
    for (lo, hi), grid in zip(box, grids, strict=True):
        if lo is None and hi is None:
            continue
        rlo, rhi = grid.range
        lo_v = grid.round("lo", lo) if lo is not None else (rlo if grid.exact else -math.inf)
        hi_v = grid.round("hi", hi) if hi is not None else (rhi if grid.exact else math.inf)
        out.append((grid.ref, lo_v, hi_v))
    return tuple(out)


def inside(values: AnyArray, bounds: Bounds, refs: Sequence[str]) -> AnyArray:
    """Which sample rows a box contains, compared in float32 as the classify kernel compares."""
    mask = np.ones(values.shape[0], bool)
    for ref, lo, hi in bounds:
        col = values[:, refs.index(ref)]
        mask &= (col >= np.float32(lo)) & (col <= np.float32(hi))
    return mask


def _leaf_regions(tree: object, n_features: int) -> list[tuple[AnyArray, AnyArray]]:
    """Each leaf of a fitted sklearn tree as (t_lo, t_hi): the region ``t_lo < x <= t_hi``."""
    t = tree.tree_  # type: ignore[attr-defined]
    regions = []
    stack = [(0, np.full(n_features, -np.inf), np.full(n_features, np.inf))]
    while stack:
        node, lo, hi = stack.pop()
        left, right = t.children_left[node], t.children_right[node]
        if left == right:
            regions.append((lo, hi))
            continue
        f, thr = t.feature[node], t.threshold[node]
        lhi = hi.copy()
        lhi[f] = min(hi[f], thr)
        rlo = lo.copy()
        rlo[f] = max(lo[f], thr)
        stack.append((right, rlo, hi))
        stack.append((left, lo, lhi))
    return regions


def merge_boxes(boxes: list[IBox]) -> list[IBox]:
    """Merge pairs of boxes equal on every channel but one, where their intervals touch:
    the union is then itself a box, and selects exactly the pixels of the two."""
    boxes = list(dict.fromkeys(boxes))
    merged = True
    while merged:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                diff = [c for c in range(len(a)) if a[c] != b[c]]
                if len(diff) != 1:
                    continue
                c = diff[0]
                (alo, ahi), (blo, bhi) = a[c], b[c]
                lo_a = -1 if alo is None else alo
                lo_b = -1 if blo is None else blo
                hi_a = math.inf if ahi is None else ahi
                hi_b = math.inf if bhi is None else bhi
                if max(lo_a, lo_b) > min(hi_a, hi_b) + 1:
                    continue
                lo = None if alo is None or blo is None else min(alo, blo)
                hi = None if ahi is None or bhi is None else max(ahi, bhi)
                new = (*a[:c], (lo, hi), *a[c + 1:])
                boxes = [x for k, x in enumerate(boxes) if k not in (i, j)] + [new]
                merged = True
                break
            if merged:
                break
    return boxes


def fit_class(values: AnyArray, pos: AnyArray, weight: AnyArray, grids: Sequence[Grid], *, max_boxes: int,
              min_precision: float, max_leaves: int, min_leaf: int, seed: int,
              min_gain: float = 0.01) -> ClassFit:
    """One-vs-rest boxes for a class over the samples not already claimed by earlier classes.

    A decision tree (class-balanced weights, so a rare class still gets split out)
    proposes leaves; each is snapped to the grids, and leaves whose precision on the
    samples, weighted by the pixels each sample stands for, reaches ``min_precision``
    are merged where possible and then chosen greedily by the true positives they add,
    as long as the union keeps the precision, up to ``max_boxes``; a box adding less
    than ``min_gain`` of the class's pixels is not taken.
    """
    from sklearn.tree import DecisionTreeClassifier

    refs = [g.ref for g in grids]
    wp, wn = float(weight[pos].sum()), float(weight[~pos].sum())
    if wp == 0:
        return ClassFit((), 0, 0, 0, math.nan, math.nan)
    if wn == 0:
        regions = [(np.full(len(grids), -np.inf), np.full(len(grids), np.inf))]
    else:
        tree = DecisionTreeClassifier(max_leaf_nodes=max_leaves, min_samples_leaf=min_leaf, random_state=seed)
        tree.fit(values, pos, sample_weight=np.where(pos, weight / wp, weight / wn))
        regions = _leaf_regions(tree, len(grids))
    snapped = [snap_box(lo, hi, grids) for lo, hi in regions]
    never = sum(b is None for b in snapped)
    good = []
    for box in snapped:
        if box is None:
            continue
        m = inside(values, decimal_bounds(box, grids), refs)
        tp, pred = float(weight[m & pos].sum()), float(weight[m].sum())
        if tp > 0 and tp < min_precision * pred and tp >= min_gain * wp:
            trimmed = trim_box(box, values[m], pos[m], weight[m], grids, min_precision=min_precision,
                               min_tp=min_gain * wp)
            if trimmed is None:
                continue
            box, tp, pred = trimmed
        if tp > 0 and tp >= min_precision * pred:
            good.append(box)
    cands = merge_boxes(good)
    masks = [inside(values, decimal_bounds(b, grids), refs) for b in cands]
    chosen: list[IBox] = []
    union = np.zeros(values.shape[0], bool)
    # A box that adds less than this share of the class's pixels is clutter a person
    # would delete, and likely fits noise of the training frames.
    floor = min_gain * wp
    while len(chosen) < max_boxes and masks:
        best, best_gain = -1, floor
        for i, m in enumerate(masks):
            new = m & ~union
            gain = float(weight[new & pos].sum())
            after = union | m
            if gain > best_gain and float(weight[after & pos].sum()) >= min_precision * float(weight[after].sum()):
                best, best_gain = i, gain
        if best < 0:
            break
        chosen.append(cands[best])
        union |= masks.pop(best)
        cands.pop(best)
    tp, pred = float(weight[union & pos].sum()), float(weight[union].sum())
    return ClassFit(tuple(chosen), len(regions), len(good), never,
                    tp / pred if pred else math.nan, tp / wp)


def trim_box(box: IBox, values: AnyArray, pos: AnyArray, weight: AnyArray, grids: Sequence[Grid], *,
             min_precision: float, min_tp: float, steps: int = 12) -> tuple[IBox, float, float] | None:
    """Split off the precise part of an impure box by moving its bounds inward.

    ``values``/``pos``/``weight`` are the samples inside the box. Each step takes
    the bound move (to a quantile of the positives' values) that removes the most
    false-positive weight per true-positive weight lost, until the box reaches
    ``min_precision``; None when it cannot without falling below ``min_tp``.
    Returns the box with its true-positive and predicted weight.
    """
    refs = [g.ref for g in grids]
    levels = np.linspace(0.0, 0.5, 11)[1:]
    tp, pred = float(weight[pos].sum()), float(weight.sum())
    for _ in range(steps):
        if tp >= min_precision * pred:
            return box, tp, pred
        best = None
        for c, grid in enumerate(grids):
            pv = values[pos, c]
            if pv.size == 0:
                return None
            for side in ("lo", "hi"):
                qs = np.quantile(pv, levels if side == "lo" else 1.0 - levels)
                for q in np.unique(qs):
                    lo, hi = box[c]
                    if side == "lo":
                        new_lo = snap_lo(grid.values, float(q), strict=False)
                        if new_lo is None or (lo is not None and new_lo <= lo):
                            continue
                        cand = (new_lo, hi)
                    else:
                        new_hi = snap_hi(grid.values, float(q))
                        if new_hi is None or (hi is not None and new_hi >= hi):
                            continue
                        cand = (lo, new_hi)
                    if cand[0] is not None and cand[1] is not None and cand[0] > cand[1]:
                        continue
                    nb = (*box[:c], _open(grid, *cand), *box[c + 1:])
                    m = inside(values, decimal_bounds(nb, grids), refs)
                    ntp, npred = float(weight[m & pos].sum()), float(weight[m].sum())
                    if ntp < min_tp:
                        continue
                    score = ((pred - tp) - (npred - ntp)) / (tp - ntp + 1e-9 * tp)
                    if best is None or score > best[0]:
                        best = (score, nb, m)
        if best is None:
            return None
        _, box, m = best
        values, pos, weight = values[m], pos[m], weight[m]
        tp, pred = float(weight[pos].sum()), float(weight.sum())
    return (box, tp, pred) if tp >= min_precision * pred else None


def best_single_box(values: AnyArray, pos: AnyArray, weight: AnyArray, grids: Sequence[Grid], *,
                    passes: int = 3) -> IBox | None:
    """The one box maximising weighted IoU on the samples, by coordinate search over bounds.

    Starts from the positives' bounding box between their 0.5 and 99.5 percentiles
    and moves one bound at a time to the best of 101 quantiles of the positives'
    values (or opens it). This is the baseline a union of boxes must beat.
    """
    if not pos.any():
        return None
    n_c = values.shape[1]
    total_pos = float(weight[pos].sum())
    cands = [np.unique(np.quantile(values[pos, c], np.linspace(0, 1, 101))).astype(np.float32)
             for c in range(n_c)]
    lo = np.array([np.quantile(values[pos, c], 0.005) for c in range(n_c)], np.float32)
    hi = np.array([np.quantile(values[pos, c], 0.995) for c in range(n_c)], np.float32)

    def others(skip: int) -> AnyArray:
        m = np.ones(values.shape[0], bool)
        for c in range(n_c):
            if c != skip:
                m &= (values[:, c] >= lo[c]) & (values[:, c] <= hi[c])
        return m

    for _ in range(passes):
        for c in range(n_c):
            m = others(c)
            v = values[m, c]
            order = np.argsort(v, kind="stable")
            vs = v[order]
            wpos = np.concatenate([[0.0], np.cumsum(np.where(pos[m], weight[m], 0.0)[order])])
            wall = np.concatenate([[0.0], np.cumsum(weight[m][order])])
            for side in ("lo", "hi"):
                opts = np.concatenate([[-np.inf if side == "lo" else np.inf], cands[c]]).astype(np.float32)
                los = opts if side == "lo" else np.full(opts.size, lo[c], np.float32)
                his = opts if side == "hi" else np.full(opts.size, hi[c], np.float32)
                a = np.searchsorted(vs, los, side="left")
                b = np.searchsorted(vs, his, side="right")
                tp = np.where(b > a, wpos[b] - wpos[np.minimum(a, b)], 0.0)
                pred = np.where(b > a, wall[b] - wall[np.minimum(a, b)], 0.0)
                iou = tp / (total_pos + pred - tp)
                k = int(np.argmax(iou))
                if side == "lo":
                    lo[c] = opts[k]
                else:
                    hi[c] = opts[k]
    return snap_box(lo.astype(np.float64), hi.astype(np.float64), grids, strict_lo=False)
