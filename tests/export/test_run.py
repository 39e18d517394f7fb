"""export_dir and ``gbuf export``: ids above 255, instance sources, images, overwrite/resume, failures, exit codes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import gbuftools as gb
from gbuftools.cli import cli
from gbuftools.errors import CaptureError, ExportError, OutputExistsError
from gbuftools.export import export_dir
from gbuftools.export.images import tonemap
from gbuftools.io import read_label_image, write_exr
from tests.conftest import EXAMPLE_RULES, SAMPLE_DUMPS
from tests.export.readers import components, load_json, read_palette_png, read_rgb

CAPTURE = SAMPLE_DUMPS / "unreal-gbuffer"
RULES = EXAMPLE_RULES / "sample_scene.toml"


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def rules_with_ids(tmp_path: Path, ids: tuple[int, int, int]) -> gb.RuleSet:
    text = RULES.read_text()
    for old, new in zip(("id = 1\n", "id = 2\n", "id = 3\n"), ids, strict=True):
        text = text.replace(old, f"id = {new}\n", 1)
    path = tmp_path / "rules.toml"
    path.write_text(text)
    return gb.load_rules(path)


def run(capture: Path, out: Path, formats: str = "ids,coco", **kw: object) -> object:
    return export_dir(capture, out, profile=kw.pop("profile", gb.load_profile("unreal-gbuffer")),  # type: ignore[arg-type]
                      rules=kw.pop("rules", gb.load_rules(RULES)), formats=formats, **kw)  # type: ignore[arg-type]


def test_class_ids_above_255_survive_in_ids_and_refuse_8bit_formats(tmp_path: Path) -> None:
    rules = rules_with_ids(tmp_path, (1, 300, 4000))
    out = tmp_path / "out"
    run(CAPTURE, out, "ids,coco,coco-panoptic,yolo-seg", rules=rules)
    labels = read_label_image(out / "ids" / "frame0000.png")
    assert {0, 300, 4000} <= set(np.unique(labels).tolist())
    assert [c["id"] for c in load_json(out / "classes.json")["classes"]] == [0, 1, 300, 4000]
    assert {a["category_id"] for a in load_json(out / "coco" / "instances.json")["annotations"]} == {1, 300, 4000}
    for fmt in ("voc", "cityscapes"):
        with pytest.raises(ExportError, match=r"'metal' \(id 300\).*8 bits|8 bits.*'metal' \(id 300\)"):
            run(CAPTURE, tmp_path / fmt, fmt, rules=rules)
        assert not (tmp_path / fmt).exists()


def test_voc_palette_reaches_index_255(tmp_path: Path) -> None:
    rules = rules_with_ids(tmp_path, (1, 2, 255))
    run(CAPTURE, tmp_path / "out", "voc", rules=rules)
    indices, palette = read_palette_png(tmp_path / "out" / "voc" / "SegmentationClass" / "frame0000.png")
    assert len(palette) == 256 and palette[255] == (245, 130, 48)
    assert 255 in indices


def test_cityscapes_refuses_thing_ids_that_overflow_16_bits(tmp_path: Path) -> None:
    rules = rules_with_ids(tmp_path, (1, 2, 66))
    with pytest.raises(ExportError, match=r"'crate' \(id 66\)"):
        run(CAPTURE, tmp_path / "out", "cityscapes", rules=rules)
    run(CAPTURE, tmp_path / "out", "cityscapes", rules=rules, stuff=["crate"])
    inst = read_label_image(tmp_path / "out" / "cityscapes" / "frame0000_gtFine_instanceIds.png")
    assert 66 in inst and not ((inst >= 66000) & (inst < 67000)).any()


def test_instances_from_stencil_and_from_connected_components(tmp_path: Path) -> None:
    stencil = run(CAPTURE, tmp_path / "s", "coco", instances="stencil")
    comps = run(CAPTURE, tmp_path / "c", "coco", instances="components")
    assert stencil.instance_source == "stencil" and comps.instance_source == "connected components"
    assert load_json(tmp_path / "c" / "export.json")["instances"]["connectivity"] == 8
    profile, rules = gb.load_profile("unreal-gbuffer"), gb.load_rules(RULES)
    frame = next(iter(gb.open_capture(CAPTURE, profile, channels=[*rules.channels, "stencil"])))
    labels = gb.classify(frame, rules)[0].labels
    want = sum(len(components(labels == c.id)) for c in rules.classes)
    doc = load_json(tmp_path / "c" / "coco" / "instances.json")
    assert sum(a["image_id"] == 1 for a in doc["annotations"]) == want
    # The two plants carry stencil 1 and 2: one foliage instance each, however many
    # separate leaves it shows; foliage-labelled ground pixels (stencil 0) split into
    # components of their own, so the two methods count differently.
    foliage, st_ = labels == 1, frame.channels["stencil"]
    plants = [foliage & (st_ == v) for v in (1, 2)]
    assert any(len(components(p)) > 1 for p in plants)
    doc = load_json(tmp_path / "s" / "coco" / "instances.json")
    areas = sorted(a["area"] for a in doc["annotations"] if a["image_id"] == 1 and a["category_id"] == 1)
    assert {int(p.sum()) for p in plants} <= set(areas)
    ids = {int(v) for v in np.unique(st_[foliage])}
    want = len(ids - {0}) + len(components(foliage & (st_ == 0)))
    assert len(areas) == want != len(components(foliage))


def test_auto_instances_use_cryptomatte_object_ids(tmp_path: Path) -> None:
    rules = gb.load_rules(EXAMPLE_RULES / "cross_engine.toml")
    result = run(SAMPLE_DUMPS / "blender", tmp_path / "out", "coco", profile=gb.load_profile("blender"), rules=rules)
    assert result.instance_source == "object_id"


def test_base_colour_preview_when_there_is_no_final_image(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    for f in capture.glob("*/FinalImage.png"):
        f.unlink()
    run(capture, tmp_path / "out", "ids")
    frame = next(iter(gb.open_capture(capture, "unreal-gbuffer", channels=["base_color"])))
    lin = frame.channels["base_color"].astype(np.float64)
    srgb = np.where(lin <= 0.0031308, lin * 12.92, 1.055 * lin ** (1 / 2.4) - 0.055)
    got = read_rgb(tmp_path / "out" / "images" / "frame0000.png").astype(np.float64)
    assert np.abs(got - srgb * 255).max() <= 0.5 + 1e-3
    doc = load_json(tmp_path / "out" / "export.json")
    assert doc["image"]["sources"] == ["base_color preview"] and "sRGB" in doc["image"]["preview"]


def test_hdr_final_image_is_tonemapped(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    rng = np.random.default_rng(0)
    hdr = (rng.random((180, 320, 3)) * 20).astype(np.float32)
    for f in capture.glob("*/FinalImage.png"):
        f.unlink()
        write_exr(f.with_suffix(".exr"), {c: np.ascontiguousarray(hdr[..., i]) for i, c in enumerate("RGB")})
    profile_path = tmp_path / "hdr.toml"
    profile_path.write_text('extends = "unreal-gbuffer"\nid = "unreal-hdr"\n\n[image]\n'
                            'files = ["{frame}/FinalImage"]\nextensions = ["exr"]\nencoding = "linear"\n')
    run(capture, tmp_path / "out", "ids", profile=gb.load_profile(str(profile_path)))
    got = read_rgb(tmp_path / "out" / "images" / "frame0000.png")
    np.testing.assert_array_equal(got, tonemap(hdr))
    x = hdr.astype(np.float64) / (1 + hdr)
    oracle = 255 * np.where(x <= 0.0031308, x * 12.92, 1.055 * x ** (1 / 2.4) - 0.055)
    assert np.abs(got - oracle).max() <= 0.5 + 1e-3
    doc = load_json(tmp_path / "out" / "export.json")
    assert doc["frames"][0]["image"]["tonemap"] == "reinhard" and "Reinhard" in doc["image"]["tonemap"]


def test_second_run_refuses_overwrite_replaces_resume_keeps(tmp_path: Path) -> None:
    out = tmp_path / "out"
    run(CAPTURE, out, "ids,coco,yolo-seg")
    first = snapshot(out)
    with pytest.raises(OutputExistsError, match=r"--overwrite.*--resume"):
        run(CAPTURE, out, "ids,coco,yolo-seg")
    with pytest.raises(ExportError, match="exclude each other"):
        run(CAPTURE, out, "ids,coco,yolo-seg", overwrite=True, resume=True)
    assert run(CAPTURE, out, "ids,coco,yolo-seg", overwrite=True).redone == ("frame0000", "frame0012", "frame0024")
    assert snapshot(out) == first
    kept = run(CAPTURE, out, "ids,coco,yolo-seg", resume=True)
    assert kept.redone == () and kept.kept == ("frame0000", "frame0012", "frame0024")
    assert snapshot(out) == first
    (out / "ids" / "frame0012.png").unlink()
    (out / "labels" / "frame0024.txt").write_text("0 0 0 1 1 1 0\n")
    again = run(CAPTURE, out, "ids,coco,yolo-seg", resume=True)
    assert again.redone == ("frame0012", "frame0024") and again.kept == ("frame0000",)
    assert snapshot(out) == first
    with pytest.raises(OutputExistsError, match=r"other settings.*formats"):
        run(CAPTURE, out, "ids", resume=True)


def test_resume_drops_frames_gone_from_the_capture(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    out = tmp_path / "out"
    run(capture, out, "ids,coco")
    shutil.rmtree(capture / "frame0012")
    result = run(capture, out, "ids,coco", resume=True)
    assert result.kept == ("frame0000", "frame0024") and result.redone == ()
    assert not (out / "ids" / "frame0012.png").exists() and not (out / "images" / "frame0012.png").exists()
    doc = load_json(out / "coco" / "instances.json")
    assert [i["file_name"] for i in doc["images"]] == ["images/frame0000.png", "images/frame0024.png"]
    fresh = tmp_path / "fresh"
    run(capture, fresh, "ids,coco")
    assert (fresh / "coco" / "instances.json").read_bytes() == (out / "coco" / "instances.json").read_bytes()


def test_a_fail_fast_failure_mid_run_leaves_the_output_as_it_was(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    out = tmp_path / "out"
    run(capture, out, "ids,voc,coco")
    before = snapshot(out)
    bad = capture / "frame0012" / "GBufferB.png"
    bad.write_bytes(bad.read_bytes()[:200])
    with pytest.raises(CaptureError, match="GBufferB"):
        run(capture, out, "ids,voc,coco", overwrite=True, fail_fast=True)
    assert snapshot(out) == before
    assert not list(out.glob(".gbuf-staging-*"))
    with pytest.raises(CaptureError):
        run(capture, tmp_path / "new", "ids", fail_fast=True)
    assert not (tmp_path / "new").exists()


def test_a_frame_that_fails_is_left_out_and_resume_adds_it_once_it_reads(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    bad = capture / "frame0012" / "GBufferB.png"
    good = bad.read_bytes()
    bad.write_bytes(good[:200])
    out = tmp_path / "out"
    result = run(capture, out, "ids,coco,yolo-seg")
    assert [f for f, _ in result.failed] == ["frame0012"] and "GBufferB" in result.failed[0][1]
    doc = json.loads((out / "export.json").read_text())
    assert [f["frame"] for f in doc["failed_frames"]] == ["frame0012"]
    assert doc["totals"]["frames"] == 2
    coco = json.loads((out / "coco" / "instances.json").read_text())
    assert all("frame0012" not in image["file_name"] for image in coco["images"]) and len(coco["images"]) == 2
    assert not (out / "ids" / "frame0012.png").exists() and (out / "ids" / "frame0024.png").exists()
    # Repaired, the frame is exported by a resume; the export then equals a fresh one.
    bad.write_bytes(good)
    again = run(capture, out, "ids,coco,yolo-seg", resume=True)
    assert again.redone == ("frame0012",) and again.failed == ()
    fresh = tmp_path / "fresh"
    run(capture, fresh, "ids,coco,yolo-seg")
    assert snapshot(out) == snapshot(fresh)


def test_cli_export_exits_5_when_a_frame_failed_and_3_with_fail_fast(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    bad = capture / "frame0012" / "GBufferB.png"
    bad.write_bytes(bad.read_bytes()[:200])
    runner = CliRunner()
    args = ["export", str(capture), "-p", "unreal-gbuffer", "-r", str(RULES), "--format", "ids"]
    done = runner.invoke(cli, [*args, "-o", str(tmp_path / "a")])
    assert done.exit_code == 5 and "frame0012" in done.output and "1 of 3 frame(s) failed" in done.output, done.output
    assert (tmp_path / "a" / "ids" / "frame0000.png").exists()
    stopped = runner.invoke(cli, [*args, "-o", str(tmp_path / "b"), "--fail-fast"])
    assert stopped.exit_code == 3 and "GBufferB" in stopped.output, stopped.output
    assert not (tmp_path / "b").exists()


def test_cli_export_and_its_exit_codes(tmp_path: Path) -> None:
    runner = CliRunner()
    base = ["export", str(CAPTURE), "-p", "unreal-gbuffer", "-r", str(RULES)]
    out = tmp_path / "out"
    ok = runner.invoke(cli, [*base, "--format", "ids,yolo-seg", "-o", str(out)])
    assert ok.exit_code == 0, ok.output
    assert (out / "labels" / "frame0024.txt").is_file() and (out / "data.yaml").is_file()
    again = runner.invoke(cli, [*base, "--format", "ids,yolo-seg", "-o", str(out)])
    assert again.exit_code == 3 and "--overwrite" in again.output
    unknown = runner.invoke(cli, [*base, "--format", "ids,kitti", "-o", str(tmp_path / "x")])
    assert unknown.exit_code == 2
    assert "unknown format 'kitti'" in unknown.output and "coco-panoptic, yolo-seg" in unknown.output
    both = runner.invoke(cli, [*base, "--format", "ids", "-o", str(out), "--overwrite", "--resume"])
    assert both.exit_code == 2 and "exclude each other" in both.output
    big = tmp_path / "big.toml"
    big.write_text(RULES.read_text().replace("id = 3\n", "id = 300\n"))
    voc = runner.invoke(cli, ["export", str(CAPTURE), "-p", "unreal-gbuffer", "-r", str(big), "--format", "voc",
                              "-o", str(tmp_path / "v")])
    assert voc.exit_code == 3 and "'crate' (id 300)" in voc.output
    stuff = runner.invoke(cli, [*base, "--format", "ids", "-o", str(tmp_path / "s"), "--stuff", "folage"])
    assert stuff.exit_code == 3 and "did you mean 'foliage'" in stuff.output
    missing = runner.invoke(cli, ["export", str(tmp_path / "nowhere"), "-p", "unreal-gbuffer", "-r", str(RULES),
                                  "--format", "ids", "-o", str(tmp_path / "m")])
    assert missing.exit_code == 3 and "not found" in missing.output
