"""gbuftools.io.remote on fsspec's real memory://, file:// and dir:// file systems: listing, fetch, publish, errors.

No file system is mocked. The failure tests subclass fsspec's own local and memory file systems
and break one call (an upload that fills the disk half-way, a refused rename), as a full disk
or a lost permission would.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import pickle
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import fsspec
import numpy as np
import pytest
from fsspec.implementations.local import LocalFileSystem

from gbuftools.errors import CaptureError, NoMatchingProfileError, OutputError
from gbuftools.io import read_image_file, write_exr
from gbuftools.io.capture import _listing
from gbuftools.io.remote import (
    Fetched,
    RemoteCapture,
    RemoteOutput,
    is_url,
    list_capture,
    list_capture_facts,
    local_path,
    open_fs,
)
from gbuftools.manifest import output_facts
from gbuftools.pipeline import open_capture
from gbuftools.profiles import Profile
from tests.remote_support import MemoryUnder, upload_tree

ROOT = Path(__file__).resolve().parents[2]


def write_tree(root: Path) -> Path:
    """A capture folder with every case the listing has rules for."""
    files = ["f1_GBufferA.exr", "f2_GBufferA.exr", "camera.json", ".DS_Store", ".hidden/f9_GBufferA.exr",
             "frame0001/GBufferA.exr", "frame0001/camera.json", "frame0001/.thumbs", "frame0002/GBufferB.exr",
             "frame0002/deeper/GBufferA.exr", "frame0002/deeper/more/x.exr", "notes.txt"]
    for rel in files:
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(rel.encode())
    (root / "empty").mkdir()
    return root


@pytest.mark.parametrize(("text", "expected"), [
    ("s3://bucket/capture", True), ("gs://b/c", True), ("file:///data/cap", True), ("memory://x", True),
    ("simplecache::s3://bucket/cap", True), ("abfss://c@acct.dfs.core.windows.net/cap", True),
    ("C:\\captures\\run1", False), ("C:/captures/run1", False), ("c://captures", False),
    ("captures/run1", False), ("/data/cap", False), ("", False), ("s3:/bucket", False), ("://x", False),
])
def test_is_url_knows_a_scheme_from_a_drive_letter(text: str, expected: bool) -> None:
    assert is_url(text) is expected


def test_a_path_object_is_never_a_url() -> None:
    assert not is_url(Path("s3://bucket/cap"))


def test_memory_listing_equals_the_local_listing_of_the_same_tree(tmp_path: Path, memory: str) -> None:
    local = write_tree(tmp_path / "cap")
    upload_tree(local, memory)
    listed = list_capture(memory)
    assert listed == sorted(_listing(local))
    # The rules themselves, so that equal-but-wrong listings cannot pass.
    assert "frame0001/GBufferA.exr" in listed and "f1_GBufferA.exr" in listed
    assert not any(part.startswith(".") for rel in listed for part in rel.split("/"))
    assert not any(rel.count("/") > 1 for rel in listed) and "frame0002/deeper/GBufferA.exr" not in listed


def test_file_url_listing_equals_the_local_listing_with_links(tmp_path: Path) -> None:
    local = write_tree(tmp_path / "cap")
    (local / "broken_GBufferA.exr").symlink_to(tmp_path / "nowhere.exr")
    (local / "linked").symlink_to(local / "frame0001", target_is_directory=True)
    listed = list_capture(local.as_uri())
    assert listed == sorted(_listing(local))
    assert "broken_GBufferA.exr" in listed and "linked/GBufferA.exr" in listed
    assert local_path(local.as_uri()) == local
    facts = list_capture_facts(local.as_uri())
    assert list(facts) == listed
    assert facts["notes.txt"] == {"size": 9, "version": f"mtime_ns:{(local / 'notes.txt').stat().st_mtime_ns}"}


def test_a_missing_capture_or_a_file_is_refused_naming_the_url(memory: str) -> None:
    with pytest.raises(CaptureError, match=rf"^{memory}/nothing: capture folder not found$"):
        list_capture(f"{memory}/nothing")
    fs, root = open_fs(memory)
    fs.pipe_file(f"{root}/a_file", b"x")
    with pytest.raises(CaptureError, match=rf"^{memory}/a_file: not a folder$"):
        list_capture(f"{memory}/a_file")


def test_fetch_downloads_exactly_the_named_files_and_removes_them(tmp_path: Path, memory: str) -> None:
    local = write_tree(tmp_path / "cap")
    upload_tree(local, memory)
    cache = tmp_path / "cache"
    capture = RemoteCapture(memory, cache=cache)
    wanted = ["frame0001/GBufferA.exr", "frame0001/camera.json", "camera.json"]
    with capture.fetch(wanted) as got:
        present = sorted(p.relative_to(got.root).as_posix() for p in got.root.rglob("*") if p.is_file())
        assert present == sorted(wanted)  # nothing else, and no temporary download names
        for rel in wanted:
            assert got[rel] == got.root / rel
            assert got[rel].read_bytes() == (local / rel).read_bytes()
        root = got.root
        assert root.parent == cache
    assert not root.exists()
    assert list(cache.iterdir()) == []


def test_fetch_cleans_up_when_the_block_fails(tmp_path: Path, memory: str) -> None:
    upload_tree(write_tree(tmp_path / "cap"), memory)
    cache = tmp_path / "cache"
    seen = []

    def fail_inside() -> None:
        with RemoteCapture(memory, cache=cache).fetch(["camera.json"]) as got:
            seen.append(got["camera.json"].is_file())
            raise KeyError("boom")

    with pytest.raises(KeyError, match="boom"):
        fail_inside()
    assert seen == [True]
    assert list(cache.iterdir()) == []


def test_fetching_a_missing_object_names_its_url_and_leaves_nothing(tmp_path: Path, memory: str) -> None:
    upload_tree(write_tree(tmp_path / "cap"), memory)
    cache = tmp_path / "cache"
    capture = RemoteCapture(memory, cache=cache)
    with pytest.raises(CaptureError, match=rf"^{memory}/frame0009/GBufferA.exr: file not found$"), \
            capture.fetch(["camera.json", "frame0009/GBufferA.exr"]):
        pytest.fail("the block must not run when a file is missing")
    assert list(cache.iterdir()) == []


class ClientError(Exception):
    """What an HTTP back end (aiohttp, botocore) raises: not an OSError."""


class FlakyMemoryFileSystem(MemoryUnder):
    """fsspec's memory file system whose downloads fail as a network or a permission would."""

    protocol = ("gbuf-flaky",)
    failure: BaseException = OSError()

    def get_file(self, rpath: str, lpath: str, *args: Any, **kwargs: Any) -> None:
        Path(lpath).write_bytes(b"half a fi")
        raise self.failure


