"""The ``coco`` (instances, RLE masks by pycocotools) and ``coco-panoptic`` (PNG + JSON) formats."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools._typing import AnyArray, BoolArray
from gbuftools._version import __version__
from gbuftools.errors import OutputError
from gbuftools.export.formats import ExportContext, Format, FrameLabels, Record, write_json
from gbuftools.io import write_image

INSTANCES_JSON = "coco/instances.json"
PANOPTIC_JSON = "coco/panoptic.json"
# panopticapi: "per-pixel segment ids are stored as a single PNG ... in a folder with
# the same name as the JSON"; a pixel's id is R + 256 * G + 256^2 * B, 0 = void.
PANOPTIC_DIR = "coco/panoptic"


def encode_rle(mask: BoolArray) -> dict[str, Any]:
    """COCO compressed RLE of a mask, JSON-ready.

    pycocotools reads the mask column-major, so it must be a Fortran-ordered
    uint8 array (pycocotools/mask.py: "masks - [hxwxn] Binary mask(s) (must have
    type np.ndarray(dtype=uint8) in column-major order)"); its ``counts`` are bytes, which
    ``json`` cannot write, so they are decoded to ASCII text, the form
    ``pycocotools.mask.decode`` and ``COCO.annToRLE`` accept back.
    """
    from pycocotools import mask as cmask

    rle = cmask.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


def rle_area_bbox(rle: dict[str, Any]) -> tuple[int, list[float]]:
    """Area and [x, y, width, height] bounding box of an RLE, computed by pycocotools."""
    from pycocotools import mask as cmask

    coded = {"size": rle["size"], "counts": rle["counts"].encode("ascii")}
    return int(cmask.area(coded)), [float(v) for v in cmask.toBbox(coded)]


def _categories(ctx: ExportContext, *, panoptic: bool) -> list[dict[str, Any]]:
    out = []
    for c in ctx.rules.classes:
        thing = c.id in ctx.things
        if not panoptic and not thing:
            continue
        entry: dict[str, Any] = {"id": c.id, "name": c.name, "supercategory": c.name}
        if panoptic:
            entry["isthing"] = 1 if thing else 0
            entry["color"] = list(c.color)
        out.append(entry)
    return out


def _info(ctx: ExportContext) -> dict[str, Any]:
    return {"description": f"gbuf export of rules {ctx.rules.id}", "version": __version__,
            "contributor": "gbuftools"}


def _image_entry(index: int, record: Record) -> dict[str, Any]:
    return {"id": index, "file_name": record["file_name"], "width": record["width"], "height": record["height"]}


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise OutputError(f"{path}: cannot read the existing export's file: {err}") from err


class CocoFormat(Format):
    name = "coco"
    doc = (f"{INSTANCES_JSON}: COCO instances (images, annotations with RLE masks from pycocotools, "
           "categories); image file names are relative to the export folder")
    aggregates = (INSTANCES_JSON,)
    records = True

    def frame_files(self, frame_id: str) -> list[str]:
        return []

    def write_frame(self, staging: Path, frame: FrameLabels, ctx: ExportContext) -> Record | None:
        h, w = frame.size
        annotations = []
        for inst in frame.instances:
            rle = encode_rle(inst.mask)
            area, bbox = rle_area_bbox(rle)
            # iscrowd 0: every annotation is one object, not a crowd region. COCO gives
            # crowd regions RLE and single objects polygons, but pycocotools (annToRLE,
            # COCOeval) and detectron2 read an RLE segmentation with iscrowd 0 as well,
            # and RLE keeps the mask exact where a polygon would approximate it.
            annotations.append({"category_id": inst.class_id, "segmentation": rle, "area": area,
                                "bbox": bbox, "iscrowd": 0})
        return {"file_name": frame.image, "width": w, "height": h, "annotations": annotations}

    def write_aggregates(self, staging: Path, frames: Sequence[tuple[FrameLabels | None, str, int, Record | None]],
                         ctx: ExportContext) -> None:
        images, annotations = [], []
        for _, _, index, record in frames:
            assert record is not None
            images.append(_image_entry(index, record))
            for ann in record["annotations"]:
                annotations.append({"id": len(annotations) + 1, "image_id": index, **ann})
        write_json(staging / INSTANCES_JSON, {"info": _info(ctx), "licenses": [], "images": images,
                                              "annotations": annotations,
                                              "categories": _categories(ctx, panoptic=False)})

    def read_records(self, out: Path) -> dict[str, Record]:
        doc = _read_json(out / INSTANCES_JSON)
        by_image: dict[int, list[dict[str, Any]]] = {}
        for ann in doc["annotations"]:
            by_image.setdefault(ann["image_id"], []).append(
                {k: v for k, v in ann.items() if k not in ("id", "image_id")})
        return {Path(img["file_name"]).stem: {"file_name": img["file_name"], "width": img["width"],
                                              "height": img["height"], "annotations": by_image.get(img["id"], [])}
                for img in doc["images"]}


def panoptic_rgb(segments: AnyArray) -> AnyArray:
    """Segment ids (H, W) as the panoptic PNG's RGB: id = R + 256 G + 256^2 B."""
    ids = segments.astype(np.uint32)
    return np.stack([ids & 255, (ids >> 8) & 255, (ids >> 16) & 255], axis=-1).astype(np.uint8)


