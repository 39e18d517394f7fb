"""Every export format written from a sample capture and read back against the label map, pixel for pixel."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as cmask
from pycocotools.coco import COCO

import gbuftools as gb
from gbuftools.export import FORMAT_NAMES, export_dir
from gbuftools.io import read_label_image
from tests.conftest import EXAMPLE_RULES, SAMPLE_DUMPS
from tests.export.readers import (
    components,
    iou,
    load_json,
    png_header,
    read_palette_png,
    read_rgb,
    read_yolo,
)

CAPTURE = SAMPLE_DUMPS / "unreal-gbuffer"
RULES = EXAMPLE_RULES / "sample_scene.toml"
# yolo-seg polygons are simplified at 0.5 px; read back by filling them at pixel
# centres, each instance must overlap its mask with IoU >= 0.85 and the pixels of
# each frame in total with IoU >= 0.98 (the writer keeps >= 0.9 before rounding to 6 decimals).
INSTANCE_IOU = 0.85
FRAME_IOU = 0.98
# pycocotools' decode (its Cython RLE class) trips numpy 2's __array__ copy check;
# the warning is about pycocotools itself, the decoded mask is unaffected.
PYCOCOTOOLS_NUMPY2 = "ignore:__array__ implementation doesn't accept a copy keyword:DeprecationWarning"


@pytest.fixture(scope="module")
def truth() -> dict[str, dict[str, np.ndarray]]:
    """The label map and stencil of every frame, from the library's own classify."""
    profile = gb.load_profile("unreal-gbuffer")
    rules = gb.load_rules(RULES)
    cap = gb.open_capture(CAPTURE, profile, channels=[*rules.channels, "stencil"])
    out = {}
    for frame in cap:
        labels, _ = gb.classify(frame, rules)
        out[frame.id] = {"labels": labels.labels, "stencil": frame.channels["stencil"]}
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "out"
    export_dir(CAPTURE, out, profile=gb.load_profile("unreal-gbuffer"), rules=gb.load_rules(RULES),
               formats=list(FORMAT_NAMES))
    return out


def expected_instances(truth_frame: dict[str, np.ndarray], rules: gb.RuleSet) -> list[tuple[int, np.ndarray]]:
    """Instances by the documented rule: one per (class, stencil) pair, id 0 by 8-connected component."""
    labels, stencil = truth_frame["labels"], truth_frame["stencil"]
    out = []
    for c in rules.classes:
        cls = labels == c.id
        for value in sorted(set(stencil[cls].tolist())):
            part = cls & (stencil == value)
            out += [(c.id, m) for m in components(part)] if value == 0 else [(c.id, part)]
    return out


def test_ids_are_16bit_class_ids_and_classes_json(exported: Path, truth: dict) -> None:
    for fid, t in truth.items():
        path = exported / "ids" / f"{fid}.png"
        assert png_header(path)["bit_depth"] == 16
        assert png_header(path)["colour_type"] == 0
        np.testing.assert_array_equal(read_label_image(path), t["labels"])
    doc = load_json(exported / "classes.json")
    assert [(c["id"], c["name"], c["color"]) for c in doc["classes"]] == [
        (0, "unlabelled", [0, 0, 0]), (1, "foliage", [60, 180, 75]), (2, "metal", [255, 225, 25]),
        (3, "crate", [245, 130, 48])]


def test_images_are_the_final_images(exported: Path, truth: dict) -> None:
    for fid in truth:
        np.testing.assert_array_equal(read_rgb(exported / "images" / f"{fid}.png"),
                                      read_rgb(CAPTURE / fid / "FinalImage.png"))
    frames = load_json(exported / "export.json")["frames"]
    assert {f["image"]["source"] for f in frames} == {"final image"}
    assert frames[0]["image"]["file"] == "frame0000/FinalImage.png"


def test_voc_is_a_real_palette_png_of_class_ids(exported: Path, truth: dict) -> None:
    rules = gb.load_rules(RULES)
    for fid, t in truth.items():
        path = exported / "voc" / "SegmentationClass" / f"{fid}.png"
        indices, palette = read_palette_png(path)
        np.testing.assert_array_equal(indices, t["labels"])
        assert palette[0] == (0, 0, 0)
        for c in rules.classes:
            assert palette[c.id] == tuple(c.color)
        # A colour reader (OpenImageIO expands palettes) sees the class colours.
        np.testing.assert_array_equal(read_rgb(path), np.array(palette, np.uint8)[t["labels"]])


