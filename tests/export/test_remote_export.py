"""``gbuf export --output URL``: an export at an fsspec URL equals a folder export, byte for byte, and
keeps the export's contract there (refusal, overwrite, resume, all-or-nothing, export.json last).

Real file systems only: fsspec's process-wide memory file system, and its ``dir`` file system over a
local folder (configured through fsspec's own configuration, as a user would), which gbuftools
treats as a remote store (uploads to a temporary name, then a rename). Faults are injected at the
store (a file system whose uploads fail) or as an OSError(ENOSPC) of the local staging disk.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import fsspec
import pytest
from click.testing import CliRunner

import gbuftools as gb
from gbuftools.cli import cli
from gbuftools.errors import CaptureError, OutputError, OutputExistsError
from gbuftools.export import export_dir
from gbuftools.export.run import ExportResult
from tests.conftest import EXAMPLE_RULES, SAMPLE_DUMPS
from tests.remote_support import MemoryUnder

CAPTURE = SAMPLE_DUMPS / "unreal-gbuffer"
RULES = EXAMPLE_RULES / "sample_scene.toml"
FRAMES = ("frame0000", "frame0012", "frame0024")


def run(capture: Path, out: Path | str, formats: str = "ids,coco", **kw: Any) -> ExportResult:
    return export_dir(capture, out, profile=gb.load_profile("unreal-gbuffer"), rules=gb.load_rules(RULES),
                      formats=formats, **{"jobs": 1, **kw})


def folder_files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def url_files(url: str) -> dict[str, bytes]:
    """Every file under the URL, hidden ones included (a temporary upload left behind would show)."""
    fs, root = fsspec.core.url_to_fs(url)
    if not fs.exists(root):
        return {}
    return {str(p)[len(root) + 1:]: fs.cat_file(p) for p in sorted(fs.find(root))}


def put(url: str, rel: str, data: bytes) -> None:
    fs, root = fsspec.core.url_to_fs(url)
    fs.pipe_file(f"{root}/{rel}", data)


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The local folder behind ``dir://`` URLs for this test."""
    folder = tmp_path / "store"
    folder.mkdir()
    monkeypatch.setitem(fsspec.config.conf, "dir", {"path": str(folder), "target_protocol": "file"})
    return folder


@pytest.mark.parametrize("kind", ["memory", "dir"])
def test_an_export_at_a_url_is_byte_identical_to_a_folder_export(kind: str, tmp_path: Path, memory: str,
                                                                 store: Path) -> None:
    url = f"{memory}/ds" if kind == "memory" else "dir://ds"
    local = run(CAPTURE, tmp_path / "local", "ids,coco,voc")
    # With dir://, two worker processes stage into the local staging folder as into a folder's (the
    # parent uploads, so a memory:// output would do as well; a memory:// capture would not).
    remote = run(CAPTURE, url, "ids,coco,voc", jobs=1 if kind == "memory" else 2)
    want, got = folder_files(tmp_path / "local"), url_files(url)
    # export.json names the capture, not the output, so it is byte-identical too; voc's files are two
    # folders deep; no temporary upload or staging folder is left at the URL.
    assert got == want and "export.json" in got and "voc/SegmentationClass/frame0012.png" in got
    assert remote.out == url and remote.redone == FRAMES
    assert [p.as_posix() for p in remote.files] == sorted(p.relative_to(tmp_path / "local").as_posix()
                                                          for p in local.files)
    if kind == "dir":
        assert folder_files(store / "ds") == want


