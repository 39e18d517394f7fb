"""Runs over fsspec URLs: a capture at memory:// or dir:// gives the report and files of its local
copy, outputs at memory:// are byte-identical to local ones, and bad URLs exit as documented.

Real file systems only: fsspec's process-wide memory file system (one process, so CLI runs use
--jobs 1) and its ``dir`` file system over a local folder, which worker processes share.
"""

from __future__ import annotations

import errno
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import fsspec
import numpy as np
import pytest
from click.testing import CliRunner

from gbuftools.cli import cli
from gbuftools.errors import CaptureError
from gbuftools.io import read_image_file, write_exr, write_image
from gbuftools.manifest import MANIFEST, Interrupted
from gbuftools.pipeline import decode_dir, evaluate_dir, segment_dir
from gbuftools.profiles import load_profile
from gbuftools.rules import load_rules
from gbuftools.sample_dumps import DUMPS, write_truth_labels
from tests.remote_support import MemoryUnder, upload_tree

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
PROFILE = ["-p", "unreal-gbuffer"]


def remote_files(url: str) -> dict[str, bytes]:
    fs, root = fsspec.core.url_to_fs(url)
    return {p[len(root) + 1:]: fs.cat_file(p) for p in fs.find(root)}


def local_files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def comparable(doc: dict[str, Any]) -> dict[str, Any]:
    """A report or manifest without what differs between a local and a URL run of one capture:
    timings, the capture's name, and input versions (mtime vs the store's token)."""
    doc = json.loads(json.dumps(doc))
    doc.pop("timing", None)
    doc.pop("summary", None)
    doc.pop("capture", None)
    doc.get("inputs", {}).pop("capture", None)
    for frame in doc["frames"]:
        frame.pop("timing", None)
        frame.pop("seconds", None)
        frame.get("result", {}).pop("timing", None)
        for facts in frame.get("inputs", {}).values():
            facts.pop("mtime_ns", None)
            facts.pop("version", None)
    return doc


def invoke(*args: str) -> Any:
    return CliRunner().invoke(cli, list(args))


def test_cli_evaluate_of_a_memory_capture_equals_the_local_report(tmp_path: Path, memory: str) -> None:
    upload_tree(GBUFFER, f"{memory}/cap")
    local = invoke("evaluate", str(GBUFFER), *PROFILE, "-r", str(RULES), "--jobs", "1", "-o", str(tmp_path / "r.json"))
    assert local.exit_code == 0, local.stderr
    remote = invoke("evaluate", f"{memory}/cap", *PROFILE, "-r", str(RULES), "--jobs", "1",
                    "-o", f"{memory}/out/r.json", "--html", str(tmp_path / "r.html"))
    assert remote.exit_code == 0, remote.stderr
    # The HTML report's worst frames are re-read (and re-scored) from the URL capture: their pictures.
    assert (tmp_path / "r.html").read_text().count("data:image/png") >= 3
    published = remote_files(f"{memory}/out")
    assert sorted(published) == ["r.gbuf-manifest.json", "r.json"]
    report = json.loads(published["r.json"])
    assert report["inputs"]["capture"] == f"{memory}/cap"
    assert comparable(report) == comparable(json.loads((tmp_path / "r.json").read_text()))
    manifest = json.loads(published["r.gbuf-manifest.json"])
    assert manifest["complete"] and manifest["capture"] == f"{memory}/cap"
    assert comparable(manifest) == comparable(json.loads((tmp_path / f"r.{MANIFEST}").read_text()))
    # The store's version of each input is recorded, to tell on resume whether it changed.
    assert all(f["version"] for r in manifest["frames"] for f in r["inputs"].values())
    again = invoke("evaluate", f"{memory}/cap", *PROFILE, "-r", str(RULES), "--jobs", "1", "-o", f"{memory}/out/r.json")
    assert again.exit_code == 3 and f"{memory}/out/r.json: exists already" in again.stderr
    # --jobs 2 on a memory:// capture, which worker processes could not see, reads it in this process.
    resumed = invoke("-v", "evaluate", f"{memory}/cap", *PROFILE, "-r", str(RULES), "--jobs", "2",
                     "-o", f"{memory}/out/r.json", "--overwrite")
    assert resumed.exit_code == 0, resumed.stderr
    assert "a memory:// capture lives in this process only" in resumed.stderr
    assert comparable(json.loads(remote_files(f"{memory}/out")["r.json"])) == comparable(report)
    resumed = invoke("-v", "evaluate", f"{memory}/cap", *PROFILE, "-r", str(RULES), "--jobs", "1",
                     "-o", f"{memory}/out/r.json", "--resume")
    assert resumed.exit_code == 0, resumed.stderr
    assert "3 of 3 frame(s) are done and unchanged and are kept" in resumed.stderr
    assert comparable(json.loads(remote_files(f"{memory}/out")["r.json"])) == comparable(report)