@pytest.mark.parametrize(("failure", "reason"), [
    (ConnectionResetError(errno.ECONNRESET, "Connection reset by peer"), "cannot download: Connection reset by peer"),
    (ClientError("503 Service Unavailable"), "cannot download: ClientError: 503 Service Unavailable"),
    (PermissionError(errno.EACCES, "Access Denied"), "permission denied: Access Denied"),
])
def test_a_failed_download_is_a_capture_error_naming_the_url(tmp_path: Path, memory: str,
                                                              monkeypatch: pytest.MonkeyPatch,
                                                              failure: BaseException, reason: str) -> None:
    monkeypatch.setattr(FlakyMemoryFileSystem, "failure", failure)
    url = FlakyMemoryFileSystem.url(memory)
    cache = tmp_path / "cache"
    with pytest.raises(CaptureError, match=rf"^{url}/f1_GBufferA.exr: {reason}$"), \
            RemoteCapture(url, cache=cache).fetch(["f1_GBufferA.exr"]):
        pytest.fail("the block must not run")
    assert list(cache.iterdir()) == []  # the partial download went with its folder


@pytest.mark.parametrize("rel", ["../outside.exr", "/etc/passwd", "a/../../b", "a//b", ""])
def test_fetch_refuses_names_outside_the_capture(memory: str, rel: str) -> None:
    with pytest.raises(CaptureError, match="is not a relative file name inside it"), \
            RemoteCapture(memory).fetch([rel]):
        pytest.fail("the block must not run")


def exr_channels() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    return {"R": rng.random((6, 5), dtype=np.float32), "G": rng.random((6, 5), dtype=np.float32).astype(np.float16),
            "id": rng.integers(0, 2**32 - 1, (6, 5), dtype=np.uint32)}


