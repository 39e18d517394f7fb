"""gbuftools.io.capture: both layouts, frame order, missing targets, no frames, and camera.json precedence.

Captures are written by the ``make_capture`` fixture through the profiles' real
encoders where the test decodes them; where only file names matter, empty
files stand in, because ``find_frames`` never opens a file.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gbuftools.errors import CaptureError, NoMatchingProfileError
from gbuftools.io.capture import FrameFiles, camera_for, find_frames, natural_key
from gbuftools.pipeline import open_capture
from gbuftools.profiles import Profile, load_profile
from tests.conftest import random_canonical

MakeCapture = Callable[..., Path]
# The targets a job that reads every core channel of unreal-gbuffer needs.
CORE = ("GBufferA", "GBufferB", "GBufferC", "SceneDepth")


def templates(profile: Profile) -> dict[str, tuple[str, ...]]:
    return {t: s.files for t, s in profile.targets.items()}


def frames_of(profile: Profile, capture: Path, needed: tuple[str, ...] = CORE) -> list[FrameFiles]:
    return find_frames(capture, templates(profile), profile.extensions, needed=needed,
                       profile_id=profile.id)


def touch(root: Path, *names: str) -> None:
    for name in names:
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")


def flat_frame(root: Path, frame: str, targets: tuple[str, ...] = CORE) -> None:
    touch(root, *(f"{frame}_{t}.exr" for t in targets))


# ------------------------------------------------------------------ layouts


@pytest.mark.parametrize("layout", ["flat", "folder"])
def test_both_layouts_are_found_with_every_target(unreal: Profile, make_capture: MakeCapture,
                                                  layout: str) -> None:
    frames = {f"shot{i}": random_canonical(unreal, 4, 6, seed=i) for i in (1, 2)}
    root = make_capture(unreal, frames, layout=layout)
    found = frames_of(unreal, root, needed=(*CORE, "CustomStencil"))
    assert [f.frame_id for f in found] == ["shot1", "shot2"]
    for f in found:
        assert f.missing == ()
        assert f.folder == (root if layout == "flat" else root / f.frame_id)
        expected = {t: (root / f"{f.frame_id}_{t}.exr" if layout == "flat"
                        else root / f.frame_id / f"{t}.exr") for t in (*CORE, "CustomStencil")}
        assert f.files == expected


def test_both_layouts_decode_to_the_same_frames(unreal: Profile, make_capture: MakeCapture,
                                                tmp_path: Path) -> None:
    # Discovery must hand each target its own file: swapped files would decode differently.
    frames = {f"shot{i}": random_canonical(unreal, 4, 6, seed=i) for i in (1, 2)}
    flat = make_capture(unreal, frames, layout="flat", folder=tmp_path / "flat")
    nested = make_capture(unreal, frames, layout="folder", folder=tmp_path / "nested")
    a, b = list(open_capture(flat, unreal)), list(open_capture(nested, unreal))
    assert [f.id for f in a] == [f.id for f in b] == ["shot1", "shot2"]
    for fa, fb, frame_id in zip(a, b, frames, strict=True):
        assert set(fa.channels) == set(fb.channels)
        for name in fa.channels:
            assert np.array_equal(fa.channels[name], fb.channels[name]), name
        # And the decoded values are those that were encoded (8-bit roughness: half a code).
        assert np.allclose(fa.channels["roughness"], frames[frame_id]["roughness"], atol=0.5 / 255 + 1e-6)


def test_flat_layout_with_frame_ids_holding_underscores(unreal: Profile, tmp_path: Path) -> None:
    flat_frame(tmp_path, "shot_01_take_2")
    flat_frame(tmp_path, "HighresScreenshot_00012")
    found = frames_of(unreal, tmp_path)
    assert [f.frame_id for f in found] == ["HighresScreenshot_00012", "shot_01_take_2"]
    assert found[1].files["GBufferA"] == tmp_path / "shot_01_take_2_GBufferA.exr"


def test_a_name_that_only_ends_in_a_newline_after_the_extension_is_not_a_target(unreal: Profile,
                                                                                  tmp_path: Path) -> None:
    # "$" also matches before a final newline: "f1_GBufferA.exr\n" passed for f1's GBufferA.
    flat_frame(tmp_path, "f1", ("GBufferB", "GBufferC", "SceneDepth"))
    touch(tmp_path, "f1_GBufferA.exr\n")
    (frame,) = frames_of(unreal, tmp_path)
    assert frame.missing == ("GBufferA",) and "GBufferA" not in frame.files
    touch(tmp_path, "f1_GBufferA.exr")
    (frame,) = frames_of(unreal, tmp_path)
    assert frame.files["GBufferA"] == tmp_path / "f1_GBufferA.exr"


def test_target_names_that_extend_another_are_kept_apart(unreal: Profile, tmp_path: Path) -> None:
    # SceneDepth may also be saved as SceneDepthZ; neither name may swallow the other's frame id.
    flat_frame(tmp_path, "f1", ("GBufferA", "GBufferB", "GBufferC"))
    touch(tmp_path, "f1_SceneDepthZ.exr")
    (frame,) = frames_of(unreal, tmp_path)
    assert frame.frame_id == "f1" and frame.files["SceneDepth"] == tmp_path / "f1_SceneDepthZ.exr"


@pytest.mark.parametrize("layout", ["flat", "folder"])
def test_frames_come_in_natural_order(unreal: Profile, tmp_path: Path, layout: str) -> None:
    ids = ["frame10", "frame2", "frame1", "frame0100", "frame9"]
    for frame_id in ids:
        if layout == "flat":
            flat_frame(tmp_path, frame_id)
        else:
            touch(tmp_path, *(f"{frame_id}/{t}.exr" for t in CORE))
    assert [f.frame_id for f in frames_of(unreal, tmp_path)] == \
        ["frame1", "frame2", "frame9", "frame10", "frame0100"]


def test_natural_key_orders_numbers_by_value() -> None:
    names = ["shot10_b", "shot2_b", "shot2_a", "shot", "shot1"]
    assert sorted(names, key=natural_key) == ["shot", "shot1", "shot2_a", "shot2_b", "shot10_b"]


def test_extension_case_is_ignored(unreal: Profile, tmp_path: Path) -> None:
    # Windows tools write GBufferA.EXR as readily as .exr.
    touch(tmp_path, *(f"f1_{t}.EXR" for t in CORE))
    (frame,) = frames_of(unreal, tmp_path)
    assert frame.files["GBufferB"] == tmp_path / "f1_GBufferB.EXR"


def test_a_frame_missing_a_needed_target_is_reported_in_missing(unreal: Profile, tmp_path: Path) -> None:
    flat_frame(tmp_path, "f1")
    flat_frame(tmp_path, "f2", ("GBufferA", "GBufferC", "SceneDepth"))
    f1, f2 = frames_of(unreal, tmp_path)
    assert f1.missing == ()
    assert f2.frame_id == "f2" and f2.missing == ("GBufferB",)
    assert "GBufferB" not in f2.files
    # An optional target that this run does not need is not "missing".
    assert "CustomStencil" not in f1.files and "CustomStencil" not in f1.missing


def test_a_frame_holding_only_unneeded_targets_is_not_a_frame(unreal: Profile, tmp_path: Path) -> None:
    flat_frame(tmp_path, "f1")
    touch(tmp_path, "f2_CustomStencil.png")
    assert [f.frame_id for f in frames_of(unreal, tmp_path)] == ["f1"]


def test_unrelated_files_are_ignored(unreal: Profile, tmp_path: Path) -> None:
    flat_frame(tmp_path, "f1")
    touch(tmp_path,
          "notes.txt", "camera.json", "f1_camera.json", "f1_FinalImage.png",  # not targets
          "f1_GBufferA.jpg", "f1_GBufferB.exr.bak", "f1_GBufferBB.exr",      # near misses
          ".f9_GBufferA.exr", ".cache/f8_GBufferA.exr",                       # hidden
          "thumbs/preview.png", "deep/nested/GBufferA.exr")                  # other folders
    (frame,) = frames_of(unreal, tmp_path)
    assert frame.frame_id == "f1" and frame.missing == ()
    assert frame.files == {t: tmp_path / f"f1_{t}.exr" for t in CORE}


# ---------------------------------------------------------------- no frames


def test_no_frames_lists_every_template_tried_and_what_the_folder_holds(unreal: Profile,
                                                                        tmp_path: Path) -> None:
    touch(tmp_path, "image_0001.png", "readme.txt")
    with pytest.raises(NoMatchingProfileError) as err:
        frames_of(unreal, tmp_path)
    msg = str(err.value)
    assert str(tmp_path) in msg and "unreal-gbuffer" in msg
    for target in CORE:
        assert f"{target}: {{frame}}_{target}, {{frame}}/{target}" in msg, target
    assert "exr, png, tif, tiff" in msg
    assert "image_0001.png" in msg and "readme.txt" in msg


def test_an_empty_capture_folder_says_so(unreal: Profile, tmp_path: Path) -> None:
    with pytest.raises(NoMatchingProfileError, match="the folder holds no files"):
        frames_of(unreal, tmp_path)


def test_a_capture_of_another_profile_matches_no_frames(make_capture: MakeCapture, tmp_path: Path) -> None:
    viz = load_profile("unreal-bufferviz")
    root = make_capture(viz, {"HighresScreenshot00000": random_canonical(viz, 3, 3)})
    with pytest.raises(NoMatchingProfileError, match="GBufferA"):
        frames_of(load_profile("unreal-gbuffer"), root)


def test_capture_folder_that_is_missing_or_a_file(unreal: Profile, tmp_path: Path) -> None:
    with pytest.raises(CaptureError, match="capture folder not found") as err:
        frames_of(unreal, tmp_path / "nope")
    assert str(tmp_path / "nope") in str(err.value)
    touch(tmp_path, "file.exr")
    with pytest.raises(CaptureError, match="not a folder"):
        frames_of(unreal, tmp_path / "file.exr")


# ------------------------------------------------------------------- camera


def write_json(path: Path, data: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def test_camera_precedence_in_the_folder_layout(unreal: Profile, tmp_path: Path) -> None:
    touch(tmp_path, *(f"f1/{t}.exr" for t in CORE), *(f"f2/{t}.exr" for t in CORE))
    # Each key is set at a different depth of the precedence chain, so one lookup shows every rank.
    write_json(tmp_path / "camera.json", {"near": 1.0, "a": 1.0, "b": 1.0, "c": 1.0, "fov_deg": 90})
    write_json(tmp_path / "f1" / "camera.json", {"near": 2.0, "b": 2.0, "c": 2.0, "label": "cam A"})
    write_json(tmp_path / "f1_camera.json", {"near": 3.0, "c": 3.0})
    f1, f2 = frames_of(unreal, tmp_path)
    camera, used = camera_for(tmp_path, f1, {"near": 4.0}, required=("near",))
    assert camera == {"near": 4.0, "a": 1.0, "b": 2.0, "c": 3.0, "fov_deg": 90.0}  # strings skipped
    assert used == [str(tmp_path / "camera.json"), str(tmp_path / "f1" / "camera.json"),
                    str(tmp_path / "f1_camera.json")]
    # Another frame sees only the capture-wide file.
    camera2, used2 = camera_for(tmp_path, f2, required=("near",))
    assert camera2 == {"near": 1.0, "a": 1.0, "b": 1.0, "c": 1.0, "fov_deg": 90.0}
    assert used2 == [str(tmp_path / "camera.json")]


def test_a_camera_file_changed_during_a_run_is_read_again(unreal: Profile, tmp_path: Path) -> None:
    # Camera files are kept parsed between frames while their inode, size and mtime stay put,
    # once they are a few seconds old (a newer one could change again within its mtime's tick).
    flat_frame(tmp_path, "f1")
    (f1,) = frames_of(unreal, tmp_path)
    camera = tmp_path / "camera.json"
    past = time.time_ns() - 3_600 * 10**9

    def write(data: dict[str, float], mtime_ns: int) -> None:
        write_json(camera, data)
        os.utime(camera, ns=(mtime_ns, mtime_ns))

    write({"near": 1.0}, past)
    assert camera_for(tmp_path, f1)[0] == {"near": 1.0}
    write({"near": 2.0}, past + 10**9)  # same size: only the mtime tells
    assert camera_for(tmp_path, f1)[0] == {"near": 2.0}
    write({"near": 30.0, "far": 9.0}, past + 2 * 10**9)
    got, used = camera_for(tmp_path, f1)
    assert got == {"near": 30.0, "far": 9.0} and used == [str(camera)]
    got["near"] = -1.0  # the caller's copy, not the one kept
    assert camera_for(tmp_path, f1)[0]["near"] == 30.0
    # A fresh file is read again even when nothing in its stamp moved.
    now = time.time_ns()
    write({"near": 4.0}, now)
    assert camera_for(tmp_path, f1)[0] == {"near": 4.0}
    write({"near": 5.0}, now)
    assert camera_for(tmp_path, f1)[0] == {"near": 5.0}
    camera.unlink()
    assert camera_for(tmp_path, f1) == ({}, [])
    camera.mkdir()  # a folder of that name is no camera file
    assert camera_for(tmp_path, f1) == ({}, [])


def test_camera_precedence_in_the_flat_layout(unreal: Profile, tmp_path: Path) -> None:
    flat_frame(tmp_path, "f1")
    write_json(tmp_path / "camera.json", {"near": 1.0, "a": 1.0})
    write_json(tmp_path / "f1_camera.json", {"near": 3.0})
    (f1,) = frames_of(unreal, tmp_path)
    assert camera_for(tmp_path, f1)[0] == {"near": 3.0, "a": 1.0}
    assert camera_for(tmp_path, f1, {"a": 5.0})[0] == {"near": 3.0, "a": 5.0}


def test_camera_precedence_reaches_the_decoded_depth(unreal: Profile, make_capture: MakeCapture) -> None:
    canon = random_canonical(unreal, 4, 5)
    root = make_capture(unreal, {"f1": canon}, layout="folder", near=10.0)  # root camera.json: near 10

    def depth_at(camera: dict[str, float] | None = None) -> np.ndarray:
        return next(iter(open_capture(root, unreal, channels=["depth"], camera=camera))).channels["depth"]

    reference = depth_at()
    assert np.allclose(reference, canon["depth"], rtol=1e-5)
    # Depth is near / DeviceZ, so a frame folder's near of 20 doubles it, and --camera wins over both.
    write_json(root / "f1" / "camera.json", {"near": 20.0})
    assert np.allclose(depth_at(), 2 * reference, rtol=1e-6)
    assert np.allclose(depth_at(camera={"near": 10.0}), reference, rtol=1e-6)


def test_missing_camera_parameter_names_the_fix(unreal: Profile, tmp_path: Path) -> None:
    touch(tmp_path, *(f"f7/{t}.exr" for t in CORE))
    write_json(tmp_path / "camera.json", {"fov_deg": 75.0})  # a camera file without near
    (frame,) = frames_of(unreal, tmp_path)
    with pytest.raises(CaptureError) as err:
        camera_for(tmp_path, frame, required=("near",))
    msg = str(err.value)
    assert "frame f7" in msg and "near" in msg
    # Folder layout: the per-frame file suggested is the frame folder's own camera.json.
    assert str(tmp_path / "camera.json") in msg and str(tmp_path / "f7" / "camera.json") in msg
    assert "--camera near=VALUE" in msg and '{"near": 10.0}' in msg
    # An override is enough on its own.
    assert camera_for(tmp_path, frame, {"near": 10.0}, required=("near",))[0]["near"] == 10.0


@pytest.mark.parametrize(("content", "phrase"), [
    (b'{"near": 10.0,', "cannot read camera parameters"),
    (b"[10.0]", "must be a JSON object, found list"),
    (b'{"near": NaN}', "'near' must be finite"),
    (b'{"near": 1e999}', "'near' must be finite"),
    (b'{"near": 10.0, "name": "caf\xe9"}', "cannot read camera parameters"),
])
@pytest.mark.parametrize("where", ["capture", "frame folder", "frame file"])
def test_malformed_camera_json_names_the_file(unreal: Profile, tmp_path: Path, content: bytes,
                                              phrase: str, where: str) -> None:
    touch(tmp_path, *(f"f1/{t}.exr" for t in CORE))
    write_json(tmp_path / "camera.json", {"near": 10.0})
    bad = {"capture": tmp_path / "camera.json", "frame folder": tmp_path / "f1" / "camera.json",
           "frame file": tmp_path / "f1_camera.json"}[where]
    bad.write_bytes(content)
    (frame,) = frames_of(unreal, tmp_path)
    with pytest.raises(CaptureError) as err:
        camera_for(tmp_path, frame, required=("near",))
    assert str(bad) in str(err.value) and phrase in str(err.value)


def test_a_symlink_that_leaves_the_capture_folder_is_refused(tmp_path: Path) -> None:
    import shutil

    from gbuftools.errors import CaptureError
    from gbuftools.pipeline import open_capture

    root = Path(__file__).resolve().parents[2] / "sample_dumps" / "unreal-gbuffer"
    capture = tmp_path / "cap"
    shutil.copytree(root, capture)
    outside = tmp_path / "elsewhere.png"
    shutil.copy(capture / "frame0012" / "GBufferB.png", outside)
    (capture / "frame0012" / "GBufferB.png").unlink()
    (capture / "frame0012" / "GBufferB.png").symlink_to(outside)
    with pytest.raises(CaptureError, match=r"frame0012: a symlink to .*elsewhere\.png, outside the capture folder"):
        open_capture(capture, "unreal-gbuffer")
    # A link that stays inside the folder is followed as usual.
    (capture / "frame0012" / "GBufferB.png").unlink()
    (capture / "frame0012" / "GBufferB.png").symlink_to(capture / "frame0000" / "GBufferB.png")
    assert len(open_capture(capture, "unreal-gbuffer").frames) == 3
