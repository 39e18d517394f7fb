"""Contact sheets: written as PNGs of their layout's size, and error tiles exactly the numpy-derived errors."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gbuftools.classify import classify
from gbuftools.cli import cli
from gbuftools.export.preview import (
    FALSE_NEGATIVE,
    FALSE_POSITIVE,
    FN_COLOR,
    FP_COLOR,
    IGNORED,
    IGNORED_COLOR,
    WRONG_CLASS,
    WRONG_COLOR,
    channel_tile,
    error_codes,
    open_preview,
    select_frames,
)
from gbuftools.io import read_label_image, read_raw
from gbuftools.profiles import load_profile
from gbuftools.rules import RuleSet, load_rules

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
# The sample scene's stencil → class index, straight from sample_scene.toml's [ground_truth].
STENCIL_TO_INDEX = {1: 1, 2: 1, 3: 2, 4: 3}


def read_rgb(path: Path) -> np.ndarray:
    data, _ = read_raw(path)
    return np.stack([data["R"], data["G"], data["B"]], axis=-1)


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.stderr


def oracle_errors(pred: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    """FP/FN/wrong-class/ignored masks, written out case by case from class indices."""
    scored = truth >= 0
    return {
        "fp": scored & (truth == 0) & (pred != 0),
        "fn": scored & (truth != 0) & (pred == 0),
        "wrong": scored & (truth != 0) & (pred != 0) & (pred != truth),
        "ignored": ~scored,
    }


def pred_index(labels: np.ndarray, rules_ids: list[int]) -> np.ndarray:
    out = np.zeros(labels.shape, np.int64)
    for k, cid in enumerate(rules_ids, start=1):
        out[labels == cid] = k
    return out


@pytest.mark.parametrize("tile_width", [320, 110])
def test_sheet_png_has_the_layout_size_and_error_tiles_are_exact(tmp_path: Path, tile_width: int) -> None:
    sheet = tmp_path / "sheet.png"
    code, err = run("preview", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES), "--channels",
                    "roughness,metallic,depth,normal", "--tile-width", str(tile_width), "-o", str(sheet))
    assert code == 0, err
    image = read_rgb(sheet)
    profile, rules = load_profile("unreal-gbuffer"), load_rules(RULES)
    job = open_preview(GBUFFER, profile=profile, rules=rules, channels=("roughness", "metallic", "depth", "normal"),
                       tile_width=tile_width)
    frames = list(job.capture.frames)
    _, layout = job.sheet(frames)
    assert image.shape == (layout.height, layout.width, 3)
    assert layout.columns == ("base colour", "roughness", "metallic", "depth", "normal", "mask", "errors")
    step = -(-320 // tile_width)
    tile_h, tile_w = len(range(0, 180, step)), len(range(0, 320, step))
    assert image.shape[0] >= 3 * tile_h and image.shape[1] >= 7 * tile_w
    ids = [c.id for c in rules.classes]
    for f in frames:
        for box in layout.boxes[layout.frames.index(f.frame_id)]:
            assert (box[2] - box[0], box[3] - box[1]) == (tile_h, tile_w)
        decoded = job.capture.read(f)
        stencil = np.asarray(decoded.channels["stencil"])
        truth = np.zeros(stencil.shape, np.int64)
        for value, k in STENCIL_TO_INDEX.items():
            truth[stencil == value] = k
        labels, _ = classify(decoded, rules)
        expected = {k: m[::step, ::step] for k, m in oracle_errors(pred_index(labels.labels, ids), truth).items()}
        tile = layout.tile(image, f.frame_id, "errors")
        for name, color in (("fp", FP_COLOR), ("fn", FN_COLOR), ("wrong", WRONG_COLOR)):
            drawn = (tile == np.array(color, np.uint8)).all(axis=-1)
            np.testing.assert_array_equal(drawn, expected[name], err_msg=f"{f.frame_id} {name}")
        assert expected["fp"].any() and expected["fn"].any()
        # Every other pixel is a grey: the dimmed base colour.
        rest = ~(expected["fp"] | expected["fn"] | expected["wrong"])
        assert (tile[rest][:, 0] == tile[rest][:, 1]).all() and (tile[rest][:, 1] == tile[rest][:, 2]).all()


def test_ground_truth_images_with_an_ignore_label_draw_ignored_pixels(
        tmp_path: Path, stencil_labels: Callable[[RuleSet, int | None], Path]) -> None:
    rules_path = tmp_path / "rules.toml"
    rules_path.write_text(RULES.read_text().replace('id = "sample-scene"', 'id = "ignoring"\nignore_id = 999'))
    rules = load_rules(rules_path)
    profile = load_profile("unreal-gbuffer")
    gt = stencil_labels(rules, 999)
    truths = {p.stem: read_label_image(p) for p in gt.iterdir()}
    out = tmp_path / "sheets"
    code, err = run("preview", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(rules_path), "--gt-dir", str(gt),
                    "--frames", "2", "--channels", "specular", "-o", str(out), "--per-sheet", "1")
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["sheet-0001.png", "sheet-0002.png"]
    job = open_preview(GBUFFER, profile=profile, rules=rules, gt_dir=gt, channels=("specular",))
    for n, f in enumerate(job.capture.frames[:2], start=1):
        image = read_rgb(out / f"sheet-{n:04d}.png")
        _, layout = job.sheet([f])
        assert image.shape == (layout.height, layout.width, 3)
        tile = layout.tile(image, f.frame_id, "errors")
        ids = truths[f.frame_id]
        truth = np.select([ids == 999, ids == 1, ids == 2, ids == 3], [-1, 1, 2, 3], 0)
        labels, _ = classify(job.capture.read(f), rules)
        expected = oracle_errors(pred_index(labels.labels, [1, 2, 3]), truth)
        for name, color in (("fp", FP_COLOR), ("fn", FN_COLOR), ("ignored", IGNORED_COLOR)):
            np.testing.assert_array_equal((tile == np.array(color, np.uint8)).all(axis=-1), expected[name])


def test_without_ground_truth_there_is_no_error_column(tmp_path: Path) -> None:
    rules_path = tmp_path / "rules.toml"
    rules_path.write_text(RULES.read_text().split("[ground_truth]")[0])
    sheet = tmp_path / "sheet.png"
    code, err = run("preview", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(rules_path), "--frames", "1",
                    "-o", str(sheet))
    assert code == 0, err
    job = open_preview(GBUFFER, profile=load_profile("unreal-gbuffer"), rules=load_rules(rules_path))
    image, layout = job.sheet(job.capture.frames[:1])
    assert layout.columns == ("base colour", "specular", "roughness", "metallic", "mask")
    np.testing.assert_array_equal(read_rgb(sheet), image)


def test_a_sheet_is_not_replaced_without_overwrite(tmp_path: Path) -> None:
    sheet = tmp_path / "sheet.png"
    sheet.write_bytes(b"keep me")
    base = ["preview", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES), "--frames", "frame0012", "-o",
            str(sheet)]
    code, err = run(*base)
    assert code == 3 and "--overwrite" in err and sheet.read_bytes() == b"keep me"
    code, err = run(*base, "--overwrite")
    assert code == 0, err
    assert sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["sheet.png"]  # no temporary file left behind


def test_a_failing_frame_leaves_no_sheet_behind(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(GBUFFER, capture)
    (capture / "frame0024" / "GBufferB.png").write_bytes(b"")
    out = tmp_path / "sheets"
    code, err = run("preview", str(capture), "-p", "unreal-gbuffer", "-r", str(RULES), "--per-sheet", "1",
                    "-o", str(out))
    assert code == 3 and "GBufferB.png" in err
    assert list(out.iterdir()) == []
    code, err = run("preview", str(capture), "-p", "unreal-gbuffer", "-r", str(RULES), "-o", str(tmp_path / "s.png"))
    assert code == 3 and not (tmp_path / "s.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap", "sheets"]


@pytest.mark.parametrize(("args", "code", "message"), [
    (["--frames", "nope*"], 3, "match no frame id"),
    (["--frames", "0"], 2, "--frames"),
    (["--channels", "roughnes"], 2, "did you mean 'roughness'"),
    (["--channels", "base_color.q"], 2, "base_color"),
    (["--channels", "ao"], 3, "pass --option gbufferc_alpha=ao"),
    (["--channels", "velocity"], 3, "does not decode channel 'velocity'"),
    (["--per-sheet", "2"], 2, "--per-sheet needs a folder"),
])
def test_bad_options_name_what_is_wrong(tmp_path: Path, args: list[str], code: int, message: str) -> None:
    got, err = run("preview", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES), *args,
                   "-o", str(tmp_path / "s.png"))
    assert got == code and message in err and "Traceback" not in err, err
    assert not (tmp_path / "s.png").exists()


def test_frame_selection_by_count_and_pattern() -> None:
    cap = open_preview(GBUFFER, profile=load_profile("unreal-gbuffer"), rules=load_rules(RULES)).capture
    ids = lambda spec: [f.frame_id for f in select_frames(cap.frames, spec)]  # noqa: E731
    assert ids(None) == ["frame0000", "frame0012", "frame0024"]
    assert ids(2) == ["frame0000", "frame0012"]
    assert ids("*24,frame0000") == ["frame0000", "frame0024"]


def test_bounded_channels_are_grey_over_their_canonical_range() -> None:
    rules = load_rules(RULES)
    job = open_preview(GBUFFER, profile=load_profile("unreal-gbuffer"), rules=rules, channels=("roughness",))
    frame = job.capture.read(job.capture.frames[0])
    tile, caption = channel_tile(frame, "roughness")
    r = np.asarray(frame.channels["roughness"], np.float64)
    assert caption == "[0, 1]"
    np.testing.assert_array_equal(tile[..., 0], np.floor(r * 255 + 0.5).astype(np.uint8))
    assert (tile[..., 0] == tile[..., 2]).all()


@given(hnp.arrays(np.int32, st.tuples(st.integers(1, 12), st.integers(1, 12)), elements=st.integers(0, 3)),
       hnp.arrays(np.int32, st.tuples(st.integers(1, 12), st.integers(1, 12)), elements=st.integers(-1, 3)))
def test_error_counts_are_the_confusions_off_diagonal(pred: np.ndarray, truth: np.ndarray) -> None:
    h, w = min(pred.shape[0], truth.shape[0]), min(pred.shape[1], truth.shape[1])
    pred, truth = pred[:h, :w], truth[:h, :w]
    codes = error_codes(pred, truth)
    scored = truth >= 0
    counts = np.bincount(truth[scored] * 4 + pred[scored], minlength=16).reshape(4, 4)
    n = np.bincount(codes.ravel(), minlength=5)
    assert n[FALSE_POSITIVE] == counts[0, 1:].sum()
    assert n[FALSE_NEGATIVE] == counts[1:, 0].sum()
    assert n[WRONG_CLASS] == counts[1:, 1:].sum() - np.trace(counts[1:, 1:])
    assert n[IGNORED] == (~scored).sum()