def test_an_exr_uploaded_then_fetched_reads_as_the_original(tmp_path: Path, memory: str) -> None:
    original = tmp_path / "frame0001_GBufferA.exr"
    write_exr(original, exr_channels(), {"capture/engine": "unreal 5.4"})
    upload_tree(tmp_path, memory)
    expected = read_image_file(original)
    with RemoteCapture(memory).fetch(["frame0001_GBufferA.exr"]) as got:
        image = read_image_file(got["frame0001_GBufferA.exr"])
    assert sorted(image.channels) == sorted(expected.channels) == ["G", "R", "id"]
    for name, arr in expected.channels.items():
        assert image.channels[name].dtype == arr.dtype
        np.testing.assert_array_equal(image.channels[name], arr)
    np.testing.assert_array_equal(image.channels["R"], exr_channels()["R"])
    assert image.attributes["capture/engine"] == "unreal 5.4"


def test_a_corrupt_file_read_inside_fetch_is_named_by_its_url(tmp_path: Path, memory: str) -> None:
    (tmp_path / "bad_GBufferA.exr").write_bytes(b"v/1\x01 not an exr at all")
    upload_tree(tmp_path, memory)
    with pytest.raises(CaptureError) as info, RemoteCapture(memory).fetch(["bad_GBufferA.exr"]) as got:
        read_image_file(got["bad_GBufferA.exr"])
    message = str(info.value)
    assert message.startswith(f"{memory}/bad_GBufferA.exr")
    assert "gbuf-fetch-" not in message
    assert isinstance(info.value.__cause__, CaptureError)  # the local message is kept as the cause


def test_a_remote_frame_decodes_as_the_local_one(make_capture: Callable[..., Path], unreal: Profile,
                                                 memory: str) -> None:
    from tests.conftest import random_canonical

    frames = {f"frame{i:04d}": random_canonical(unreal, 8, 6, seed=i) for i in (1, 2)}
    local = make_capture(unreal, frames, layout="folder")
    upload_tree(local, memory)
    cap = open_capture(local, unreal)
    remote = RemoteCapture(memory)
    listing = set(remote.listing())
    for frame in cap.frames:
        # What the lead's Capture.read does for a URL: relative names, fetch, read the copies.
        rel = dataclasses.replace(frame, files={t: p.relative_to(local) for t, p in frame.files.items()},
                                  folder=frame.folder.relative_to(local))
        names = [p.as_posix() for p in rel.files.values()]
        names += sorted({"camera.json", f"{rel.folder.as_posix()}/camera.json"} & listing)
        assert set(names) <= listing
        with remote.fetch(names) as got:
            decoded = dataclasses.replace(cap, path=got.root).read(got.frame(rel))
        expected = cap.read(frame)
        assert decoded.id == expected.id
        assert sorted(decoded.channels) == sorted(expected.channels)
        for name in expected.channels:
            np.testing.assert_array_equal(decoded.channels[name], expected.channels[name])
        np.testing.assert_array_equal(decoded.valid, expected.valid)


def test_fetch_then_publish_gives_the_bytes_of_a_local_decode(make_capture: Callable[..., Path], unreal: Profile,
                                                               tmp_path: Path, memory: str) -> None:
    from gbuftools.pipeline import decode_dir, frame_to_exr_channels
    from tests.conftest import random_canonical

    local = make_capture(unreal, {f"f{i}": random_canonical(unreal, 6, 4, seed=i) for i in (1, 2)})
    upload_tree(local, f"{memory}/cap")
    decode_dir(local, tmp_path / "out", profile=unreal)
    cap = open_capture(local, unreal)
    remote = RemoteCapture(f"{memory}/cap")
    with RemoteOutput(f"{memory}/out") as out:
        for frame in cap.frames:
            rel = dataclasses.replace(frame, files={t: p.relative_to(local) for t, p in frame.files.items()},
                                      folder=Path())
            with remote.fetch([*(p.as_posix() for p in rel.files.values()), "camera.json"]) as got:
                decoded = dataclasses.replace(cap, path=got.root).read(got.frame(rel))
            write_exr(out.staged(f"{frame.frame_id}.exr"), frame_to_exr_channels(decoded))
            out.publish(f"{frame.frame_id}.exr")
        fs, root = open_fs(out.url)
        for name in ("f1.exr", "f2.exr"):
            assert fs.cat_file(f"{root}/{name}") == (tmp_path / "out" / name).read_bytes()