def test_an_existing_export_at_a_url_is_refused_and_overwrite_replaces_it(memory: str) -> None:
    url = f"{memory}/ds"
    run(CAPTURE, url)
    first = url_files(url)
    with pytest.raises(OutputExistsError, match=rf"^{re.escape(url)}: holds an export already \(export.json\); "
                                                r"pass --overwrite .* or --resume"):
        run(CAPTURE, url)
    assert url_files(url) == first
    # An edited file is replaced whole by --overwrite; every file is again the first export's.
    put(url, "ids/frame0012.png", b"edited")
    replaced = run(CAPTURE, url, overwrite=True)
    assert replaced.redone == FRAMES and url_files(url) == first
    # Files of some other export (no export.json) are refused too, naming one of them.
    other = f"{memory}/other"
    put(other, "ids/frame0000.png", b"someone else's")
    with pytest.raises(OutputExistsError, match=rf"^{re.escape(other)}: 1 output file\(s\) exist already "
                                                r"\(e.g. ids/frame0000.png\); pass --overwrite"):
        run(CAPTURE, other)
    assert url_files(other) == {"ids/frame0000.png": b"someone else's"}
    # An export.json that is not one is refused, naming it, and --overwrite replaces it.
    put(other, "export.json", b"{not json")
    with pytest.raises(OutputError,
                       match=rf"^{re.escape(other)}/export\.json: cannot read the existing export's manifest"):
        run(CAPTURE, other, resume=True)
    run(CAPTURE, other, overwrite=True)
    assert url_files(other) == first


def test_resume_at_a_url_redoes_exactly_the_changed_frames_and_equals_a_fresh_export(tmp_path: Path,
                                                                                    memory: str) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    url = f"{memory}/ds"
    run(capture, url, "ids,coco,yolo-seg")
    kept = run(capture, url, "ids,coco,yolo-seg", resume=True)
    assert kept.kept == FRAMES and kept.redone == ()
    # A changed input of frame0012 (another frame's G-buffer) and a damaged output of frame0024 at the
    # URL, noticed by streaming it back and hashing it.
    shutil.copy(capture / "frame0000" / "GBufferB.png", capture / "frame0012" / "GBufferB.png")
    put(url, "labels/frame0024.txt", b"0 0 0 1 1 1 0\n")
    again = run(capture, url, "ids,coco,yolo-seg", resume=True)
    assert again.redone == ("frame0012", "frame0024") and again.kept == ("frame0000",)
    fresh = tmp_path / "fresh"
    run(capture, fresh, "ids,coco,yolo-seg")
    assert url_files(url) == folder_files(fresh)
    # A frame gone from the capture: its files, which the old export.json listed, leave the URL;
    # a file no export listed stays.
    put(url, "notes.txt", b"mine")
    shutil.rmtree(capture / "frame0024")
    dropped = run(capture, url, "ids,coco,yolo-seg", resume=True)
    assert dropped.kept == ("frame0000", "frame0012") and dropped.redone == ()
    shutil.rmtree(fresh)
    run(capture, fresh, "ids,coco,yolo-seg")
    assert url_files(url) == {**folder_files(fresh), "notes.txt": b"mine"}


def test_a_failed_run_leaves_the_url_as_it_was(tmp_path: Path, memory: str,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    url = f"{memory}/ds"
    run(capture, url, "ids,voc,coco")
    before = url_files(url)
    # frame0000 now exports other files, so any of its files reaching the URL would show.
    shutil.copy(capture / "frame0024" / "GBufferB.png", capture / "frame0000" / "GBufferB.png")
    bad = capture / "frame0012" / "GBufferB.png"
    good = bad.read_bytes()
    bad.write_bytes(good[:200])
    with pytest.raises(CaptureError, match=r"frame0012/GBufferB\.png"):
        run(capture, url, "ids,voc,coco", overwrite=True, fail_fast=True)
    assert url_files(url) == before
    with pytest.raises(CaptureError):
        run(capture, f"{memory}/new", "ids", fail_fast=True)
    assert url_files(f"{memory}/new") == {}
    # A full local disk while staging ends the run naming the URL (not the local staging folder).
    bad.write_bytes(good)
    import gbuftools.export.run as export_run

    real = export_run.write_json

    def full_at_export_json(path: Path, doc: Any) -> None:
        if path.name == "export.json":
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, doc)

    monkeypatch.setattr(export_run, "write_json", full_at_export_json)
    with pytest.raises(OutputError) as caught:
        run(capture, url, "ids,voc,coco", overwrite=True)
    assert str(caught.value).startswith(f"{url}: cannot stage the export on local disk: No space left on device")
    assert "gbuf-out-" not in str(caught.value) and "set TMPDIR" in str(caught.value)
    assert url_files(url) == before