def _bbox(mask: BoolArray) -> list[int]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)]


class CocoPanopticFormat(Format):
    name = "coco-panoptic"
    doc = (f"{PANOPTIC_DIR}/<frame>.png (segment id = R + 256 G + 256^2 B, 0 = unlabelled) and "
           f"{PANOPTIC_JSON} (segments_info per image; categories with isthing)")
    aggregates = (PANOPTIC_JSON,)
    records = True

    def frame_files(self, frame_id: str) -> list[str]:
        return [f"{PANOPTIC_DIR}/{frame_id}.png"]

    def write_frame(self, staging: Path, frame: FrameLabels, ctx: ExportContext) -> Record | None:
        h, w = frame.size
        segments = np.zeros((h, w), np.uint32)
        info = []
        # Things: one segment per instance; stuff: one segment per class present. Ids
        # are numbered from 1 in that order, so they are unique within the image.
        parts = [(inst.class_id, inst.mask) for inst in frame.instances]
        parts += [(cid, frame.labels == cid) for cid in ctx.stuff if (frame.labels == cid).any()]
        for sid, (cid, mask) in enumerate(parts, start=1):
            segments[mask] = sid
            info.append({"id": sid, "category_id": cid, "area": int(mask.sum()), "bbox": _bbox(mask),
                         "iscrowd": 0})
        path = staging / PANOPTIC_DIR / f"{frame.frame_id}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_image(path, panoptic_rgb(segments))
        return {"file_name": frame.image, "width": w, "height": h, "png": f"{frame.frame_id}.png",
                "segments_info": info}

    def write_aggregates(self, staging: Path, frames: Sequence[tuple[FrameLabels | None, str, int, Record | None]],
                         ctx: ExportContext) -> None:
        images, annotations = [], []
        for _, _, index, record in frames:
            assert record is not None
            images.append(_image_entry(index, record))
            annotations.append({"image_id": index, "file_name": record["png"],
                                "segments_info": record["segments_info"]})
        write_json(staging / PANOPTIC_JSON, {"info": _info(ctx), "licenses": [], "images": images,
                                             "annotations": annotations,
                                             "categories": _categories(ctx, panoptic=True)})

    def read_records(self, out: Path) -> dict[str, Record]:
        doc = _read_json(out / PANOPTIC_JSON)
        anns = {a["image_id"]: a for a in doc["annotations"]}
        return {Path(img["file_name"]).stem: {"file_name": img["file_name"], "width": img["width"],
                                              "height": img["height"], "png": anns[img["id"]]["file_name"],
                                              "segments_info": anns[img["id"]]["segments_info"]}
                for img in doc["images"]}