def test_a_remote_capture_pickles_for_worker_processes(tmp_path: Path) -> None:
    local = write_tree(tmp_path / "cap")
    capture = RemoteCapture(local.as_uri(), cache=tmp_path / "cache")
    clone = pickle.loads(pickle.dumps(capture))
    assert clone == capture
    with clone.fetch(["notes.txt"]) as got:
        assert got["notes.txt"].read_bytes() == b"notes.txt"


def test_a_pickled_remote_capture_fetches_in_a_fresh_process(tmp_path: Path) -> None:
    # fsspec's "dir" file system over a local folder: not a local file system to gbuftools (so
    # the remote code runs), yet shared between processes, unlike memory://.
    local = write_tree(tmp_path / "cap")
    capture = RemoteCapture("dir://", {"path": str(local), "target_protocol": "file"}, cache=tmp_path / "cache")
    assert capture.listing() == sorted(_listing(local))
    code = ("import pickle, sys\n"
            "capture = pickle.loads(sys.stdin.buffer.read())\n"
            "with capture.fetch(['frame0001/GBufferA.exr', 'notes.txt']) as got:\n"
            "    sys.stdout.write(got['frame0001/GBufferA.exr'].read_text() + '|' + got['notes.txt'].read_text())\n")
    proc = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(capture), capture_output=True,
                          cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stderr.decode()
    assert proc.stdout.decode() == "frame0001/GBufferA.exr|notes.txt"
    assert list((tmp_path / "cache").iterdir()) == []


def test_stat_gives_size_and_a_version_that_changes_with_the_file(memory: str) -> None:
    fs, root = open_fs(memory)
    fs.pipe_file(f"{root}/a.exr", b"12345")
    capture = RemoteCapture(memory)
    first = capture.stat(["a.exr"])["a.exr"]
    assert first["size"] == 5 and first["version"] is not None
    fs.pipe_file(f"{root}/a.exr", b"123456")
    second = capture.stat(["a.exr"])["a.exr"]
    assert second["size"] == 6 and second["version"] != first["version"]
    # The listing gives the same facts for every file at once.
    fs.pipe_file(f"{root}/f1/b.exr", b"1")
    assert capture.listing_facts() == {"a.exr": second, "f1/b.exr": capture.stat(["f1/b.exr"])["f1/b.exr"]}
    with pytest.raises(CaptureError, match=rf"^{memory}/b.exr: file not found$"):
        capture.stat(["b.exr"])


def remote_names(url: str) -> list[str]:
    fs, root = open_fs(url)
    return sorted(p[len(root) + 1:] for p in fs.find(root))


@pytest.mark.parametrize("kind", ["memory", "file"])
def test_publish_replaces_whole_files_and_leaves_no_temporary_name(tmp_path: Path, memory: str,
                                                                    kind: str) -> None:
    url = memory if kind == "memory" else (tmp_path / "out").as_uri()
    fs, root = open_fs(url)
    fs.makedirs(f"{root}/images", exist_ok=True)
    fs.pipe_file(f"{root}/images/f1.png", b"old")
    with RemoteOutput(url, staging_parent=tmp_path / "staging") as out:
        out.staged("images/f1.png").write_bytes(b"new picture")
        out.staged("f1.exr").write_bytes(b"exr bytes" * 1000)
        out.publish("images/f1.png")
        assert remote_names(url) == ["images/f1.png"]
        assert fs.cat_file(f"{root}/images/f1.png") == b"new picture"
        out.publish("f1.exr")
        assert remote_names(url) == ["f1.exr", "images/f1.png"]
        assert out.files() == ["f1.exr", "images/f1.png"]
        assert fs.cat_file(f"{root}/f1.exr") == b"exr bytes" * 1000
        # Published files leave local disk: only unpublished ones take space.
        assert [p for p in out.staging.rglob("*") if p.is_file()] == []
        staging = out.staging
    assert not staging.exists()


class FullDiskFileSystem(LocalFileSystem):
    """The local file system with a disk that fills half-way through every upload."""

    protocol = ("gbuf-fulldisk",)

    def put_file(self, lpath: str, rpath: str, callback: Any = None, **kwargs: Any) -> None:
        data = Path(lpath).read_bytes()
        Path(rpath).write_bytes(data[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), rpath)


class NoRenameMemoryFileSystem(MemoryUnder):
    """fsspec's memory file system, refusing every rename."""

    protocol = ("gbuf-norename",)

    def mv(self, path1: str, path2: str, *args: Any, **kwargs: Any) -> None:
        raise PermissionError(errno.EACCES, "rename refused", path2)


