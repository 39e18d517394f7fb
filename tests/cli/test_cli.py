"""The gbuf command-line contract: commands, outputs, JSON schema and exit codes."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from click.testing import CliRunner

from gbuftools.cli import ExitCode, cli
from gbuftools.io import read_label_image, read_raw
from gbuftools.pipeline import open_capture
from gbuftools.profiles import load_profile
from gbuftools.rules import load_rules

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
BUFFERVIZ = ROOT / "sample_dumps" / "unreal-bufferviz"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
EVALUATE = ["evaluate", str(GBUFFER), "--profile", "unreal-gbuffer", "--rules", str(RULES)]


def invoke(runner: CliRunner, *args: str) -> tuple[int, str, str]:
    result = runner.invoke(cli, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_every_command_has_help(runner: CliRunner) -> None:
    for name, command in cli.commands.items():
        code, out, _ = invoke(runner, name, "--help")
        assert code == 0, name
        assert command.help and command.help.split("\n")[0] in out.replace("\n  ", " ")


def test_console_script_and_module_entry_points_are_registered() -> None:
    from importlib.metadata import entry_points

    (ep,) = [e for e in entry_points(group="console_scripts") if e.name == "gbuf"]
    assert ep.value == "gbuftools.cli:main"
    proc = subprocess.run([sys.executable, "-m", "gbuftools", "--version"], capture_output=True,
                          text=True, check=False)
    assert proc.returncode == 0 and "gbuf" in proc.stdout


def test_profiles_lists_builtins(runner: CliRunner) -> None:
    code, out, _ = invoke(runner, "profiles")
    assert code == 0 and "unreal-gbuffer" in out and "unreal-bufferviz" in out
    code, out, _ = invoke(runner, "profiles", "--json")
    ids = {p["id"] for p in json.loads(out)}
    assert {"unreal-gbuffer", "unreal-bufferviz"} <= ids
    image = next(p for p in json.loads(out) if p["id"] == "unreal-gbuffer")["image"]
    assert image["encoding"] == "srgb" and "{frame}/FinalImage" in image["files"]
    code, out, _ = invoke(runner, "profiles", "show", "unreal-gbuffer")
    assert code == 0 and "DeferredShadingCommon.ush" in out and "gbufferc_alpha" in out
    assert "final image (export): files {frame}/FinalImage" in out and "srgb" in out
    code, out, _ = invoke(runner, "profiles", "ops", "--json")
    assert "reversed_z_to_view_depth" in {o["op"] for o in json.loads(out)}


def test_evaluate_prints_per_frame_and_total_accuracy(runner: CliRunner) -> None:
    code, out, _ = invoke(runner, *EVALUATE)
    assert code == ExitCode.OK
    for frame in ("frame0000", "frame0012", "frame0024", "TOTAL"):
        assert frame in out
    assert "foliage" in out and "precision" in out


def test_evaluate_json_schema_and_report_file(runner: CliRunner, tmp_path: Path) -> None:
    out_file = tmp_path / "report.json"
    code, out, _ = invoke(runner, *EVALUATE, "--json", "--output", str(out_file))
    assert code == 0
    doc = json.loads(out)
    assert json.loads(out_file.read_text()) == doc
    assert doc["format"] == "gbuftools-report" and doc["format_version"] == 1
    assert set(doc["summary"]) >= {"pixel_accuracy", "mean_iou", "classes"}
    for scores in doc["summary"]["classes"].values():
        assert set(scores) >= {"iou", "dice", "precision", "recall", "tp", "fp", "fn"}
    assert [f["frame"] for f in doc["frames"]] == ["frame0000", "frame0012", "frame0024"]
    assert all({"frame", "pixel_accuracy", "classes"} <= set(f) for f in doc["frames"])
    assert set(doc["timing"]["seconds_per_frame"]) == {"read", "decode", "classify", "score", "write"}
    # Every stage is timed per frame, the record committed to the manifest (--output) too.
    assert all(f["timing"][s] > 0 for f in doc["frames"] for s in doc["timing"]["seconds_per_frame"])
    assert doc["profile"]["id"] == "unreal-gbuffer" and len(doc["profile"]["digest"]) == 64
    assert doc["rules"]["id"] == "sample-scene" and len(doc["rules"]["digest"]) == 64
    assert doc["writer"]["name"] == "gbuftools"
    assert doc["confusion"]["rows"] == "truth" and doc["confusion"]["columns"] == "prediction"
    counts = np.array(doc["confusion"]["counts"])
    assert counts.sum() == sum(np.array(f["confusion"]).sum() for f in doc["frames"]) == 3 * 320 * 180
    assert doc["summary"]["pixel_accuracy"] == pytest.approx(np.trace(counts) / counts.sum())


def test_evaluate_matches_between_the_two_unreal_layouts(runner: CliRunner) -> None:
    """The same scene through raw G-buffer targets and through buffer-visualisation exports."""
    a = json.loads(invoke(runner, *EVALUATE, "--json")[1])
    b = json.loads(invoke(runner, "evaluate", str(BUFFERVIZ), "-p", "unreal-bufferviz", "-r", str(RULES),
                          "--json")[1])
    assert a["confusion"]["counts"] == b["confusion"]["counts"]


def test_evaluate_with_label_images(runner: CliRunner, tmp_path: Path) -> None:
    seg = tmp_path / "seg"
    assert invoke(runner, "segment", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                  "-o", str(seg))[0] == 0
    gt = tmp_path / "gt"
    gt.mkdir()
    for f in ("frame0000", "frame0012", "frame0024"):
        shutil.copy(seg / f"{f}.png", gt / f"{f}.png")
    code, out, _ = invoke(runner, *EVALUATE, "--gt-dir", str(gt), "--json")
    assert code == 0
    doc = json.loads(out)
    # Its own predictions as truth: everything on the diagonal.
    counts = np.array(doc["confusion"]["counts"])
    assert np.array_equal(counts, np.diag(np.diag(counts)))
    assert doc["summary"]["pixel_accuracy"] == 1.0


def test_segment_writes_16bit_labels_previews_and_classes(runner: CliRunner, tmp_path: Path) -> None:
    out = tmp_path / "seg"
    code, _, _ = invoke(runner, "segment", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                        "-o", str(out))
    assert code == 0
    classes = json.loads((out / "classes.json").read_text())
    assert [c["id"] for c in classes["classes"]] == [0, 1, 2, 3]
    data, _ = read_raw(out / "frame0000.png")
    assert next(iter(data.values())).dtype == np.uint16
    labels = read_label_image(out / "frame0000.png")
    assert set(np.unique(labels)) <= {0, 1, 2, 3} and (labels == 1).sum() > 1000
    preview, _ = read_raw(out / "frame0000_preview.png")
    assert len(preview) == 3 and next(iter(preview.values())).shape == (180, 320)
    assert not list(out.glob(".*tmp*"))


def test_decode_writes_canonical_exr(runner: CliRunner, tmp_path: Path) -> None:
    out = tmp_path / "dec"
    code, _, _ = invoke(runner, "decode", str(GBUFFER), "-p", "unreal-gbuffer", "-o", str(out))
    assert code == 0
    f = OpenEXR.File(str(out / "frame0000.exr"), separate_channels=True)
    ch = f.parts[0].channels
    assert {"roughness", "metallic", "specular", "depth", "base_color.R", "base_color.G", "base_color.B",
            "normal.X", "normal.Y", "normal.Z", "stencil", "shading_model", "valid"} <= set(ch)
    assert ch["stencil"].pixels.dtype == np.uint32 and ch["roughness"].pixels.dtype == np.float32
    frame = next(iter(open_capture(GBUFFER, load_profile("unreal-gbuffer"))))
    assert np.array_equal(ch["roughness"].pixels, frame.channels["roughness"])
    assert np.array_equal(ch["normal.Z"].pixels, frame.channels["normal"][..., 2])
    assert np.array_equal(ch["valid"].pixels.astype(bool), frame.valid)


def test_camera_override_changes_depth(runner: CliRunner, tmp_path: Path) -> None:
    out10, out20 = tmp_path / "a", tmp_path / "b"
    assert invoke(runner, "decode", str(GBUFFER), "-p", "unreal-gbuffer", "-o", str(out10))[0] == 0
    assert invoke(runner, "decode", str(GBUFFER), "-p", "unreal-gbuffer", "--camera", "near=20",
                  "-o", str(out20))[0] == 0
    d10 = OpenEXR.File(str(out10 / "frame0000.exr"), separate_channels=True).parts[0].channels["depth"].pixels
    d20 = OpenEXR.File(str(out20 / "frame0000.exr"), separate_channels=True).parts[0].channels["depth"].pixels
    finite = np.isfinite(d10)
    assert np.allclose(d20[finite], 2 * d10[finite], rtol=1e-6)


def test_profile_option_from_the_command_line(runner: CliRunner, tmp_path: Path) -> None:
    code, _, err = invoke(runner, "decode", str(GBUFFER), "-p", "unreal-gbuffer", "--option",
                          "gbufferc_alpha=a0", "-o", str(tmp_path / "x"))
    assert code == ExitCode.BAD_INPUT and "did you mean 'ao'" in err


def test_inspect_reports_targets_ranges_and_checks(runner: CliRunner) -> None:
    code, out, _ = invoke(runner, "inspect", str(GBUFFER), "--json", "--check")
    assert code == 0
    doc = json.loads(out)
    assert doc["profile"]["id"] == "unreal-gbuffer"
    first = doc["frames"][0]
    assert set(first["targets"]) >= {"GBufferA", "GBufferB", "GBufferC", "SceneDepth", "CustomStencil"}
    assert first["targets"]["GBufferB"]["channels"]["A"]["nan"] == 0
    assert first["checks"] == []
    code, out, _ = invoke(runner, "inspect", str(BUFFERVIZ))
    assert code == 0 and "unreal-bufferviz" in out


# The suite turns warnings into errors; a command's are log lines, as a user sees them.
@pytest.mark.filterwarnings("always::gbuftools.errors.LossyCompressionWarning")
@pytest.mark.parametrize("command", [["inspect"], ["inspect", "--check"], ["evaluate", "--rules", str(RULES)]],
                         ids=["inspect", "inspect-check", "evaluate"])
def test_inspect_and_evaluate_warn_of_a_lossy_codec_naming_file_and_codec(runner: CliRunner, tmp_path: Path,
                                                                          command: list[str]) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(GBUFFER, capture)
    depth = capture / "frame0000" / "SceneDepth.exr"
    part = OpenEXR.File(str(depth), separate_channels=True).parts[0]
    OpenEXR.File({"compression": OpenEXR.DWAA_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {name: ch.pixels for name, ch in part.channels.items()}).write(str(depth))
    code, _, err = invoke(runner, command[0], str(capture), "--profile", "unreal-gbuffer", *command[1:])
    assert code == ExitCode.OK, err
    assert f"{depth}: lossy EXR compression (DWAA) shifts material values" in err
    assert err.count("lossy EXR compression") == 1


def test_inspect_with_no_matching_profile_lists_candidates(runner: CliRunner, tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("nothing here")
    code, _, err = invoke(runner, "inspect", str(tmp_path))
    assert code == ExitCode.BAD_INPUT
    assert "unreal-gbuffer" in err and "unreal-bufferviz" in err


def test_internal_errors_exit_4_with_a_request_to_report(runner: CliRunner, monkeypatch: pytest.MonkeyPatch) -> None:
    import gbuftools.pipeline as mod

    def boom(*_: object, **__: object) -> None:
        raise ZeroDivisionError("simulated bug")

    # The command imports evaluate_dir from the pipeline when it runs.
    monkeypatch.setattr(mod, "evaluate_dir", boom)
    code, _, err = invoke(runner, *EVALUATE)
    assert code == ExitCode.INTERNAL and "please report" in err and "Traceback" not in err


def test_usage_error_exits_2(runner: CliRunner) -> None:
    assert invoke(runner, "evaluate", str(GBUFFER))[0] == ExitCode.USAGE
    assert invoke(runner, "no-such-command")[0] == ExitCode.USAGE


def test_ignore_in_eval_and_absent_classes_are_null(runner: CliRunner, tmp_path: Path) -> None:
    rules = tmp_path / "r.toml"
    crate = 'name = "crate"\nid = 3'
    water = '\n[[classes]]\nname = "water"\nid = 9\nboxes = [{ metallic = [0.2, 0.3], roughness = [0.0, 0.01] }]\n'
    rules.write_text(RULES.read_text().replace(crate, crate + "\nignore_in_eval = true") + water)
    doc = json.loads(invoke(runner, "evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(rules),
                            "--json")[1])
    water = doc["summary"]["classes"]["water"]
    assert water["iou"] is None and water["precision"] is None and water["recall"] is None
    assert doc["summary"]["ignored_pixels"] > 0
    names = load_rules(rules)
    assert len(names.classes) == 4
    ious = [doc["summary"]["classes"][n]["iou"] for n in ("foliage", "metal")]
    assert doc["summary"]["mean_iou"] == pytest.approx(sum(ious) / 2)
