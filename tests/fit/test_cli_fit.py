"""The fit, explain, sensitivity, histogram and drift commands on the bundled sample dump: outputs and exit codes."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gbuftools.cli import ExitCode, cli
from gbuftools.io import read_image_file
from gbuftools.rules import load_rules

ROOT = Path(__file__).resolve().parents[2]
DUMP = ROOT / "sample_dumps" / "unreal-gbuffer"
BASE = ["--profile", "unreal-gbuffer"]
CLASSES = ["--class", "foliage=1,2", "--class", "metal=3", "--class", "crate=4"]


def run(runner: CliRunner, *args: str) -> tuple[int, str, str]:
    result = runner.invoke(cli, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("fit") / "fitted.toml"
    code, stdout, stderr = run(CliRunner(), "fit", DUMP, *BASE, "--gt", "stencil", *CLASSES, "--output", out)
    assert code == ExitCode.OK, stderr
    return out, stdout


def test_fit_writes_rules_that_evaluate_accepts(fitted: tuple[Path, str], runner: CliRunner) -> None:
    out, stdout = fitted
    assert "held_out" in stdout and "train" in stdout and "pixel accuracy held_out" in stdout
    assert "held-out frames (1)" in stdout
    rules = load_rules(out)
    assert [c.name for c in rules.classes] == ["foliage", "metal", "crate"]
    assert rules.ground_truth is not None and dict(rules.ground_truth.values) == {
        "foliage": (1, 2), "metal": (3,), "crate": (4,)}
    code, report, _ = run(runner, "evaluate", DUMP, *BASE, "--rules", out, "--json")
    assert code == ExitCode.OK
    doc = json.loads(report)
    assert doc["summary"]["classes"]["metal"]["iou"] > 0.99
    assert doc["summary"]["mean_iou"] > 0.95


def test_fit_header_records_data_options_and_scores(fitted: tuple[Path, str]) -> None:
    out, _ = fitted
    header = [line for line in out.read_text().splitlines() if line.startswith("#")]
    text = "\n".join(header)
    for needle in ("gbuftools 0.", f"capture: {DUMP}", "profile: unreal-gbuffer (digest", "training frames (2)",
                   "held-out frames (1)", "min_precision=0.95", "max_boxes=4", "samples (sampled / pixels",
                   "snapped to the stored codes' values: roughness (256 values)", "foliage          held_out"):
        assert needle in text, needle
    # The header is comments only: the rest parses as TOML on its own.
    body = tomllib.loads("\n".join(line for line in out.read_text().splitlines() if not line.startswith("#")))
    assert body["format"] == "gbuftools-rules"


def test_second_fit_refuses_without_overwrite(fitted: tuple[Path, str], runner: CliRunner) -> None:
    out, _ = fitted
    before = out.read_text()
    args = ["fit", DUMP, *BASE, "--gt", "stencil", "--class", "metal=3", "--output", out]
    code, _, err = run(runner, *args)
    assert code == ExitCode.BAD_INPUT and "--overwrite" in err
    assert out.read_text() == before
    code, _, _ = run(runner, *args, "--overwrite", "--json")
    assert code == ExitCode.OK
    assert [c.name for c in load_rules(out).classes] == ["metal"]
    out.write_text(before)


def test_fit_json_and_holdout_pattern(tmp_path: Path, runner: CliRunner) -> None:
    code, stdout, err = run(runner, "fit", DUMP, *BASE, "--gt", "stencil", "--class", "metal=3",
                            "--holdout-frames", "frame00[12]*", "--json", "-o", tmp_path / "r.toml")
    assert code == ExitCode.OK, err
    doc = json.loads(stdout)
    assert doc["held_out_frames"] == ["frame0012", "frame0024"] and doc["train_frames"] == ["frame0000"]
    assert doc["scores"]["held_out"]["classes"]["metal"]["iou"] > 0.9
    assert set(doc["scores"]["train"]) >= {"pixel_accuracy", "mean_iou", "classes"}


def test_fit_leaves_out_a_frame_it_cannot_read_and_exits_5(tmp_path: Path, runner: CliRunner) -> None:
    # A corrupt held-out frame: the fit and the training scores are those of the frames that
    # read; the frame is named in the output, the rules' header and the JSON, and the run exits 5.
    capture = tmp_path / "cap"
    shutil.copytree(DUMP, capture)
    png = capture / "frame0024" / "GBufferB.png"
    png.write_bytes(png.read_bytes()[:100])
    args = [*BASE, "--gt", "stencil", *CLASSES, "--holdout-frames", "frame00[12]*", "--json"]
    code, stdout, err = run(runner, "fit", capture, *args, "-o", tmp_path / "r.toml")
    assert code == ExitCode.FRAMES_FAILED, err
    doc = json.loads(stdout)
    assert [f["frame"] for f in doc["failed_frames"]] == ["frame0024"] and str(png) in doc["failed_frames"][0]["error"]
    assert doc["held_out_frames"] == ["frame0012"] and doc["train_frames"] == ["frame0000"]
    assert "frame frame0024 was left out" in (tmp_path / "r.toml").read_text()
    code, stdout, _ = run(runner, "fit", capture, *args[:-3], "--holdout-frames", "frame0024", "--json",
                          "-o", tmp_path / "h.toml")
    assert code == ExitCode.FRAMES_FAILED and json.loads(stdout)["held_out_frames"] == []
    assert any(n.startswith("every held-out frame failed") for n in json.loads(stdout)["notes"])
    assert "1 of 3 frame(s) failed" in err
    # The same training frame as a fit of the intact capture: the same boxes and training scores.
    code, good, _ = run(runner, "fit", DUMP, *args, "-o", tmp_path / "g.toml")
    assert code == ExitCode.OK and json.loads(good)["scores"]["train"] == doc["scores"]["train"]
    assert tomllib.loads((tmp_path / "g.toml").read_text())["classes"] == \
        tomllib.loads((tmp_path / "r.toml").read_text())["classes"]
    code, _, err = run(runner, "fit", capture, *args, "--fail-fast", "-o", tmp_path / "f.toml")
    assert code == ExitCode.BAD_INPUT and str(png) in err and not (tmp_path / "f.toml").exists()
    # A training frame that cannot be read is left out too; with no frame left the fit cannot be made.
    for frame in ("frame0000", "frame0012"):
        broken = capture / frame / "GBufferB.png"
        broken.write_bytes(broken.read_bytes()[:100])
    code, _, err = run(runner, "fit", capture, *args, "-o", tmp_path / "n.toml")
    assert code == ExitCode.BAD_INPUT and "no training frame could be read" in err


@pytest.mark.parametrize(("args", "code", "message"), [
    (["--class", "foliage"], ExitCode.USAGE, "expected NAME=VALUES"),
    (["--class", "foliage=1,x"], ExitCode.USAGE, "'x' is not an integer"),
    (["--class", "foliage=5-2"], ExitCode.USAGE, "inverted"),
    (["--class", "a=1", "--class", "b=1"], ExitCode.USAGE, "already belongs to class 'a'"),
    (["--class", "a=300"], ExitCode.USAGE, "does not fit stencil"),
    (["--class", "a=1", "--channels", "roughnes"], ExitCode.USAGE, "did you mean 'roughness'"),
    (["--class", "a=1", "--channels", "base_color"], ExitCode.USAGE, "name one component"),
    (["--class", "a=1", "--channels", "velocity.x"], ExitCode.USAGE, "does not decode 'velocity'"),
    (["--class", "ghost=200"], ExitCode.BAD_INPUT, "class 'ghost' (stencil value(s) 200) has no valid pixels"),
    (["--class", "a=1", "--holdout-frames", "nope*"], ExitCode.BAD_INPUT, "matches no frame"),
    (["--class", "a=1", "--holdout", "1.5"], ExitCode.USAGE, "--holdout"),
])
def test_fit_bad_options_fail_clearly(args: list[str], code: int, message: str, tmp_path: Path,
                                      runner: CliRunner) -> None:
    out = tmp_path / "r.toml"
    got, _, err = run(runner, "fit", DUMP, *BASE, "--gt", "stencil", *args, "-o", out)
    assert got == code, err
    assert message in err
    assert not out.exists()


def test_fit_needs_exactly_one_truth(tmp_path: Path, runner: CliRunner) -> None:
    code, _, err = run(runner, "fit", DUMP, *BASE, "--class", "a=1", "-o", tmp_path / "r.toml")
    assert code == ExitCode.USAGE and "--gt" in err


def test_fit_from_label_images(tmp_path: Path, runner: CliRunner) -> None:
    from gbuftools.sample_dumps import DUMPS, write_truth_labels

    labels = write_truth_labels(DUMPS["unreal-gbuffer"], load_rules(ROOT / "examples" / "rules" / "sample_scene.toml"),
                                tmp_path / "labels")
    out = tmp_path / "r.toml"
    code, _, err = run(runner, "fit", DUMP, *BASE, "--gt-dir", labels, "--class", "foliage=1", "--class", "metal=2",
                       "--class", "crate=3", "-o", out)
    assert code == ExitCode.OK, err
    assert load_rules(out).ground_truth is None
    code, stdout, _ = run(runner, "evaluate", DUMP, *BASE, "--rules", out, "--gt-dir", labels, "--json")
    assert code == ExitCode.OK and json.loads(stdout)["summary"]["classes"]["metal"]["iou"] > 0.99
    code, _, err = run(runner, "fit", DUMP, *BASE, "--gt-dir", labels, "--class", "foliage=1,2", "-o",
                       tmp_path / "x.toml")
    assert code == ExitCode.USAGE and "one id per class" in err


def test_explain_table_json_and_errors(fitted: tuple[Path, str], runner: CliRunner) -> None:
    out, _ = fitted
    args = ["explain", DUMP, *BASE, "--rules", out, "--frame", "frame0012"]
    code, stdout, _ = run(runner, *args, "--pixel", "60,100", "--json")
    assert code == ExitCode.OK
    doc = json.loads(stdout)
    assert set(doc["values"]) == set(load_rules(out).refs)
    assert doc["truth"]["stencil"] in (1, 2) and doc["truth"]["class"] == "foliage"
    assert doc["first_match"] == doc["label"]["class"]
    for c in doc["classes"]:
        for b in c["boxes"]:
            assert b["matched"] == all(x["passed"] for x in b["bounds"])
            for x in b["bounds"]:
                assert x["passed"] == (np.float32(x["lo"]) <= np.float32(x["value"]) <= np.float32(x["hi"]))
    code, stdout, _ = run(runner, *args, "--pixel", "60,100")
    assert code == ExitCode.OK and "first match:" in stdout and "pass" in stdout
    code, _, err = run(runner, *args, "--pixel", "320,0")
    assert code == ExitCode.BAD_INPUT and "outside the 320x180 frame" in err
    code, _, err = run(runner, "explain", DUMP, *BASE, "--rules", out, "--frame", "frame9", "--pixel", "1,1")
    assert code == ExitCode.BAD_INPUT and "no frame 'frame9'" in err and "frame0000" in err
    code, _, err = run(runner, *args, "--pixel", "1;2")
    assert code == ExitCode.USAGE and "X,Y" in err


def test_sensitivity_table_and_json(fitted: tuple[Path, str], runner: CliRunner) -> None:
    out, _ = fitted
    code, stdout, _ = run(runner, "sensitivity", DUMP, *BASE, "--rules", out, "--steps", "1,4", "--json")
    assert code == ExitCode.OK
    doc = json.loads(stdout)
    assert doc["steps"] == [-4, -1, 1, 4]
    assert doc["bounds"] and all(set(r["iou"]) == {"-4", "-1", "1", "4"} for r in doc["bounds"])
    for r in doc["bounds"]:
        one = max(abs(r["iou"][m] - r["baseline_iou"]) for m in ("-1", "1"))
        assert r["cliff"] == (one > doc["cliff_threshold"])
    code, stdout, _ = run(runner, "sensitivity", DUMP, *BASE, "--rules", out)
    assert code == ExitCode.OK and "on a cliff" in stdout
    code, _, err = run(runner, "sensitivity", DUMP, *BASE, "--rules", out, "--steps", "0,2")
    assert code == ExitCode.USAGE and "positive integers" in err


def test_histogram_writes_pngs(fitted: tuple[Path, str], runner: CliRunner, tmp_path: Path) -> None:
    out, _ = fitted
    folder = tmp_path / "hist"
    code, stdout, _ = run(runner, "histogram", DUMP, *BASE, "--rules", out, "-o", folder, "--json")
    assert code == ExitCode.OK
    doc = json.loads(stdout)
    for ref in load_rules(out).refs:
        png = folder / f"{ref}.png"
        image = read_image_file(png)
        h, w = next(iter(image.channels.values())).shape
        assert (w, h) == (800, 450)
        assert len(doc["channels"][ref]["edges"]) == 65
    code, _, err = run(runner, "histogram", DUMP, *BASE, "--rules", out, "-o", folder)
    assert code == ExitCode.BAD_INPUT and "--overwrite" in err


def test_drift_gates_exit_one(fitted: tuple[Path, str], runner: CliRunner) -> None:
    out, _ = fitted
    code, stdout, _ = run(runner, "drift", DUMP, *BASE, "--rules", out, "--json")
    assert code == ExitCode.OK
    doc = json.loads(stdout)
    assert doc["by"] == "truth" and doc["passed"] and doc["gates"] == []
    worst = max(c["outside_share"] for c in doc["classes"].values())
    assert worst > 0
    code, stdout, _ = run(runner, "drift", DUMP, *BASE, "--rules", out, "--max-outside", str(worst / 2))
    assert code == ExitCode.GATE_FAILED and "FAILED" in stdout
    code, _, _ = run(runner, "drift", DUMP, *BASE, "--rules", out, "--max-outside", str(min(1.0, worst * 2)))
    assert code == ExitCode.OK
    code, stdout, _ = run(runner, "drift", DUMP, *BASE, "--rules", out, "--by", "prediction", "--json")
    pred = json.loads(stdout)
    assert pred["by"] == "prediction" and all(c["outside"] == 0 for c in pred["classes"].values())


def test_fit_leaves_out_a_training_frame_that_lacks_a_pass_it_reads(tmp_path: Path, runner: CliRunner) -> None:
    # A Blender frame saved without its metallic AOV reads, but has no metallic: as a training
    # frame it is left out like an unreadable one (exit 5), not the end of the fit.
    from gbuftools.io import write_exr
    from gbuftools.sample_dumps import DUMPS, write_truth_labels

    gt = write_truth_labels(DUMPS["blender"], load_rules(ROOT / "examples" / "rules" / "sample_scene.toml"),
                            tmp_path / "gt")
    capture = tmp_path / "cap"
    shutil.copytree(ROOT / "sample_dumps" / "blender", capture)
    image = read_image_file(capture / "frame0024.exr")
    write_exr(capture / "frame0024.exr", {k: v for k, v in image.channels.items() if "metallic" not in k},
              dict(image.attributes))
    code, stdout, err = run(runner, "fit", capture, "--profile", "blender", "--gt-dir", gt, "--class", "foliage=1",
                            "--class", "metal=2", "--class", "crate=3", "--channels", "roughness,metallic",
                            "--holdout-frames", "frame0012",
                            "--json", "-o", tmp_path / "r.toml")
    assert code == ExitCode.FRAMES_FAILED, err
    doc = json.loads(stdout)
    (failed,) = doc["failed_frames"]
    assert failed["frame"] == "frame0024" and "metallic" in failed["error"]
    assert doc["train_frames"] == ["frame0000"]