def test_a_failed_upload_leaves_the_destination_as_it_was(tmp_path: Path) -> None:
    fsspec.register_implementation("gbuf-fulldisk", FullDiskFileSystem, clobber=True)
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "f1.exr").write_bytes(b"the good old frame")
    url = f"gbuf-fulldisk://{dest.as_posix()}"
    with RemoteOutput(url) as out:
        out.staged("f1.exr").write_bytes(b"a new frame that does not fit")
        with pytest.raises(OutputError, match=rf"^{url}/f1.exr: cannot upload: No space left on device$"):
            out.publish("f1.exr")
        assert out.staged("f1.exr").is_file()  # kept for a retry
    assert sorted(p.name for p in dest.iterdir()) == ["f1.exr"]
    assert (dest / "f1.exr").read_bytes() == b"the good old frame"


def test_a_failed_rename_leaves_the_destination_as_it_was(memory: str) -> None:
    url = NoRenameMemoryFileSystem.url(memory)
    fs, root = open_fs(memory)
    fs.pipe_file(f"{root}/f1.png", b"old")
    with RemoteOutput(url) as out:
        out.staged("f1.png").write_bytes(b"new")
        with pytest.raises(OutputError, match=rf"^{url}/f1.png: cannot upload: rename refused$"):
            out.publish("f1.png")
    assert remote_names(memory) == ["f1.png"]
    assert fs.cat_file(f"{root}/f1.png") == b"old"


def test_remove_stale_deletes_only_interrupted_uploads(memory: str) -> None:
    fs, root = open_fs(memory)
    deep = "voc/SegmentationClass/.f5.00c0ffee.gbuf-upload.png"  # two folders deep, as voc writes
    for rel in ["f1.exr", ".f2.0123abcd.gbuf-upload.exr", "images/.f3.deadbeef.gbuf-upload.png", ".hidden",
                "images/f3.png", ".f4.0123abcd.tmp.exr", deep, "voc/SegmentationClass/f5.png"]:
        fs.pipe_file(f"{root}/{rel}", b"x")
    with RemoteOutput(memory) as out:
        assert sorted(out.remove_stale()) == [".f2.0123abcd.gbuf-upload.exr", "images/.f3.deadbeef.gbuf-upload.png",
                                              deep]
    assert remote_names(memory) == [".f4.0123abcd.tmp.exr", ".hidden", "f1.exr", "images/f3.png",
                                    "voc/SegmentationClass/f5.png"]


def test_names_with_glob_characters_are_published_as_names(tmp_path: Path, memory: str) -> None:
    # fsspec's generic mv reads its paths as globs: shot[1].png would match nothing.
    with RemoteOutput(memory) as out:
        for rel in ("shot[1].png", "a*b?.png"):
            out.staged(rel).write_bytes(rel.encode())
            out.publish(rel)
    assert remote_names(memory) == ["a*b?.png", "shot[1].png"]


def test_exists_read_bytes_facts_and_remove(tmp_path: Path, memory: str) -> None:
    data = b'{"format": "gbuftools-manifest"}\n' * 50000  # over one read chunk
    (tmp_path / "same.json").write_bytes(data)
    with RemoteOutput(memory) as out:
        assert not out.exists("gbuf-manifest.json")
        assert out.read_bytes("gbuf-manifest.json") is None
        assert out.facts("gbuf-manifest.json") is None
        out.publish_bytes("gbuf-manifest.json", data)
        assert out.exists("gbuf-manifest.json")
        assert out.read_bytes("gbuf-manifest.json") == data
        assert out.facts("gbuf-manifest.json") == output_facts(tmp_path / "same.json")
        out.publish_bytes(".gbuf-journal.jsonl.000002", b"{}\n")
        out.publish_bytes(".gbuf-journal.jsonl.000001", b"{}\n")
        out.publish_bytes("sub/.gbuf-journal.jsonl.000003", b"{}\n")
        assert out.names(".gbuf-journal.jsonl.") == [".gbuf-journal.jsonl.000001", ".gbuf-journal.jsonl.000002"]
        assert out.names() == [".gbuf-journal.jsonl.000001", ".gbuf-journal.jsonl.000002", "gbuf-manifest.json"]
        out.remove("gbuf-manifest.json")
        out.remove("gbuf-manifest.json")
        assert not out.exists("gbuf-manifest.json")
    with RemoteOutput(f"{memory}/never-made") as empty:
        assert empty.names() == [] and empty.files() == []