class FailingUploads(MemoryUnder):
    """fsspec's memory file system whose uploads of COCO's JSON fail, as a dropped connection would."""

    protocol = ("gbuf-failput",)

    def put_file(self, lpath: str, rpath: str, *args: Any, **kwargs: Any) -> None:
        if Path(lpath).name == "instances.json":
            raise OSError(errno.ECONNRESET, "Connection reset by peer")
        super().put_file(lpath, rpath, *args, **kwargs)


def test_a_failed_upload_publishes_no_export_json(memory: str) -> None:
    url = FailingUploads.url(f"{memory}/ds")
    with pytest.raises(OutputError,
                       match=rf"^{re.escape(url)}/coco/instances\.json: cannot upload: Connection reset by peer "
                             rf"\(\d+ of \d+ file\(s\) were uploaded before it; export\.json was not"):
        run(CAPTURE, url)
    # Whatever other files got there, export.json, which marks a complete export, did not, and no
    # temporary upload is left.
    left = url_files(f"{memory}/ds")
    assert "export.json" not in left and not [n for n in left if "gbuf-upload" in n]


def invoke(*args: str) -> Any:
    return CliRunner().invoke(cli, ["-v", "export", *args])


def test_cli_export_to_a_url_and_its_exit_codes(tmp_path: Path, memory: str) -> None:
    base = [str(CAPTURE), "-p", "unreal-gbuffer", "-r", str(RULES), "-f", "ids,coco", "--jobs", "1"]
    url = f"{memory}/ds"
    ok = invoke(*base, "-o", url)
    assert ok.exit_code == 0, ok.stderr
    assert "exported 3 frame(s) (0 kept)" in ok.stderr and f"file(s) in {url}" in ok.stderr
    local = invoke(*base, "-o", str(tmp_path / "local"))
    assert local.exit_code == 0, local.stderr
    assert url_files(url) == folder_files(tmp_path / "local")
    again = invoke(*base, "-o", url)
    assert again.exit_code == 3 and f"{url}: holds an export already" in again.stderr
    assert "gbuf-out-" not in again.stderr
    resumed = invoke(*base, "-o", url, "--resume")
    assert resumed.exit_code == 0, resumed.stderr
    scheduled = invoke(*base[:-2], "-o", f"{memory}/s", "--scheduler", "tcp://127.0.0.1:1")
    assert scheduled.exit_code == 3 and f"{memory}/s: an export at a URL is staged whole on this machine" in \
        scheduled.stderr
    unknown = invoke(*base, "-o", "nosuchproto://bucket/ds")
    assert unknown.exit_code == 3 and "nosuchproto://bucket/ds: unknown protocol" in unknown.stderr
    # A file:// URL is the folder it names.
    as_uri = invoke(*base, "-o", (tmp_path / "f").as_uri())
    assert as_uri.exit_code == 0, as_uri.stderr
    assert folder_files(tmp_path / "f") == folder_files(tmp_path / "local")
    # A corrupt frame: exit 5 with the others exported (export.json lists it), or 3 with --fail-fast.
    capture = tmp_path / "cap"
    shutil.copytree(CAPTURE, capture)
    bad = capture / "frame0012" / "GBufferB.png"
    bad.write_bytes(bad.read_bytes()[:200])
    partial = invoke(str(capture), *base[1:], "-o", f"{memory}/p")
    assert partial.exit_code == 5 and "1 of 3 frame(s) failed" in partial.stderr, partial.stderr
    doc = json.loads(url_files(f"{memory}/p")["export.json"])
    assert [f["frame"] for f in doc["failed_frames"]] == ["frame0012"]
    assert "ids/frame0012.png" not in url_files(f"{memory}/p")
    stopped = invoke(str(capture), *base[1:], "-o", f"{memory}/q", "--fail-fast")
    assert stopped.exit_code == 3 and "frame0012/GBufferB.png" in stopped.stderr
    assert url_files(f"{memory}/q") == {}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_a_signalled_export_to_a_url_publishes_nothing_and_leaves_no_staging(
        sig: signal.Signals, store: Path, tmp_path: Path) -> None:
    # A real gbuf process, stopped while it exports (a CI timeout, a pod stopped): exit 128 + the
    # signal, the URL as it was, and nothing of the staged export left in TMPDIR.
    run(CAPTURE, "dir://ds", formats="ids")
    before = url_files("dir://ds")
    capture = tmp_path / "cap"
    for i in range(24):
        shutil.copytree(CAPTURE / FRAMES[i % 3], capture / f"f{i:03d}")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp), "FSSPEC_DIR_PATH": str(store), "FSSPEC_DIR_TARGET_PROTOCOL": "file"}
    with (tmp_path / "stderr").open("wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "gbuftools", "-v", "export", str(capture), "-p",
                                 "unreal-gbuffer", "-r", str(RULES), "-f", "ids,voc", "-o", "dir://ds",
                                 "--overwrite", "--jobs", "1"], stderr=err, env=env)
    deadline = time.monotonic() + 60
    while b"exported frame f002" not in (tmp_path / "stderr").read_bytes():
        assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "stderr").read_text()
        time.sleep(0.01)
    proc.send_signal(sig)
    assert proc.wait(timeout=60) == 128 + sig, (tmp_path / "stderr").read_text()
    text = (tmp_path / "stderr").read_text()
    assert "nothing of this run was published" in text and "Traceback" not in text
    assert url_files("dir://ds") == before
    assert not list(tmp.iterdir())


