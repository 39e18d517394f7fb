"""Outputs are committed frame by frame, never replaced silently, and write errors exit 3 with the path."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from gbuftools.cli import cli
from gbuftools.io import write_image
from gbuftools.manifest import MANIFEST

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.stderr


def test_fail_fast_keeps_the_frames_before_the_failing_one_and_resume_finishes(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(GBUFFER, capture)
    good = (capture / "frame0024" / "GBufferB.png").read_bytes()
    (capture / "frame0024" / "GBufferB.png").write_bytes(b"")
    for command, first in ((["decode"], ["frame0000.exr", "frame0012.exr"]),
                           (["segment", "-r", str(RULES)], ["frame0000.png", "frame0000_preview.png",
                                                            "frame0012.png", "frame0012_preview.png"])):
        out = tmp_path / command[0]
        args = [command[0], str(capture), "-p", "unreal-gbuffer", *command[1:], "-o", str(out)]
        code, err = run(*args, "--fail-fast")
        assert code == 3 and "GBufferB.png" in err
        # Frames are committed one by one: those before the failure are complete and recorded,
        # nothing of the failing frame appears and no staging folder is left.
        assert sorted(p.name for p in out.iterdir()) == sorted([*first, MANIFEST])
        doc = json.loads((out / MANIFEST).read_text())
        assert [f["frame"] for f in doc["frames"]] == ["frame0000", "frame0012"] and not doc["complete"]
        (capture / "frame0024" / "GBufferB.png").write_bytes(good)
        code, err = run("-v", *args, "--resume")
        assert code == 0, err
        assert "2 of 3 frame(s) are done and unchanged and are kept; 1 to do" in err
        assert json.loads((out / MANIFEST).read_text())["complete"]
        (capture / "frame0024" / "GBufferB.png").write_bytes(b"")


def test_a_failing_frame_is_skipped_and_the_others_written(tmp_path: Path) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(GBUFFER, capture)
    (capture / "frame0012" / "GBufferB.png").write_bytes(b"")
    for command, expected in ((["decode"], ["frame0000.exr", "frame0024.exr"]),
                              (["segment", "-r", str(RULES)], ["classes.json", "frame0000.png", "frame0000_preview.png",
                                                               "frame0024.png", "frame0024_preview.png"])):
        out = tmp_path / command[0]
        code, err = run(command[0], str(capture), "-p", "unreal-gbuffer", *command[1:], "-o", str(out))
        assert code == 5 and "frame0012" in err and "GBufferB.png" in err and "1 of 3 frame(s) failed" in err
        assert sorted(p.name for p in out.iterdir()) == sorted([*expected, MANIFEST])
        statuses = {f["frame"]: f["status"] for f in json.loads((out / MANIFEST).read_text())["frames"]}
        assert statuses == {"frame0000": "done", "frame0012": "failed", "frame0024": "done"}


def test_evaluate_report_is_not_replaced_without_overwrite(tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    report.write_text("keep me")
    base = ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES), "-o", str(report)]
    code, err = run(*base)
    assert code == 3 and "--overwrite" in err and report.read_text() == "keep me"
    code, _ = run(*base, "--overwrite")
    assert code == 0 and report.read_text().startswith("{")


def test_unwritable_outputs_exit_3_naming_the_path(tmp_path: Path) -> None:
    code, err = run("evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                    "-o", str(tmp_path / "missing" / "r.json"))
    assert code == 3 and "missing" in err and "Traceback" not in err
    blocker = tmp_path / "afile"
    blocker.write_text("")
    code, err = run("segment", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                    "-o", str(blocker / "sub"))
    assert code == 3 and "afile" in err


def test_label_images_with_sparse_ids_and_an_ignore_label(tmp_path: Path) -> None:
    rules = tmp_path / "r.toml"
    rules.write_text(RULES.read_text().replace("id = 1\n", "id = 700\n", 1).replace(
        'id = "sample-scene"', 'id = "sparse"\nignore_id = 999'))
    seg = tmp_path / "seg"
    assert run("segment", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(rules), "-o", str(seg))[0] == 0
    gt = tmp_path / "gt"
    gt.mkdir()
    from gbuftools.io import read_label_image

    for frame in ("frame0000", "frame0012", "frame0024"):
        labels = read_label_image(seg / f"{frame}.png").astype(np.uint16)
        assert 700 in labels
        labels[:10, :] = 999  # a void band, to be ignored
        labels[10:20, :] = 0  # a band of truth "unlabelled", where foliage may be predicted
        write_image(gt / f"{frame}.png", labels)
    result = CliRunner().invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(rules),
                                      "--gt-dir", str(gt), "--json"])
    assert result.exit_code == 0, result.stderr
    import json

    doc = json.loads(result.stdout)
    assert doc["summary"]["ignored_pixels"] == 3 * 10 * 320
    assert doc["summary"]["classes"]["foliage"]["id"] == 700
    assert doc["summary"]["pixels"] == 3 * (180 - 10) * 320