@pytest.mark.parametrize("command", [["decode"], ["segment", "-r", str(RULES)]], ids=["decode", "segment"])
def test_cli_outputs_at_a_url_are_byte_identical_to_local_ones(command: list[str], tmp_path: Path,
                                                               memory: str) -> None:
    upload_tree(GBUFFER, f"{memory}/cap")
    local = invoke(command[0], str(GBUFFER), *PROFILE, *command[1:], "--jobs", "1", "-o", str(tmp_path / "out"))
    assert local.exit_code == 0, local.stderr
    remote = invoke(command[0], f"{memory}/cap", *PROFILE, *command[1:], "--jobs", "1", "-o", f"{memory}/out")
    assert remote.exit_code == 0, remote.stderr
    want, got = local_files(tmp_path / "out"), remote_files(f"{memory}/out")
    assert sorted(got) == sorted(want) and len(want) > 3
    assert {n: b for n, b in got.items() if n != MANIFEST} == {n: b for n, b in want.items() if n != MANIFEST}
    assert comparable(json.loads(got[MANIFEST])) == comparable(json.loads(want[MANIFEST]))
    # No temporary upload is left beside the outputs.
    assert not [n for n in got if n.startswith(".")]
    refused = invoke(command[0], f"{memory}/cap", *PROFILE, *command[1:], "-o", f"{memory}/out")
    assert refused.exit_code == 3 and f"{memory}/out: " in refused.stderr and "--overwrite" in refused.stderr
    resumed = invoke("-v", command[0], f"{memory}/cap", *PROFILE, *command[1:], "--jobs", "1", "-o", f"{memory}/out",
                     "--resume")
    assert resumed.exit_code == 0, resumed.stderr
    assert "3 of 3 frame(s) are done and unchanged and are kept; 0 to do" in resumed.stderr
    replaced = invoke(command[0], f"{memory}/cap", *PROFILE, *command[1:], "--jobs", "1", "-o", f"{memory}/out",
                      "--overwrite")
    assert replaced.exit_code == 0, replaced.stderr
    assert {n: b for n, b in remote_files(f"{memory}/out").items() if n != MANIFEST} == \
        {n: b for n, b in want.items() if n != MANIFEST}


def test_a_dir_capture_read_by_two_workers_equals_a_local_run(tmp_path: Path) -> None:
    # dir:// over a local folder is a remote file system to gbuftools (not LocalFileSystem),
    # shared by the spawned workers, which get the storage options in the pickled capture.
    shutil.copytree(GBUFFER, tmp_path / "store" / "cap")
    options = {"path": str(tmp_path / "store"), "target_protocol": "file"}
    prof, rules = load_profile("unreal-gbuffer"), load_rules(RULES)
    local = segment_dir(GBUFFER, tmp_path / "local", profile=prof, rules=rules)
    remote = segment_dir("dir://cap", tmp_path / "remote", profile=prof, rules=rules, jobs=2,
                         storage_options=options)
    assert [p.name for p in remote] == [p.name for p in local]
    assert {n: b for n, b in local_files(tmp_path / "remote").items() if n != MANIFEST} == \
        {n: b for n, b in local_files(tmp_path / "local").items() if n != MANIFEST}
    one = evaluate_dir(GBUFFER, profile=prof, rules=rules, jobs=1)
    two = evaluate_dir("dir://cap", profile=prof, rules=rules, jobs=2, storage_options=options)
    assert comparable(two.to_dict()) == comparable(one.to_dict())
    assert not list((tmp_path / "remote").glob(".gbuf-*"))


