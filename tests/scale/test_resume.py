"""--resume keeps exactly the frames done and unchanged, redoes the rest, and refuses another run's manifest."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from gbuftools.errors import OutputExistsError
from gbuftools.manifest import JOURNAL, MANIFEST, Journal, load_state, make_settings, read_journal
from gbuftools.pipeline import decode_dir, segment_dir
from gbuftools.profiles import load_profile
from gbuftools.rules import load_rules
from tests.scale.resume_support import (
    RULES,
    assert_clean,
    evaluate_args,
    invoke,
    make_capture,
    segment_args,
    snapshot,
    strip_timing,
)

FRAMES = 6


@pytest.fixture
def capture(tmp_path: Path) -> Path:
    return make_capture(tmp_path / "cap", FRAMES)


def _inodes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_ino for p in out.iterdir() if p.suffix == ".png"}


def test_a_second_resume_redoes_nothing_and_a_touched_file_is_kept_by_its_hash(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "seg"
    code, err = invoke(segment_args(capture, out))
    assert code == 0, err
    before, inodes = snapshot(out), _inodes(out)
    code, err = invoke(["-v", *segment_args(capture, out, "--resume")])
    assert code == 0, err
    assert f"{FRAMES} of {FRAMES} frame(s) are done and unchanged and are kept; 0 to do" in err
    assert _inodes(out) == inodes and snapshot(out) == before  # not one label map rewritten
    assert_clean(out)

    # Same bytes, new mtime: kept (the content hash is equal), and the new mtime is recorded.
    touched = capture / "f002" / "GBufferB.png"
    os.utime(touched, ns=(touched.stat().st_atime_ns, touched.stat().st_mtime_ns + 5_000_000_000))
    code, err = invoke(["-v", *segment_args(capture, out, "--resume")])
    assert code == 0 and "0 to do" in err, err
    assert _inodes(out) == inodes
    record = load_state(out / MANIFEST, out / JOURNAL).frames["f002"]  # type: ignore[union-attr]
    assert record["inputs"]["f002/GBufferB.png"]["mtime_ns"] == touched.stat().st_mtime_ns


def test_changed_input_or_damaged_output_redoes_just_that_frame(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "seg"
    assert invoke(segment_args(capture, out))[0] == 0
    inodes = _inodes(out)
    # f001 gets another frame's G-buffer (new content); f004's label map is truncated.
    shutil.copy(capture / "f000" / "GBufferB.png", capture / "f001" / "GBufferB.png")
    damaged = out / "f004.png"
    damaged.write_bytes(damaged.read_bytes()[:50])
    code, err = invoke(["-v", *segment_args(capture, out, "--resume")])
    assert code == 0, err
    assert f"{FRAMES - 2} of {FRAMES} frame(s) are done and unchanged and are kept; 2 to do" in err
    now = _inodes(out)
    redone = sorted(n for n in now if now[n] != inodes[n])
    assert redone == ["f001.png", "f001_preview.png", "f004.png", "f004_preview.png"]
    # The redone frames equal a fresh run over the changed capture.
    fresh = tmp_path / "fresh"
    assert invoke(segment_args(capture, fresh))[0] == 0
    assert snapshot(out) == snapshot(fresh)


def test_a_frame_gone_from_the_capture_leaves_the_manifest_and_its_files_go(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "seg"
    assert invoke(segment_args(capture, out))[0] == 0
    shutil.rmtree(capture / "f005")
    code, err = invoke(["-v", *segment_args(capture, out, "--resume")])
    assert code == 0, err
    assert "frame f005 is gone from the capture" in err
    assert not (out / "f005.png").exists() and not (out / "f005_preview.png").exists()
    doc = json.loads((out / MANIFEST).read_text())
    assert [f["frame"] for f in doc["frames"]] == [f"f{i:03d}" for i in range(5)]
    fresh = tmp_path / "fresh"
    assert invoke(segment_args(capture, fresh))[0] == 0
    assert snapshot(out) == snapshot(fresh)


def test_another_runs_settings_are_refused_naming_what_differs(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "seg"
    assert invoke(segment_args(capture, out))[0] == 0
    rules = tmp_path / "other.toml"
    rules.write_text(RULES.read_text().replace('id = "sample-scene"', 'id = "other-scene"'))
    before = snapshot(out)
    code, err = invoke(["segment", str(capture), "-p", "unreal-gbuffer", "-r", str(rules), "-o", str(out),
                        "--resume"])
    assert code == 3 and "cannot resume" in err and "rules sample-scene" in err and "other-scene" in err, err
    assert "--overwrite" in err
    code, err = invoke(segment_args(capture, out, "--resume", "--camera", "near=20"))
    assert code == 3 and "options camera" in err and "near" in err, err
    code, err = invoke(segment_args(capture, out, "--resume", "--overwrite"))
    assert code == 2 and "exclude each other" in err, err
    code, err = invoke(segment_args(capture, out))
    assert code == 3 and "exist already" in err and "--resume" in err, err
    assert snapshot(out) == before


def test_another_version_is_refused(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "dec"
    profile = load_profile("unreal-gbuffer")
    decode_dir(capture, out, profile=profile)
    doc = json.loads((out / MANIFEST).read_text())
    doc["settings"]["gbuftools"] = "0.0.1"
    (out / MANIFEST).write_text(json.dumps(doc))
    with pytest.raises(OutputExistsError, match=r"gbuftools version 0\.0\.1 \(now .*\).*--overwrite"):
        decode_dir(capture, out, profile=profile, resume=True)
    written = decode_dir(capture, out, profile=profile, overwrite=True)
    assert len(written) == FRAMES and written.kept == ()


def test_a_torn_journal_line_is_ignored_and_its_frame_redone(capture: Path, tmp_path: Path) -> None:
    """What SIGKILL can leave: a journal whose last record is half written."""
    out = tmp_path / "seg"
    profile, rules = load_profile("unreal-gbuffer"), load_rules(RULES)
    segment_dir(capture, out, profile=profile, rules=rules)
    doc = json.loads((out / MANIFEST).read_text())
    records = doc["frames"]
    # Rebuild the state of a run killed while recording f003: manifest without frames, a journal
    # holding f000..f002 and a torn f003 line.
    doc["frames"], doc["complete"] = [], False
    (out / MANIFEST).write_text(json.dumps(doc))
    journal = Journal(out / JOURNAL, make_settings("segment", profile=profile, rules=rules,
                                                   options={"camera": {}}))
    for record in records[:3]:
        journal.append(record)
    journal.close()
    with (out / JOURNAL).open("ab") as f:
        f.write(json.dumps(records[3]).encode()[:40])
    header, read = read_journal(out / JOURNAL)
    assert header is not None and [r["frame"] for r in read] == ["f000", "f001", "f002"]
    written = segment_dir(capture, out, profile=profile, rules=rules, resume=True)
    assert written.kept == ("f000", "f001", "f002") and written.redone == ("f003", "f004", "f005")
    assert strip_timing(json.loads((out / MANIFEST).read_text())["frames"]) == strip_timing(records)
    assert_clean(out)


def test_evaluate_resume_needs_output_and_keeps_scored_frames(capture: Path, tmp_path: Path) -> None:
    code, err = invoke(["evaluate", str(capture), "-p", "unreal-gbuffer", "-r", str(RULES), "--resume"])
    assert code == 2 and "--resume needs --output" in err, err
    report = tmp_path / "r.json"
    code, err = invoke(evaluate_args(capture, report))
    assert code == 0, err
    first = json.loads(report.read_text())
    assert json.loads((tmp_path / f"r.{MANIFEST}").read_text())["summary"]["done"] == FRAMES
    code, err = invoke(["-v", *evaluate_args(capture, report, "--resume")])
    assert code == 0 and f"{FRAMES} of {FRAMES} frame(s) are done and unchanged and are kept" in err, err
    assert strip_timing(json.loads(report.read_text())) == strip_timing(first)
    # Scoring kept from the manifest: the per-frame timings are the first run's, exactly.
    assert json.loads(report.read_text())["frames"] == first["frames"]
    code, err = invoke(evaluate_args(capture, report))
    assert code == 3 and "exists already" in err, err


def test_an_input_replaced_while_its_frame_ran_is_recorded_so_that_resume_redoes_it(capture: Path) -> None:
    from gbuftools.manifest import inputs_unchanged
    from gbuftools.pipeline import _frame_inputs, _input_facts, _stamps, _unless_changed, open_capture

    cap = open_capture(capture, "unreal-gbuffer")
    frame = cap.frames[1]
    before = _stamps(cap, frame, None)
    assert _unless_changed(cap, frame, None, before, _input_facts(cap, cap, frame)) == _input_facts(cap, cap, frame)
    # An rsync replaces a target by rename after the frame was read: the facts taken now are
    # the new file's, the outputs the old one's.
    target = frame.files["GBufferB"]
    replacement = target.with_name("incoming.png")
    shutil.copy2(capture / "f000" / "GBufferB.png", replacement)
    replacement.replace(target)
    facts = _unless_changed(cap, frame, None, before, _input_facts(cap, cap, frame))
    assert all(f["mtime_ns"] == -1 for f in facts.values())
    assert inputs_unchanged(facts, cap.path, _frame_inputs(cap, frame)) is None


def test_a_recorded_input_known_only_after_decoding_is_checked_too(tmp_path: Path) -> None:
    # A Cryptomatte sidecar manifest is recorded from the decoded frame; the resume check,
    # which lists a frame's inputs before decoding, must still see it change.
    from gbuftools.manifest import input_facts, inputs_unchanged

    (tmp_path / "f").mkdir()
    target, sidecar = tmp_path / "f" / "render.exr", tmp_path / "f" / "manifest.json"
    target.write_bytes(b"pixels")
    sidecar.write_text('{"Cube": "0000abcd"}')
    recorded = input_facts(tmp_path, [target, sidecar])
    assert inputs_unchanged(recorded, tmp_path, [target]) is not None
    sidecar.write_text('{"Cube": "0000abce"}')
    os.utime(sidecar, ns=(0, 0))
    assert inputs_unchanged(recorded, tmp_path, [target]) is None
    # A new input the record does not know is a change as well.
    assert inputs_unchanged(input_facts(tmp_path, [target]), tmp_path, [target, sidecar]) is None


def test_a_run_leaves_the_staging_folder_of_a_live_run_alone_and_clears_a_dead_one(tmp_path: Path) -> None:
    import socket
    import subprocess
    import sys

    from gbuftools.manifest import STAGING_PREFIX, remove_stale, staging_name

    out = tmp_path / "out"
    out.mkdir()
    live = out / staging_name()  # this process: a run going on in this output folder
    dead_pid = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True, check=True).stdout.strip()
    dead = out / f"{STAGING_PREFIX}{socket.gethostname()}-{dead_pid}-0000abcd"
    old_style = out / f"{STAGING_PREFIX}0000abcd"
    for folder in (live, dead, old_style):
        folder.mkdir()
        (folder / "f000.png").write_bytes(b"partial")
    remove_stale(out)
    assert live.is_dir() and not dead.exists() and not old_style.exists()
