"""User-facing defaults and names that the CLI shows in its help, kept free of heavy imports."""

from __future__ import annotations

# The boundary F-score's match distance in pixels (DAVIS' and bfscore's measure; metrics.py).
DEFAULT_BOUNDARY_TOLERANCE = 2
# Contact sheets (export/preview.py): tile width in pixels and frames per sheet.
DEFAULT_TILE_WIDTH = 320
DEFAULT_PER_SHEET = 8
# YOLO polygon simplification, in pixels (export/yolo.py).
DEFAULT_POLYGON_TOLERANCE = 0.5
# Dataset formats `gbuf export` writes (export/formats.py).
FORMAT_NAMES = ("ids", "voc", "cityscapes", "coco", "coco-panoptic", "yolo-seg")
# Id channels that split a class's pixels into instances (export/instances.py), and the modes.
ID_CHANNELS = ("object_id", "stencil")
INSTANCE_MODES = ("auto", *ID_CHANNELS, "components")