def test_publishing_what_was_not_written_is_an_output_error(memory: str) -> None:
    with RemoteOutput(memory) as out, pytest.raises(OutputError, match=rf"^{memory}/f1.exr: nothing to upload"):
        out.publish("f1.exr")


def test_without_fsspec_the_error_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "fsspec", None)
    monkeypatch.setitem(sys.modules, "fsspec.core", None)
    with pytest.raises(CaptureError,
                       match=r"^s3://bucket/cap: .*needs fsspec.*pip install 'gbuftools\[remote\]' s3fs$"):
        list_capture("s3://bucket/cap")
    with pytest.raises(OutputError, match=r"^gs://bucket/out: .*pip install 'gbuftools\[remote\]' gcsfs$"):
        RemoteOutput("gs://bucket/out")


def test_without_the_store_s_package_the_error_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    registry = sys.modules["fsspec.registry"]
    monkeypatch.delitem(registry._registry, "s3", raising=False)  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "s3fs", None)
    with pytest.raises(CaptureError, match=r"^s3://bucket/cap: the s3:// protocol needs the s3fs package, which "
                                           r"is not installed: pip install 'gbuftools\[remote\]' s3fs"):
        RemoteCapture("s3://bucket/cap").listing()


def test_an_unknown_protocol_is_a_clear_error() -> None:
    with pytest.raises(CaptureError, match=r"^nosuchstore://x/cap: unknown protocol 'nosuchstore'"):
        list_capture("nosuchstore://x/cap")
    with pytest.raises(OutputError, match=r"^nosuchstore://x/out: unknown protocol 'nosuchstore'"):
        RemoteOutput("nosuchstore://x/out")


def test_fetched_frame_maps_relative_paths_under_its_root(tmp_path: Path) -> None:
    from gbuftools.io.capture import FrameFiles

    frame = FrameFiles("f1", {"A": Path("f1/GBufferA.exr")}, (), Path("f1"))
    got = Fetched("memory://cap", tmp_path, {}).frame(frame)
    assert got.files == {"A": tmp_path / "f1" / "GBufferA.exr"} and got.folder == tmp_path / "f1"


def test_importing_gbuftools_does_not_import_fsspec() -> None:
    code = "import sys, gbuftools, gbuftools.io.remote; assert 'fsspec' not in sys.modules, 'fsspec imported'"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr


def test_the_cli_path_type_keeps_urls_whole_and_paths_as_click_gives_them(tmp_path: Path) -> None:
    import click

    from gbuftools.cli._options import LocalPath, PathOrUrl

    assert PathOrUrl().convert("s3://bucket/cap", None, None) == "s3://bucket/cap"
    assert PathOrUrl().convert(str(tmp_path), None, None) == tmp_path
    assert LocalPath("the folder").convert(tmp_path.as_uri(), None, None) == tmp_path
    with pytest.raises(click.BadParameter, match=r"s3://bucket/x: the folder must be a local path"):
        LocalPath("the folder").convert("s3://bucket/x", None, None)


def test_frames_of_a_listing_are_relative_and_bad_ids_name_the_url(unreal: Profile) -> None:
    from gbuftools.io.capture import find_frames

    targets = {t: s.files for t, s in unreal.targets.items()}
    frames = find_frames(Path(), targets, unreal.extensions, needed=["GBufferA"], listing=["f2_GBufferA.exr",
                         "f10_GBufferA.exr", "notes.txt"], where="s3://b/cap")
    assert [(f.frame_id, f.files["GBufferA"], f.folder) for f in frames] == [
        ("f2", Path("f2_GBufferA.exr"), Path()), ("f10", Path("f10_GBufferA.exr"), Path())]
    with pytest.raises(CaptureError, match=r"^s3://b/cap/\.x/GBufferA\.exr: frame '\.x'"):
        find_frames(Path(), targets, unreal.extensions, needed=["GBufferA"], listing=[".x/GBufferA.exr"],
                    where="s3://b/cap")
    with pytest.raises(NoMatchingProfileError, match=r"^s3://b/cap: no frames found"):
        find_frames(Path(), targets, unreal.extensions, needed=["GBufferA"], listing=["notes.txt"], where="s3://b/cap")
