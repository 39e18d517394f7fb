"""Snapping bounds to the values a channel can hold, and the shortest decimal that selects the same ones.

The classify kernel compares float32 values with float32 bounds, so two bounds select
the same pixels exactly when they fall between the same pair of neighbouring values
in float32. Every function here reasons in float32 for that reason.
"""

from __future__ import annotations

import math
from decimal import Decimal

import numpy as np

from gbuftools._typing import AnyArray

_F32 = np.float32
# Exponents tried for the shortest decimal: 10^6 down to 10^-12 covers depth in
# centimetres as well as half-float codes near zero.
_DIGITS = range(-6, 13)


def as_grid(values: AnyArray) -> AnyArray:
    """Sorted distinct float32 values, the form every function here takes."""
    return np.unique(np.asarray(values, dtype=np.float64).astype(_F32))


def snap_lo(grid: AnyArray, t: float, *, strict: bool) -> int | None:
    """Index of the smallest grid value above ``t`` (``> t`` when ``strict``, else ``>= t``), or None."""
    # In float64: a tree threshold halfway between two float32 values must not round onto one.
    i = int(np.searchsorted(grid.astype(np.float64), float(t), side="right" if strict else "left"))
    return i if i < grid.size else None


def snap_hi(grid: AnyArray, t: float) -> int | None:
    """Index of the largest grid value ``<= t``, or None when every value is above it."""
    i = int(np.searchsorted(grid.astype(np.float64), float(t), side="right")) - 1
    return i if i >= 0 else None


def _accepts(d: float, lo: float, lo_open: bool, hi: float, hi_open: bool) -> bool:
    v = _F32(d)
    above = v > _F32(lo) if lo_open else v >= _F32(lo)
    below = v < _F32(hi) if hi_open else v <= _F32(hi)
    return bool(above and below)


def shortest_decimal(lo: float, hi: float, *, lo_open: bool, hi_open: bool, near: float) -> float:
    """The decimal with fewest significant digits whose float32 lies in the interval; ties go to ``near``.

    ``lo``/``hi`` may be infinite (an open end). ``near`` must itself lie in the
    interval, so an answer always exists.
    """
    if not _accepts(near, lo, lo_open, hi, hi_open):
        raise ValueError(f"{near!r} is not inside the interval ({lo}, {hi})")
    for p in _DIGITS:
        scale = Decimal(10) ** p
        centre = Decimal(repr(float(near))) * scale
        # Only the multiples of 10^-p next to `near` can be nearest; wider ones are
        # reached with fewer digits first.
        best = None
        for k in range(math.floor(centre) - 1, math.ceil(centre) + 2):
            d = float(Decimal(k) / scale)
            if _accepts(d, lo, lo_open, hi, hi_open) and (best is None or abs(d - near) < abs(best - near)):
                best = d
        if best is not None:
            return best
    return float(near)


def round_lo(grid: AnyArray, i: int) -> float:
    """A short decimal lower bound selecting exactly the grid values from index ``i`` up."""
    below = float(grid[i - 1]) if i > 0 else -math.inf
    return shortest_decimal(below, float(grid[i]), lo_open=True, hi_open=False, near=float(grid[i]))


def round_hi(grid: AnyArray, i: int, *, top: float | None = None) -> float:
    """A short decimal upper bound selecting exactly the grid values up to index ``i``.

    At the last grid value the answer may go up to ``top`` (the channel's range
    end), so it reads ``1.0``; without ``top`` it is that value itself.
    """
    last = float(grid[i])
    above = float(grid[i + 1]) if i + 1 < grid.size else max(last if top is None else top, last)
    return shortest_decimal(float(grid[i]), above, lo_open=False, hi_open=i + 1 < grid.size,
                            near=float(grid[i]))


def selected(grid: AnyArray, lo: float, hi: float) -> AnyArray:
    """Mask of the grid values a closed interval [lo, hi] selects, compared as the kernel does."""
    return (grid >= _F32(lo)) & (grid <= _F32(hi))
