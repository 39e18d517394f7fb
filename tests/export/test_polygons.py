"""yolo-seg polygons: holes and several parts bridged into one ring, filled back by edge parity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gbuftools.export.yolo import DEFAULT_TOLERANCE, label_lines, polygon
from tests.export.readers import iou, rasterise, read_yolo

# A shape with a hole and a second, separate part, simplified at the default 0.5 px,
# must fill back with IoU >= 0.98; traced exactly (tolerance 0) it fills back exactly.
SHAPE_IOU = 0.98


def ring_with_hole_and_second_part(h: int = 60, w: int = 80) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    mask = (yy - 25) ** 2 + (xx - 25) ** 2 < 18 ** 2
    mask &= ~((yy - 25) ** 2 + (xx - 25) ** 2 < 8 ** 2)
    mask[40:58, 55:79] = True
    return mask


def fill_back(mask: np.ndarray, tolerance: float) -> np.ndarray:
    h, w = mask.shape
    return rasterise(polygon(mask, tolerance) / np.array([w, h]), mask.shape)


def test_hole_and_two_parts_round_trip_through_the_label_file(tmp_path: Path) -> None:
    mask = ring_with_hole_and_second_part()
    path = tmp_path / "f.txt"
    path.write_text(label_lines([(3, mask)], mask.shape))
    ((index, coords, got),) = read_yolo(path, mask.shape)
    assert index == 3
    assert not got[25, 25], "the hole must stay a hole"
    assert got[49, 66] and got[25, 10], "both parts must be filled"
    assert iou(got, mask) >= SHAPE_IOU
    assert len(coords) < int(mask.sum()) / 10, "simplified, not a pixel outline"


def test_exact_trace_fills_back_pixel_for_pixel() -> None:
    mask = ring_with_hole_and_second_part()
    np.testing.assert_array_equal(fill_back(mask, 0.0), mask)


def test_default_tolerance_is_half_a_pixel() -> None:
    assert DEFAULT_TOLERANCE == 0.5


@given(arrays(np.bool_, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_any_mask_traced_exactly_fills_back(mask: np.ndarray) -> None:
    np.testing.assert_array_equal(fill_back(mask, 0.0), mask)


def on_boundary(mask: np.ndarray) -> np.ndarray:
    """Pixels with an 8-neighbour of the other value (outside the image counts as background)."""
    padded = np.pad(mask, 1, constant_values=False)
    h, w = mask.shape
    out = np.zeros_like(mask)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out |= padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] != mask
    return out


@given(arrays(np.bool_, st.tuples(st.integers(1, 8), st.integers(1, 8))), st.integers(1, 4))
def test_simplified_polygons_change_only_boundary_pixels(cells: np.ndarray, scale: int) -> None:
    # Simplifying at 0.5 px may move an edge by one pixel, never more. (No IoU bound holds for
    # any mask: a 2-pixel-wide sliver of 19 pixels that loses two is at 0.89.) Cells blown up
    # to blocks give shapes with interiors, where a larger move would show.
    mask = np.kron(cells, np.ones((scale, scale), bool))
    changed = fill_back(mask, DEFAULT_TOLERANCE) != mask
    assert not (changed & ~on_boundary(mask)).any()