def test_cityscapes_label_colour_and_instance_ids(exported: Path, truth: dict) -> None:
    rules = gb.load_rules(RULES)
    colours = {0: (0, 0, 0), **{c.id: tuple(c.color) for c in rules.classes}}
    for fid, t in truth.items():
        base = exported / "cityscapes" / fid
        labels = read_label_image(Path(f"{base}_gtFine_labelIds.png"))
        assert png_header(Path(f"{base}_gtFine_labelIds.png"))["bit_depth"] == 8
        np.testing.assert_array_equal(labels, t["labels"])
        colour = read_rgb(Path(f"{base}_gtFine_color.png"))
        for cid, rgb in colours.items():
            assert (colour[t["labels"] == cid] == rgb).all()
        inst = read_label_image(Path(f"{base}_gtFine_instanceIds.png"))
        assert png_header(Path(f"{base}_gtFine_instanceIds.png"))["bit_depth"] == 16
        want = np.zeros_like(inst)
        counts: dict[int, int] = {}
        for cid, mask in expected_instances(t, rules):
            want[mask] = cid * 1000 + counts.get(cid, 0)
            counts[cid] = counts.get(cid, 0) + 1
        np.testing.assert_array_equal(inst, want)
        np.testing.assert_array_equal(np.where(inst >= 1000, inst // 1000, inst), t["labels"])


@pytest.mark.filterwarnings(PYCOCOTOOLS_NUMPY2)
def test_coco_rle_decodes_to_each_instance(exported: Path, truth: dict) -> None:
    rules = gb.load_rules(RULES)
    path = exported / "coco" / "instances.json"
    doc = load_json(path)
    assert [c["id"] for c in doc["categories"]] == [1, 2, 3]
    coco = COCO(str(path))
    for image in doc["images"]:
        fid = Path(image["file_name"]).stem
        assert (exported / image["file_name"]).is_file()
        assert (image["height"], image["width"]) == truth[fid]["labels"].shape
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[image["id"]]))
        want = expected_instances(truth[fid], rules)
        assert len(anns) == len(want)
        for ann, (cid, mask) in zip(anns, want, strict=True):
            assert isinstance(ann["segmentation"]["counts"], str)
            json.dumps(ann)
            assert ann["category_id"] == cid and ann["iscrowd"] == 0
            np.testing.assert_array_equal(cmask.decode(ann["segmentation"]).astype(bool), mask)
            np.testing.assert_array_equal(coco.annToMask(ann).astype(bool), mask)
            assert ann["area"] == int(mask.sum())
            rows, cols = np.nonzero(mask)
            assert ann["bbox"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1]


def test_coco_panoptic_png_and_segments(exported: Path, truth: dict) -> None:
    rules = gb.load_rules(RULES)
    doc = load_json(exported / "coco" / "panoptic.json")
    assert [(c["id"], c["isthing"]) for c in doc["categories"]] == [(1, 1), (2, 1), (3, 1)]
    images = {i["id"]: i for i in doc["images"]}
    for ann in doc["annotations"]:
        fid = Path(images[ann["image_id"]]["file_name"]).stem
        rgb = read_rgb(exported / "coco" / "panoptic" / ann["file_name"]).astype(np.int64)
        ids = rgb[..., 0] + 256 * rgb[..., 1] + 256 ** 2 * rgb[..., 2]
        labels = truth[fid]["labels"]
        assert ((ids == 0) == (labels == 0)).all()
        want = expected_instances(truth[fid], rules)
        assert len(ann["segments_info"]) == len(want)
        for seg, (cid, mask) in zip(ann["segments_info"], want, strict=True):
            np.testing.assert_array_equal(ids == seg["id"], mask)
            assert seg["category_id"] == cid and seg["area"] == int(mask.sum()) and seg["iscrowd"] == 0
            rows, cols = np.nonzero(mask)
            assert seg["bbox"] == [int(cols.min()), int(rows.min()), int(np.ptp(cols)) + 1, int(np.ptp(rows)) + 1]


def test_yolo_polygons_round_trip_within_tolerance(exported: Path, truth: dict) -> None:
    rules = gb.load_rules(RULES)
    yaml = (exported / "data.yaml").read_text()
    assert "train: images\n" in yaml and '  0: "foliage"\n  1: "metal"\n  2: "crate"\n' in yaml
    worst = 1.0
    for fid, t in truth.items():
        lines = read_yolo(exported / "labels" / f"{fid}.txt", t["labels"].shape)
        want = expected_instances(t, rules)
        assert len(lines) == len(want)
        drawn = np.zeros(t["labels"].shape, bool)
        for (index, coords, got), (cid, mask) in zip(lines, want, strict=True):
            assert rules.classes[index].id == cid
            assert (coords >= 0).all() and (coords <= 1).all()
            worst = min(worst, iou(got, mask))
            assert iou(got, mask) >= INSTANCE_IOU, (fid, cid)
            drawn |= got
        assert iou(drawn, t["labels"] > 0) >= FRAME_IOU
    assert worst < 1.0  # the polygons are simplified, not pixel outlines


def test_same_inputs_give_byte_identical_files(exported: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    export_dir(CAPTURE, again, profile=gb.load_profile("unreal-gbuffer"), rules=gb.load_rules(RULES),
               formats=list(FORMAT_NAMES))
    first = sorted(p.relative_to(exported) for p in exported.rglob("*") if p.is_file())
    second = sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    assert first == second
    for rel in first:
        assert (exported / rel).read_bytes() == (again / rel).read_bytes(), rel
