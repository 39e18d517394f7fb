"""YOLO segmentation labels: one polygon per instance, holes and parts bridged into one ring, normalised."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from gbuftools._defaults import DEFAULT_POLYGON_TOLERANCE as DEFAULT_TOLERANCE
from gbuftools._typing import AnyArray, BoolArray
from gbuftools.export.formats import ExportContext, Format, FrameLabels, Record, write_text
from gbuftools.rules import RuleSet

# Douglas-Peucker tolerance of skimage.measure.approximate_polygon, in pixels: a
# simplified edge strays at most this far from the traced boundary, which itself
# runs half a pixel outside the instance's pixel centres.
# Simplifying a thin or tiny instance (a one-pixel line) can collapse it to a sliver
# whose edges run through pixel centres; such an instance is traced exactly instead.
MIN_SIMPLIFIED_IOU = 0.9
SHIFT = 0.01
DECIMALS = 6


def _rings(mask: BoolArray, tolerance: float) -> list[AnyArray]:
    """Closed boundary rings (outer boundaries and holes) of a mask, (row, col) in pixel-centre
    coordinates, each simplified and without its repeated last point."""
    from skimage.measure import approximate_polygon, find_contours

    # Pad so a mask touching the image border still gives closed rings; the level-0.5
    # iso-line runs midway between a pixel inside and its neighbour outside.
    padded = np.pad(mask.astype(np.float64), 1)
    rings = []
    for contour in find_contours(padded, 0.5, fully_connected="high"):
        ring = contour - 1.0
        if tolerance > 0:
            simple = approximate_polygon(ring, tolerance)
            # A speck (one or two pixels) can simplify to a line; keep it traced.
            ring = simple if len(simple) >= 4 else ring
        ring = ring[:-1] if len(ring) > 1 and np.array_equal(ring[0], ring[-1]) else ring
        if len(ring) >= 3:
            rings.append(ring)
    return rings


def _closest(a: AnyArray, b: AnyArray) -> tuple[int, int]:
    d = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return int(i), int(j)


def bridge(rings: Sequence[AnyArray]) -> AnyArray:
    """Join rings into one polygon by zero-width bridges, each walked there and back.

    YOLO-seg holds one polygon per instance, and ultralytics' own COCO converter
    (``ultralytics/data/converter.py``: ``merge_multi_segment``, "connect these
    coordinates with one thin line to merge all segments into one") joins an
    instance's several segments the same way: consecutive rings are linked at
    their closest points. Filled by edge parity (even-odd), as ``cv2.fillPoly``
    in ultralytics' ``polygon2mask`` and ``skimage.draw.polygon`` fill, a bridge
    crosses a scanline twice and adds nothing, so a hole ring stays a hole and a
    second part stays a part.
    """
    if not rings:
        return np.zeros((0, 2))
    # Ring k is entered at entry[k] and left for ring k+1 at exit[k].
    entry = [0] * len(rings)
    exits = [0] * len(rings)
    for k in range(len(rings) - 1):
        exits[k], entry[k + 1] = _closest(rings[k], rings[k + 1])
    path = np.roll(rings[-1], -entry[-1], axis=0)
    path = np.concatenate([path, path[:1]])
    for k in range(len(rings) - 2, -1, -1):
        ring = np.roll(rings[k], -entry[k], axis=0)
        at = (exits[k] - entry[k]) % len(ring)
        closed = np.concatenate([ring, ring[:1]])
        path = np.concatenate([closed[:at + 1], path, closed[at:]])
    return path[:-1]


def polygon(mask: BoolArray, tolerance: float = DEFAULT_TOLERANCE) -> AnyArray:
    """One polygon (N, 2) of (x, y) image coordinates for a mask, holes and parts bridged.

    Rings are simplified at ``tolerance`` pixels, unless the simplified polygon
    would cover the mask with an IoU below ``MIN_SIMPLIFIED_IOU``; then they are
    traced exactly (which fills back to the mask pixel for pixel). Image
    coordinates put pixel (row r, col c) at [c, c+1] x [r, r+1], so the image
    spans [0, W] x [0, H], which normalises to YOLO's [0, 1].
    """
    ring = bridge(_rings(mask, tolerance))
    if tolerance > 0 and _coverage(ring, mask) < MIN_SIMPLIFIED_IOU:
        ring = bridge(_rings(mask, 0.0))
    return np.stack([ring[:, 1] + 0.5, ring[:, 0] + 0.5], axis=1) if len(ring) else ring


def _coverage(ring: AnyArray, mask: BoolArray) -> float:
    """The lowest IoU with the mask of a (row, col) polygon filled at pixel centres by edge
    parity, over shifts of +-``SHIFT`` px. Simplification can leave an edge exactly through
    a pixel centre, which one reader (or the file's rounding) counts in and another out; a
    shifted fill counts it out, so such a polygon fails and the exact trace is used."""
    from skimage.draw import polygon as fill

    worst = 1.0
    for dr, dc in ((SHIFT, SHIFT), (SHIFT, -SHIFT), (-SHIFT, SHIFT), (-SHIFT, -SHIFT)):
        drawn = np.zeros(mask.shape, bool)
        if len(ring) >= 3:
            rr, cc = fill(ring[:, 0] + dr, ring[:, 1] + dc, mask.shape)
            drawn[rr, cc] = True
        union = int((drawn | mask).sum())
        worst = min(worst, int((drawn & mask).sum()) / union if union else 1.0)
    return worst


def label_lines(instances: Sequence[tuple[int, BoolArray]], size: tuple[int, int],
                tolerance: float = DEFAULT_TOLERANCE) -> str:
    """The text of a YOLO-seg label file: ``class_index x1 y1 x2 y2 ...`` per instance.

    ``instances`` are (0-based class index, mask) pairs; coordinates are divided by
    the image width and height (Ultralytics' segment format: "normalized polygon
    coordinates ... values are in [0, 1] relative to image width and height",
    docs.ultralytics.com/datasets/segment) and written with six decimals.
    """
    h, w = size
    lines = []
    for index, mask in instances:
        poly = polygon(mask, tolerance)
        if len(poly) < 3:
            continue
        xy = np.clip(poly / np.array([w, h], np.float64), 0.0, 1.0)
        lines.append(" ".join([str(index), *(f"{v:.{DECIMALS}f}" for v in xy.reshape(-1))]))
    return "".join(line + "\n" for line in lines)


def data_yaml(rules: RuleSet) -> str:
    """``data.yaml`` for ultralytics: images under ``images/``, names by 0-based class index.

    ``path`` is left out so ultralytics takes the yaml file's folder as the dataset
    root (``check_det_dataset``: ``data.get("path") or Path(data["yaml_file"]).parent``);
    it finds each image's labels by replacing ``images`` with ``labels`` in its path.
    """
    names = "".join(f"  {i}: {_yaml_str(c.name)}\n" for i, c in enumerate(rules.classes))
    return ("# Written by gbuf export; class index = position of the class in the rules file.\n"
            "train: images\nval: images\n"
            f"nc: {len(rules.classes)}\nnames:\n{names}")


def _yaml_str(text: str) -> str:
    # A JSON string is a valid YAML double-quoted scalar, whatever the class name holds.
    import json

    return json.dumps(text)


class YoloFormat(Format):
    name = "yolo-seg"
    doc = ("labels/<frame>.txt (one line per instance: class index, then the polygon normalised to [0, 1]) "
           "and data.yaml (names by class index), beside images/ as ultralytics expects")
    aggregates = ("data.yaml",)

    def frame_files(self, frame_id: str) -> list[str]:
        return [f"labels/{frame_id}.txt"]

    def write_frame(self, staging: Path, frame: FrameLabels, ctx: ExportContext) -> Record | None:
        index = {c.id: i for i, c in enumerate(ctx.rules.classes)}
        text = label_lines([(index[inst.class_id], inst.mask) for inst in frame.instances], frame.size,
                           ctx.tolerance)
        write_text(staging / "labels" / f"{frame.frame_id}.txt", text)
        return None

    def write_aggregates(self, staging: Path, frames: Sequence[tuple[FrameLabels | None, str, int, Record | None]],
                         ctx: ExportContext) -> None:
        write_text(staging / "data.yaml", data_yaml(ctx.rules))