def test_a_staging_disk_that_refuses_a_write_is_named_as_the_local_disk(tmp_path: Path) -> None:
    # A file-size limit makes every local write over 40 kB fail (EFBIG), as a full TMPDIR would:
    # the image writer's error is about the local staging disk, not the store.
    probe = f"""
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, resource.RLIM_INFINITY))
import gbuftools as gb
from gbuftools.errors import OutputError
from gbuftools.export import export_dir
try:
    export_dir({str(CAPTURE)!r}, "memory:///gbuf-efbig/ds", profile=gb.load_profile("unreal-gbuffer"),
               rules=gb.load_rules({str(RULES)!r}), formats="ids", jobs=1)
except OutputError as err:
    print(err)
    sys.exit(3)
"""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 3, out.stderr
    assert out.stdout.startswith("memory:///gbuf-efbig/ds: cannot stage the export on local disk ("), out.stdout
    assert "set TMPDIR" in out.stdout


class UndeletableImage(MemoryUnder):
    """fsspec's memory file system that refuses to delete frame0000's image, as a store whose
    delete permission was withdrawn would."""

    protocol = ("gbuf-norm",)

    def rm_file(self, path: str) -> None:
        if str(path).endswith("images/frame0000.png"):
            raise PermissionError(errno.EACCES, "Access Denied")
        super().rm_file(path)


def test_stale_files_that_cannot_be_removed_are_all_tried_and_named(tmp_path: Path, memory: str) -> None:
    # Two frames leave the capture: every one of their files is tried, so the one the store
    # refuses is the only one left, and the error says the new export itself is complete.
    url = UndeletableImage.url(f"{memory}/ds")
    run(CAPTURE, url, "ids")
    fewer = tmp_path / "cap"
    shutil.copytree(CAPTURE / "frame0024", fewer / "frame0024")
    with pytest.raises(OutputError, match=r"the export is complete and published, but 1 file\(s\) of the previous"):
        run(fewer, url, "ids", overwrite=True)
    left = url_files(f"{memory}/ds")
    assert sorted(n for n in left if n.endswith(".png")) == ["ids/frame0024.png", "images/frame0000.png",
                                                             "images/frame0024.png"]
    assert [f["id"] for f in json.loads(left["export.json"])["frames"]] == ["frame0024"]