def test_resume_of_a_url_capture_keeps_unchanged_frames_by_the_listing(tmp_path: Path, memory: str) -> None:
    upload_tree(GBUFFER, f"{memory}/cap")
    prof = load_profile("unreal-gbuffer")
    first = decode_dir(f"{memory}/cap", tmp_path / "out", profile=prof)
    assert len(first.redone) == 3
    again = decode_dir(f"{memory}/cap", tmp_path / "out", profile=prof, resume=True)
    assert again.kept == ("frame0000", "frame0012", "frame0024") and not again.redone
    # A new version of one input (same bytes re-uploaded: a new version token) redoes that frame only.
    fs, root = fsspec.core.url_to_fs(f"{memory}/cap")
    name = f"{root}/frame0012/GBufferB.png"
    fs.pipe_file(name, fs.cat_file(name))
    third = decode_dir(f"{memory}/cap", tmp_path / "out", profile=prof, resume=True)
    assert third.redone == ("frame0012",) and len(third.kept) == 2


def test_a_url_output_killed_mid_run_is_finished_by_resume(tmp_path: Path, memory: str,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """What a SIGKILL leaves at a URL output is the store's content at that instant: the test takes
    that snapshot after frame 2's commit, puts it in a fresh folder, and resumes from it there."""
    monkeypatch.setattr("gbuftools.pipeline.CHECKPOINT_SECONDS", 0.0)  # a journal segment per frame
    upload_tree(GBUFFER, f"{memory}/cap")
    prof, rules = load_profile("unreal-gbuffer"), load_rules(RULES)
    snapshot: dict[str, bytes] = {}

    def kill_after_two(frame_id: str) -> None:
        if frame_id == "frame0012":
            snapshot.update(remote_files(f"{memory}/out"))

    segment_dir(f"{memory}/cap", f"{memory}/out", profile=prof, rules=rules, progress=kill_after_two)
    # At the kill: two frames published and journaled in segments, the manifest as at the start.
    assert sorted(snapshot) == [".gbuf-journal.jsonl.000001", ".gbuf-journal.jsonl.000002", "frame0000.png",
                                "frame0000_preview.png", "frame0012.png", "frame0012_preview.png", MANIFEST]
    assert json.loads(snapshot[MANIFEST])["frames"] == []
    fs, root = fsspec.core.url_to_fs(f"{memory}/killed")
    for name, data in snapshot.items():
        fs.pipe_file(f"{root}/{name}", data)
    resumed = segment_dir(f"{memory}/cap", f"{memory}/killed", profile=prof, rules=rules, resume=True)
    assert resumed.kept == ("frame0000", "frame0012") and resumed.redone == ("frame0024",)
    done = remote_files(f"{memory}/killed")
    uninterrupted = remote_files(f"{memory}/out")
    # Segments are folded into the manifest and removed; every file equals the uninterrupted run's.
    assert sorted(done) == sorted(uninterrupted) and not [n for n in done if n.startswith(".")]
    assert {n: b for n, b in done.items() if n != MANIFEST} == {n: b for n, b in uninterrupted.items() if n != MANIFEST}
    assert comparable(json.loads(done[MANIFEST])) == comparable(json.loads(uninterrupted[MANIFEST]))
    # A changed output at the URL is redone on resume (checked by its content hash, streamed).
    fs.pipe_file(f"{root}/frame0000.png", b"not a png")
    again = segment_dir(f"{memory}/cap", f"{memory}/killed", profile=prof, rules=rules, resume=True)
    assert again.redone == ("frame0000",)
    assert remote_files(f"{memory}/killed")["frame0000.png"] == uninterrupted["frame0000.png"]


def test_a_stopped_run_publishes_its_manifest(memory: str) -> None:
    upload_tree(GBUFFER, f"{memory}/cap")
    seen: list[str] = []

    def stop_after_one(frame_id: str) -> None:
        seen.append(frame_id)
        raise Interrupted(15)

    with pytest.raises(Interrupted):
        decode_dir(f"{memory}/cap", f"{memory}/out", profile=load_profile("unreal-gbuffer"), progress=stop_after_one)
    got = remote_files(f"{memory}/out")
    assert sorted(got) == ["frame0000.exr", MANIFEST]
    manifest = json.loads(got[MANIFEST])
    assert not manifest["complete"] and [r["frame"] for r in manifest["frames"]] == ["frame0000"]


def test_a_corrupt_frame_of_a_url_capture_fails_alone_naming_its_url(tmp_path: Path, memory: str) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(GBUFFER, capture)
    broken = capture / "frame0012" / "GBufferB.png"
    broken.write_bytes(broken.read_bytes()[:100])
    upload_tree(capture, f"{memory}/cap")
    result = invoke("decode", f"{memory}/cap", *PROFILE, "--jobs", "1", "-o", str(tmp_path / "out"))
    assert result.exit_code == 5, result.stderr
    assert f"{memory}/cap/frame0012/GBufferB.png" in result.stderr
    assert "gbuf-fetch-" not in result.stderr
    assert sorted(p.name for p in (tmp_path / "out").glob("*.exr")) == ["frame0000.exr", "frame0024.exr"]


def test_bad_urls_exit_3_naming_the_url(tmp_path: Path, memory: str, monkeypatch: pytest.MonkeyPatch) -> None:
    missing = invoke("evaluate", f"{memory}/nothing", *PROFILE, "-r", str(RULES))
    assert missing.exit_code == 3 and f"{memory}/nothing: capture folder not found" in missing.stderr
    unknown = invoke("decode", "nosuchproto://bucket/cap", *PROFILE, "-o", str(tmp_path / "out"))
    assert unknown.exit_code == 3 and "nosuchproto://bucket/cap: unknown protocol" in unknown.stderr
    upload_tree(GBUFFER, f"{memory}/cap")
    bad_out = invoke("decode", f"{memory}/cap", *PROFILE, "-o", "nosuchproto://bucket/out")
    assert bad_out.exit_code == 3 and "nosuchproto://bucket/out: unknown protocol" in bad_out.stderr
    scheduled = invoke("decode", f"{memory}/cap", *PROFILE, "-o", f"{memory}/out", "--scheduler", "tcp://127.0.0.1:1")
    assert scheduled.exit_code == 3 and f"{memory}/out: a memory:// output lives in this process only" in \
        scheduled.stderr
    # Options that take local paths only refuse a URL rather than make a folder named "memory:".
    for args in (["preview", str(GBUFFER), *PROFILE, "-r", str(RULES), "--gt-dir", f"{memory}/gt",
                  "-o", str(tmp_path / "sheet.png")],
                 ["preview", str(GBUFFER), *PROFILE, "-r", str(RULES), "-o", f"{memory}/sheet.png"]):
        refused = invoke(*args)
        assert refused.exit_code == 2 and f"{memory}/" in refused.stderr and "must be a local path" in refused.stderr
    assert not Path("memory:").exists()
    # A file:// URL is the local folder it names.
    local = invoke("decode", GBUFFER.as_uri(), *PROFILE, "--jobs", "1", "-o", (tmp_path / "f").as_uri())
    assert local.exit_code == 0, local.stderr
    assert (tmp_path / "f" / "frame0000.exr").is_file()
    # Without fsspec installed (an import that fails, as it would), a URL says what to install.
    monkeypatch.setitem(sys.modules, "fsspec", None)
    monkeypatch.setitem(sys.modules, "fsspec.core", None)
    absent = invoke("evaluate", "s3://bucket/cap", *PROFILE, "-r", str(RULES))
    assert absent.exit_code == 3, absent.stderr
    assert "s3://bucket/cap: reading and writing URLs needs fsspec" in absent.stderr
    assert "pip install 'gbuftools[remote]' s3fs" in absent.stderr


def test_inspect_and_export_read_a_url_capture(tmp_path: Path, memory: str) -> None:
    upload_tree(GBUFFER, f"{memory}/cap")
    local = invoke("inspect", str(GBUFFER), "--json", "--check")
    remote = invoke("inspect", f"{memory}/cap", "--json", "--check")
    assert local.exit_code == 0 and remote.exit_code == 0, remote.stderr
    want, got = json.loads(local.stdout), json.loads(remote.stdout)
    assert got["capture"] == f"{memory}/cap"
    assert got["frames"][0]["targets"]["GBufferB"]["file"] == f"{memory}/cap/frame0000/GBufferB.png"
    for doc in (want, got):
        doc.pop("capture")
        for frame in doc["frames"]:
            for target in frame["targets"].values():
                target.pop("file")
    assert got == want
    for name, capture in (("local", str(GBUFFER)), ("remote", f"{memory}/cap")):
        result = invoke("export", capture, *PROFILE, "-r", str(RULES), "-f", "ids,coco", "--jobs", "1",
                        "-o", str(tmp_path / name))
        assert result.exit_code == 0, result.stderr
    exported = {n: local_files(tmp_path / n) for n in ("local", "remote")}
    assert sorted(exported["remote"]) == sorted(exported["local"])
    assert {n: b for n, b in exported["remote"].items() if n != "export.json"} == \
        {n: b for n, b in exported["local"].items() if n != "export.json"}


def test_a_frame_whose_object_vanished_after_listing_fails_naming_its_url(memory: str) -> None:
    upload_tree(GBUFFER, f"{memory}/cap")
    from gbuftools.pipeline import open_capture

    cap = open_capture(f"{memory}/cap", "unreal-gbuffer")
    # A frame read from copies names the capture's files as its sources, not the copies.
    assert cap.read(cap.frames[2]).meta.sources["GBufferC"] == f"{memory}/cap/frame0024/GBufferC.png"
    fs, root = fsspec.core.url_to_fs(f"{memory}/cap")
    fs.rm_file(f"{root}/frame0024/GBufferC.png")
    with pytest.raises(CaptureError, match=rf"^{memory}/cap/frame0024/GBufferC.png: file not found$"):
        cap.read(cap.frames[2])


class LocalDiskFullMemoryFileSystem(MemoryUnder):
    """fsspec's memory file system whose downloads fill the local disk half-way, as a full TMPDIR would."""

    protocol = ("gbuf-tmpfull",)

    def get_file(self, rpath: str, lpath: str, *args: Any, **kwargs: Any) -> None:
        Path(lpath).write_bytes(b"half a fi")
        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_local_disk_for_frame_copies_ends_the_run_naming_it(tmp_path: Path, memory: str) -> None:
    fsspec.register_implementation("gbuf-tmpfull", LocalDiskFullMemoryFileSystem, clobber=True)
    upload_tree(GBUFFER, f"{memory}/cap")
    url = f"{memory}/cap".replace("memory://", "gbuf-tmpfull://")
    result = invoke("decode", url, *PROFILE, "--jobs", "1", "-o", str(tmp_path / "out"))
    # Not exit 5 with every frame failed in turn: the run stops at the first, as for a full output disk.
    assert result.exit_code == 3, result.stderr
    assert f"{url}/frame0000/" in result.stderr and "is full: free space there or set TMPDIR" in result.stderr
    manifest = json.loads((tmp_path / "out" / MANIFEST).read_text())
    assert manifest["frames"] == [] and not manifest["complete"]


def test_label_images_at_a_url_score_as_their_local_copy_and_resume(tmp_path: Path, memory: str,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GBUFTOOLS_CACHE_DIR", str(tmp_path / "cache"))
    rules = load_rules(RULES)
    gt = write_truth_labels(DUMPS["unreal-gbuffer"], rules, tmp_path / "gt")
    # One frame's truth disagrees with the stencil, so the label images are what is scored.
    write_image(gt / "frame0012.png", np.zeros((180, 320), np.uint16))
    upload_tree(gt, f"{memory}/gt")
    local = invoke("evaluate", str(GBUFFER), *PROFILE, "-r", str(RULES), "--gt-dir", str(gt), "--json")
    remote = invoke("-v", "evaluate", str(GBUFFER), *PROFILE, "-r", str(RULES), "--gt-dir", f"{memory}/gt",
                    "--json", "--jobs", "2", "-o", str(tmp_path / "r.json"))
    assert local.exit_code == 0 and remote.exit_code == 0, remote.stderr
    want, got = json.loads(local.stdout), json.loads(remote.stdout)
    assert got["inputs"]["ground_truth"] == f"{memory}/gt"
    assert comparable(got) | {"inputs": None} == comparable(want) | {"inputs": None}
    assert got["frames"][1]["pixel_accuracy"] < 1 and got["frames"][0]["pixel_accuracy"] > 0.9
    copies = sorted(p.name for p in (tmp_path / "cache").rglob("*.png"))
    assert copies == ["frame0000.png", "frame0012.png", "frame0024.png"]
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cache").rglob("*.png")}
    # A label image changed at the URL: the resume downloads and rescores that frame only.
    fs, root = fsspec.core.url_to_fs(f"{memory}/gt")
    fs.pipe_file(f"{root}/frame0012.png", (gt / "frame0000.png").read_bytes())
    resumed = invoke("-v", "evaluate", str(GBUFFER), *PROFILE, "-r", str(RULES), "--gt-dir", f"{memory}/gt",
                     "--json", "--jobs", "1", "-o", str(tmp_path / "r.json"), "--resume")
    assert resumed.exit_code == 0, resumed.stderr
    assert "resume: 2 of 3 frame(s) are done and unchanged" in resumed.stderr
    after = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cache").rglob("*.png")}
    assert after["frame0000.png"] == stamps["frame0000.png"] and after["frame0012.png"] != stamps["frame0012.png"]
    assert json.loads(resumed.stdout)["frames"][1]["confusion"] != got["frames"][1]["confusion"]
    # A label image gone from the URL fails its frame, named by its URL, never by the local copy.
    fs.rm_file(f"{root}/frame0024.png")
    missing = invoke("evaluate", str(GBUFFER), *PROFILE, "-r", str(RULES), "--gt-dir", f"{memory}/gt", "--json")
    assert missing.exit_code == 5
    error = json.loads(missing.stdout)["failed_frames"][0]["error"]
    assert error.startswith(f"{memory}/gt: no label image for frame frame0024") and "cache" not in error
    assert not list((tmp_path / "cache").rglob("frame0024.png"))
    nowhere = invoke("evaluate", str(GBUFFER), *PROFILE, "-r", str(RULES), "--gt-dir", f"{memory}/none")
    assert nowhere.exit_code == 3 and f"{memory}/none: ground-truth folder not found" in nowhere.stderr
    cluster = invoke("evaluate", str(GBUFFER), *PROFILE, "-r", str(RULES), "--gt-dir", f"{memory}/gt",
                     "--scheduler", "tcp://127.0.0.1:1")
    assert cluster.exit_code == 3 and "label images at a URL are copied to this machine" in cluster.stderr


def sidecar_capture(folder: Path, where: str = "manifests/{stem}_{key}.json", *, write: bool = True) -> Path:
    """The Blender sample dump with every Cryptomatte manifest moved from the header into a
    sidecar file (``manif_file``), one per frame and layer, named by ``where`` (and not written,
    only named, unless ``write``)."""
    folder.mkdir()
    for exr in sorted((ROOT / "sample_dumps" / "blender").glob("*.exr")):
        image = read_image_file(exr)
        attrs = dict(image.attributes)
        for key in [k for k in attrs if k.endswith("/manifest")]:
            side = where.format(stem=exr.stem, key=key.split("/")[1])
            text = attrs.pop(key)
            if write:
                (folder / side).parent.mkdir(parents=True, exist_ok=True)
                (folder / side).write_text(text, encoding="utf-8")
            attrs[key.replace("/manifest", "/manif_file")] = side
        write_exr(folder / exr.name, dict(image.channels), attrs)
    return folder


def test_cryptomatte_sidecars_of_a_url_capture_are_fetched_recorded_and_checked(tmp_path: Path,
                                                                                memory: str) -> None:
    local = sidecar_capture(tmp_path / "cap")
    upload_tree(local, f"{memory}/cap")
    prof, rules = load_profile("blender"), load_rules(ROOT / "examples" / "rules" / "blender_names.toml")
    want = evaluate_dir(local, profile=prof, rules=rules)
    got = evaluate_dir(f"{memory}/cap", profile=prof, rules=rules, manifest=tmp_path / "r.gbuf-manifest.json")
    assert not got.failed and [f.confusion.counts.tolist() for f in got.frames] == \
        [f.confusion.counts.tolist() for f in want.frames]
    recorded = json.loads((tmp_path / "r.gbuf-manifest.json").read_text())["frames"]
    assert all(f"manifests/{f['frame']}_542cafa.json" in f["inputs"] for f in recorded)
    again = evaluate_dir(f"{memory}/cap", profile=prof, rules=rules, manifest=tmp_path / "r.gbuf-manifest.json",
                         resume=True)
    assert [f.timing for f in again.frames] == [f.timing for f in got.frames]
    # A sidecar changed at the URL (the crate's and the sphere's ids swapped) redoes its frame only.
    fs, root = fsspec.core.url_to_fs(f"{memory}/cap")
    side = f"{root}/manifests/frame0012_542cafa.json"
    names = json.loads(fs.cat_file(side))
    names["crate"], names["metal_sphere"] = names["metal_sphere"], names["crate"]
    fs.pipe_file(side, json.dumps(names).encode())
    redone = evaluate_dir(f"{memory}/cap", profile=prof, rules=rules, manifest=tmp_path / "r.gbuf-manifest.json",
                          resume=True)
    assert [f.timing for f in redone.frames[::2]] == [got.frames[0].timing, got.frames[2].timing]
    assert redone.frames[1].timing != got.frames[1].timing
    assert not np.array_equal(redone.frames[1].confusion.counts, got.frames[1].confusion.counts)
    fs.rm_file(f"{root}/manifests/frame0024_542cafa.json")
    gone = evaluate_dir(f"{memory}/cap", profile=prof, rules=rules)
    (_, error), = [e for e in gone.failed if e[0] == "frame0024"]
    assert f"{memory}/cap/manifests/frame0024_542cafa.json" in error and "gbuf-fetch" not in error


def test_ci_reports_at_urls_html_junit_and_a_baseline_in_a_bucket(tmp_path: Path, memory: str) -> None:
    # A CI job keeps its baseline in a bucket and writes its reports there; the files are those
    # of a local run (the HTML and JUnit reports name the capture, the same in both).
    args = ["evaluate", str(GBUFFER), *PROFILE, "-r", str(RULES), "--fail-under", "mean_iou=0.5"]
    local = invoke(*args, "-o", str(tmp_path / "r.json"), "--html", str(tmp_path / "r.html"),
                   "--junit", str(tmp_path / "j.xml"))
    remote = invoke(*args, "-o", f"{memory}/ci/r.json", "--html", f"{memory}/ci/r.html", "--junit",
                    f"{memory}/ci/j.xml")
    assert local.exit_code == 0 and remote.exit_code == 0, remote.stderr
    got = remote_files(f"{memory}/ci")
    assert got["r.html"] == (tmp_path / "r.html").read_bytes()
    assert got["j.xml"] == (tmp_path / "j.xml").read_bytes()
    again = invoke(*args, "--html", f"{memory}/ci/r.html")
    assert again.exit_code == 3 and f"{memory}/ci/r.html: exists already" in again.stderr
    folder = invoke(*args, "--junit", f"{memory}/ci/")
    assert folder.exit_code == 2 and "expected the URL of a file, found one of a folder" in folder.stderr
    # compare: the baseline and the candidate at URLs, the JUnit report too.
    fs, root = fsspec.core.url_to_fs(f"{memory}/ci")
    fs.pipe_file(f"{root}/base.json", (tmp_path / "r.json").read_bytes())
    gate = invoke("compare", f"{memory}/ci/base.json", f"{memory}/ci/r.json", "--max-drop", "mean_iou=0.01",
                  "--junit", f"{memory}/ci/compare.xml")
    assert gate.exit_code == 0, gate.stderr
    assert b'name="mean_iou"' in remote_files(f"{memory}/ci")["compare.xml"]
    missing = invoke("compare", f"{memory}/ci/none.json", f"{memory}/ci/r.json")
    assert missing.exit_code == 3 and f"{memory}/ci/none.json: cannot read the report" in missing.stderr


def test_a_sidecar_two_folders_deep_is_checked_on_resume_and_kept(tmp_path: Path, memory: str) -> None:
    # The listing goes one folder deep; a deeper sidecar is asked for by name, not taken as gone.
    upload_tree(sidecar_capture(tmp_path / "cap", "manifests/v1/{stem}_{key}.json"), f"{memory}/cap")
    prof, rules = load_profile("blender"), load_rules(ROOT / "examples" / "rules" / "blender_names.toml")
    manifest = tmp_path / "r.gbuf-manifest.json"
    got = evaluate_dir(f"{memory}/cap", profile=prof, rules=rules, manifest=manifest)
    again = evaluate_dir(f"{memory}/cap", profile=prof, rules=rules, manifest=manifest, resume=True)
    assert not got.failed and [f.timing for f in again.frames] == [f.timing for f in got.frames]


@pytest.mark.parametrize(("where", "message"), [
    ("../{stem}.json", "names a file outside the capture at"),
    ("/tmp/{stem}.json", "names a file outside the capture at"),
    ("{stem}.exr/x.json", "which cannot be read as"),
], ids=["parent", "absolute", "under-a-file"])
def test_a_sidecar_a_url_capture_cannot_hold_fails_its_frame(where: str, message: str, tmp_path: Path,
                                                              memory: str) -> None:
    # Never a file of this machine read in its place, never a traceback: the frame fails (exit 5).
    upload_tree(sidecar_capture(tmp_path / "cap", where, write=False), f"{memory}/cap")
    report = evaluate_dir(f"{memory}/cap", profile=load_profile("blender"),
                          rules=load_rules(ROOT / "examples" / "rules" / "blender_names.toml"))
    assert [f for f, _ in report.failed] == ["frame0000", "frame0012", "frame0024"] and not report.frames
    assert all(message in error and error.startswith(f"{memory}/cap/") for _, error in report.failed)


class _DroppingMemory(MemoryUnder):
    """fsspec's memory file system whose downloads of frame0024's label fail, as a dropped connection would."""

    protocol = ("gbuf-dropget",)

    def get_file(self, rpath: str, lpath: str, *args: Any, **kwargs: Any) -> None:
        if str(rpath).endswith("frame0024.png"):
            raise ConnectionError(errno.ECONNRESET, "Connection reset by peer")
        super().get_file(rpath, lpath, *args, **kwargs)


def test_a_mirror_cut_short_names_the_url_and_leaves_no_stray_label(tmp_path: Path, memory: str,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import fcntl
    import threading

    from gbuftools.io.remote import mirror_folder

    monkeypatch.setenv("GBUFTOOLS_CACHE_DIR", str(tmp_path / "cache"))
    gt = write_truth_labels(DUMPS["unreal-gbuffer"], load_rules(RULES), tmp_path / "gt")
    upload_tree(gt, f"{memory}/gt")
    url = _DroppingMemory.url(f"{memory}/gt")
    with pytest.raises(CaptureError, match=rf"^{url}/frame0024\.png: cannot download: .*Connection reset"):
        mirror_folder(url, (".png",))
    # frame0000's copy was made but the label then went from the URL: the next mirror removes it.
    fs, root = fsspec.core.url_to_fs(f"{memory}/gt")
    fs.rm_file(f"{root}/frame0000.png")
    fs.rm_file(f"{root}/frame0024.png")
    folder = mirror_folder(url, (".png",))
    assert sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")) == ["frame0012.png"]
    # Mirrors of one URL take turns: one waits while another holds the folder's lock.
    with (folder.parent / f"{folder.name}.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = threading.Event()
        waiting = threading.Thread(target=lambda: (mirror_folder(url, (".png",)), done.set()))
        waiting.start()
        assert not done.wait(0.5)
        fcntl.flock(lock, fcntl.LOCK_UN)
    waiting.join(10)
    assert done.is_set()
