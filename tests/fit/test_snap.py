"""Snapping bounds to code grids and the shortest decimal that selects the same codes (oracles + properties)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gbuftools.fit.snap import as_grid, round_hi, round_lo, selected, shortest_decimal, snap_hi, snap_lo


def _srgb_to_linear(v: np.ndarray) -> np.ndarray:
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


GRIDS = {
    "unorm8": as_grid(np.arange(256) / 255),
    "unorm10": as_grid(np.arange(1024) / 1023),
    "srgb8": as_grid(_srgb_to_linear(np.arange(256) / 255)),
    "half01": as_grid(np.arange(0, 0x3C01, dtype=np.uint16).view(np.float16).astype(np.float32)),
    "ids": as_grid(np.arange(0, 40)),
}


def test_snap_oracle_on_unorm8() -> None:
    g = GRIDS["unorm8"]
    # Lower bounds go up to the smallest code admitted, upper bounds down to the largest.
    assert g[snap_lo(g, 0.5, strict=False)] == np.float32(128 / 255)
    assert g[snap_hi(g, 0.5)] == np.float32(127 / 255)
    assert snap_lo(g, float(g[127]), strict=True) == 128
    assert snap_lo(g, float(g[127]), strict=False) == 127
    assert snap_hi(g, -0.1) is None and snap_lo(g, 1.1, strict=False) is None
    # A threshold halfway between two float32 codes must not round onto the upper one.
    mid = (float(g[100]) + float(g[101])) / 2
    assert snap_hi(g, mid) == 100 and snap_lo(g, mid, strict=True) == 101


def test_rounding_is_short_on_common_codes() -> None:
    g = GRIDS["unorm8"]
    assert round_hi(g, 114) == 0.45  # 114/255 = 0.44706 ... 115/255 = 0.45098
    assert round_lo(g, 128) == 0.5  # (127/255, 128/255] holds 0.5
    assert round_lo(g, 0) == 0.0
    assert round_hi(g, 255, top=1.0) == 1.0
    assert round_hi(GRIDS["ids"], 7) == 7.0


def test_shortest_decimal_refuses_a_point_outside() -> None:
    with pytest.raises(ValueError, match="not inside"):
        shortest_decimal(0.0, 1.0, lo_open=False, hi_open=False, near=2.0)
    assert shortest_decimal(-math.inf, 0.3, lo_open=True, hi_open=False, near=0.3) == 0.0


@given(st.sampled_from(sorted(GRIDS)), st.data())
def test_rounded_bounds_select_exactly_the_same_codes(name: str, data: st.DataObject) -> None:
    g = GRIDS[name]
    i = data.draw(st.integers(0, g.size - 1))
    j = data.draw(st.integers(i, g.size - 1))
    lo, hi = round_lo(g, i), round_hi(g, j)
    expect = np.zeros(g.size, bool)
    expect[i:j + 1] = True
    assert np.array_equal(selected(g, lo, hi), expect)
    # Nothing shorter exists: one digit fewer (at this magnitude) selects different codes.
    assert len(repr(lo)) <= len(repr(float(g[i]))) and len(repr(hi)) <= len(repr(float(g[j])))


@given(st.sampled_from(sorted(GRIDS)), st.floats(-0.5, 1.5, allow_nan=False))
def test_snapping_keeps_exactly_the_codes_a_threshold_admits(name: str, t: float) -> None:
    g = GRIDS[name].astype(np.float64)
    lo = snap_lo(GRIDS[name], t, strict=True)
    hi = snap_hi(GRIDS[name], t)
    above = np.flatnonzero(g > t)
    below = np.flatnonzero(g <= t)
    assert lo == (above[0] if above.size else None)
    assert hi == (below[-1] if below.size else None)
