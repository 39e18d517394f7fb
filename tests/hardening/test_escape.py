"""Nothing escapes: profile templates, symlinks and frame ids cannot reach outside the capture, writes stay in --output.

Every case runs a real ``gbuf`` command on a copy of the Unreal sample capture
in tmp_path. A refusal must exit 3 with a message naming the file, frame or key
path and write nothing; a file planted outside (the "victim") must keep its bytes.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from gbuftools.errors import CaptureError
from gbuftools.io import read_raw
from gbuftools.io.capture import check_frame_id
from tests.hardening.helpers import (
    GBUFFER,
    RULES,
    UNREAL_TOML,
    assert_refused,
    copy_capture,
    edited_profile,
    run,
)

VICTIM_BYTES = b"outside --output: must never change"
GBUFFER_A_FILES = 'files = ["{frame}_GBufferA", "{frame}/GBufferA"]'
IMAGE_FILES = 'files = ["{frame}/FinalImage", "{frame}_FinalImage", "{frame}"]'


@pytest.fixture
def cap(tmp_path: Path) -> Path:
    return copy_capture(tmp_path / "cap")


@pytest.fixture
def victim(tmp_path: Path) -> Path:
    path = tmp_path / "victim" / "victim.bin"
    path.parent.mkdir()
    path.write_bytes(VICTIM_BYTES)
    return path


# ------------------------------------------------------------------ templates in profiles


OUTSIDE_TEMPLATES = [
    "../{frame}_GBufferA",
    "{frame}/../../GBufferA",
    "{frame}/..",
    "..\\{frame}_GBufferA",
    "/tmp/{frame}_GBufferA",
    "\\\\server\\share\\{frame}",
    "C:\\captures\\{frame}",
    "C:{frame}_GBufferA",
]


@pytest.mark.parametrize("table", ["targets", "image"])
@pytest.mark.parametrize("template", OUTSIDE_TEMPLATES)
def test_a_template_naming_a_path_outside_the_capture_is_refused(tmp_path: Path, cap: Path, table: str,
                                                                  template: str) -> None:
    old, key = (GBUFFER_A_FILES, "targets.GBufferA.files") if table == "targets" else (IMAGE_FILES, "image.files")
    # A TOML literal string keeps the backslashes as written.
    profile = edited_profile(tmp_path / "outside.toml", {old: f"files = ['{template}']"})
    out = tmp_path / "out"
    code, stdout, err = run("decode", cap, "--profile", profile, "--output", out)
    assert_refused(code, stdout, err, str(profile), key, "inside the capture folder", repr(template))
    assert not out.exists()


def test_the_same_templates_inside_the_capture_are_accepted(tmp_path: Path, cap: Path) -> None:
    # Control for the case above: the edit itself is sound, only the path is refused.
    profile = edited_profile(tmp_path / "inside.toml", {GBUFFER_A_FILES: "files = ['{frame}/GBufferA']",
                                                        IMAGE_FILES: "files = ['{frame}/FinalImage']"})
    code, _, err = run("decode", cap, "--profile", profile, "--output", tmp_path / "out")
    assert code == 0, err


# ------------------------------------------------------------------ symlinks in the capture


def _outside_copy(tmp_path: Path, name: str = "GBufferB.png") -> Path:
    outside = tmp_path / "elsewhere" / name
    outside.parent.mkdir(exist_ok=True)
    shutil.copy(GBUFFER / "frame0012" / name, outside)
    return outside


def link_file_absolute(tmp_path: Path, cap: Path) -> Path:
    link = cap / "frame0012" / "GBufferB.png"
    link.unlink()
    link.symlink_to(_outside_copy(tmp_path))
    return link


def link_file_relative(tmp_path: Path, cap: Path) -> Path:
    _outside_copy(tmp_path)
    link = cap / "frame0012" / "GBufferB.png"
    link.unlink()
    link.symlink_to(Path("..", "..", "elsewhere", "GBufferB.png"))
    return link


def link_chain_through_the_capture(tmp_path: Path, cap: Path) -> Path:
    # The first hop stays inside; the second leaves.
    hop = cap / "frame0000" / "not-a-target.png"
    hop.symlink_to(_outside_copy(tmp_path))
    link = cap / "frame0012" / "GBufferB.png"
    link.unlink()
    link.symlink_to(hop)
    return link


def link_frame_folder(tmp_path: Path, cap: Path) -> Path:
    outside = tmp_path / "elsewhere" / "frame0012"
    outside.parent.mkdir()
    shutil.move(cap / "frame0012", outside)
    (cap / "frame0012").symlink_to(outside, target_is_directory=True)
    return cap / "frame0012"


def link_file_flat_layout(tmp_path: Path, cap: Path) -> Path:
    # The flat layout: <frame>_<Target>.<ext> side by side in the capture folder.
    for frame in ("frame0000", "frame0012"):
        for f in sorted((cap / frame).iterdir()):
            f.rename(cap / f"{frame}_{f.name}")
        (cap / frame).rmdir()
    link = cap / "frame0012_GBufferB.png"
    link.unlink()
    link.symlink_to(_outside_copy(tmp_path))
    return link


@pytest.mark.parametrize("plant", [link_file_absolute, link_file_relative, link_chain_through_the_capture,
                                   link_frame_folder, link_file_flat_layout])
@pytest.mark.parametrize("command", ["decode", "evaluate"])
def test_a_symlink_leaving_the_capture_is_refused(tmp_path: Path, cap: Path, plant: Callable[[Path, Path], Path],
                                                  command: str) -> None:
    link = plant(tmp_path, cap)
    out = tmp_path / "out"
    args = ["--output", out] if command == "decode" else ["--rules", RULES, "--output", out]
    code, stdout, err = run(command, cap, "--profile", "unreal-gbuffer", *args)
    assert_refused(code, stdout, err, "frame0012", "a symlink to", str(tmp_path / "elsewhere"),
                   "outside the capture folder")
    assert str(link.parent if plant is link_frame_folder else link) in err
    assert not out.exists()


def test_symlinks_that_stay_inside_the_capture_are_read(tmp_path: Path, cap: Path) -> None:
    # Controls: a link to a file of the same capture, and a capture folder reached through a link.
    link = cap / "frame0012" / "CustomStencil.png"
    link.unlink()
    link.symlink_to(Path("..", "frame0000", "CustomStencil.png"))
    via = tmp_path / "via-link"
    via.symlink_to(cap, target_is_directory=True)
    code, _, err = run("decode", via, "--profile", "unreal-gbuffer", "--output", tmp_path / "out")
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "out").glob("*.exr")) == ["frame0000.exr", "frame0012.exr"]


def test_a_final_image_linked_outside_the_capture_is_refused(tmp_path: Path, cap: Path) -> None:
    secret = _outside_copy(tmp_path, "FinalImage.png")
    link = cap / "frame0012" / "FinalImage.png"
    link.unlink()
    link.symlink_to(secret)
    out = tmp_path / "out"
    code, stdout, err = run("export", cap, "--profile", "unreal-gbuffer", "--rules", RULES, "--format", "ids",
                            "--output", out)
    assert_refused(code, stdout, err, str(link), "outside the capture folder")
    assert not (out / "images" / "frame0012.png").exists()


# ------------------------------------------------------------------ frame ids


def _prefixed_profile(tmp_path: Path) -> Path:
    """Targets in ``x_<frame>/`` folders while the final image stays at ``<frame>/FinalImage``:
    a legal profile under which a folder ``x_..`` would make the frame id ``..`` and put the
    image at ``<capture>/../FinalImage``."""
    text = UNREAL_TOML.read_text(encoding="utf-8").replace('id = "unreal-gbuffer"', 'id = "prefixed"')
    text = text.replace('"{frame}/', '"x_{frame}/')
    old_image = 'files = ["x_{frame}/FinalImage", "{frame}_FinalImage", "{frame}"]'
    assert old_image in text, "the shipped profile changed: update the test"
    path = tmp_path / "prefixed.toml"
    path.write_text(text.replace(old_image, 'files = ["{frame}/FinalImage"]'), encoding="utf-8")
    return path


COMMANDS = {
    "decode": [],
    "segment": ["--rules", RULES],
    "evaluate": ["--rules", RULES],
    "export": ["--rules", RULES, "--format", "ids"],
}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("frame_id", ["..", ".hidden"])
def test_a_frame_id_that_is_dot_dot_or_hidden_is_refused(tmp_path: Path, cap: Path, command: str,
                                                          frame_id: str) -> None:
    profile = _prefixed_profile(tmp_path)
    (cap / "frame0000").rename(cap / "x_frame0000")
    (cap / "frame0012").rename(cap / f"x_{frame_id}")
    # What the image template would reach for frame "..": the capture's parent folder.
    shutil.copy(GBUFFER / "frame0012" / "FinalImage.png", tmp_path / "FinalImage.png")
    out = tmp_path / ("out.json" if command == "evaluate" else "out")
    code, stdout, err = run(command, cap, "--profile", profile, *COMMANDS[command], "--output", out)
    assert_refused(code, stdout, err, f"frame {frame_id!r}", str(cap / f"x_{frame_id}"), "starts with a dot",
                   "rename the file or folder")
    assert not out.exists()


def test_the_prefixed_profile_works_on_plain_frame_ids(tmp_path: Path, cap: Path) -> None:
    # Control: the same profile and layout with ordinary names export every frame.
    profile = _prefixed_profile(tmp_path)
    for frame in ("frame0000", "frame0012"):
        (cap / frame).rename(cap / f"x_{frame}")
    code, _, err = run("decode", cap, "--profile", profile, "--output", tmp_path / "out")
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "out").glob("*.exr")) == ["frame0000.exr", "frame0012.exr"]


@pytest.mark.parametrize("name", ["a\\b", "a\nb", "a\tb", "a\x7fb", "a\x1bb"])
def test_a_frame_id_with_a_separator_or_control_character_is_refused(tmp_path: Path, cap: Path,
                                                                      name: str) -> None:
    (cap / "frame0012").rename(cap / name)
    out = tmp_path / "out"
    code, stdout, err = run("decode", cap, "--profile", "unreal-gbuffer", "--output", out)
    assert_refused(code, stdout, err, f"frame {name!r}", "path separator or control character")
    assert not out.exists()


def test_a_frame_id_with_spaces_and_non_ascii_letters_is_fine(tmp_path: Path, cap: Path) -> None:
    (cap / "frame0012").rename(cap / "plan 12 é")
    code, _, err = run("decode", cap, "--profile", "unreal-gbuffer", "--output", tmp_path / "out")
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "out").glob("*.exr")) == ["frame0000.exr", "plan 12 é.exr"]


def test_two_frames_whose_outputs_share_a_name_are_refused(tmp_path: Path, cap: Path) -> None:
    (cap / "frame0012").rename(cap / "frame0000_preview")
    out = tmp_path / "out"
    code, stdout, err = run(*_segment(cap, out))
    assert_refused(code, stdout, err, "frame0000_preview.png", "frame0000", "frame0000_preview")
    assert not out.exists() or not any(out.glob("*.png"))


@pytest.mark.parametrize("frame_id", ["a\x00b", "a/b", "/", "", "."])
def test_ids_no_posix_file_name_can_hold_are_refused_too(frame_id: str) -> None:
    # NUL and "/" cannot come from a POSIX listing; the check still holds for any caller.
    with pytest.raises(CaptureError, match="rename the file or folder"):
        check_frame_id(frame_id, Path("capture/x"))


# ------------------------------------------------------------------ symlinks inside --output


def _decode(cap: Path, out: Path, *extra: str) -> list[str | Path]:
    return ["decode", cap, "--profile", "unreal-gbuffer", "--output", out, *extra]


def _segment(cap: Path, out: Path, *extra: str) -> list[str | Path]:
    return ["segment", cap, "--profile", "unreal-gbuffer", "--rules", RULES, "--output", out, *extra]


def _export(cap: Path, out: Path, *extra: str) -> list[str | Path]:
    return ["export", cap, "--profile", "unreal-gbuffer", "--rules", RULES, "--format", "ids", "--output", out,
            *extra]


Build = Callable[..., list[str | Path]]


def _evaluate(option: str) -> Build:
    def build(cap: Path, out: Path, *extra: str) -> list[str | Path]:
        gate = ["--fail-under", "mean_iou=0.5"] if option == "--junit" else []
        return ["evaluate", cap, "--profile", "unreal-gbuffer", "--rules", RULES, option, out / "report", *gate,
                *extra]
    return build


@pytest.mark.parametrize(("build", "name", "check"), [
    (_decode, "frame0000.exr", "exr"),
    (_segment, "frame0000_preview.png", "image"),
    (_export, "ids/frame0000.png", "image"),
    (_evaluate("--output"), "report", "json"),
    (_evaluate("--html"), "report", "html"),
    (_evaluate("--junit"), "report", "xml"),
], ids=["decode", "segment", "export", "evaluate-output", "evaluate-html", "evaluate-junit"])
def test_an_output_symlinked_outside_is_replaced_never_written_through(tmp_path: Path, cap: Path, victim: Path,
                                                                        build: Build, name: str, check: str) -> None:
    out = tmp_path / "out"
    link = out / name
    link.parent.mkdir(parents=True)
    link.symlink_to(victim)
    code, stdout, err = run(*build(cap, out))
    assert_refused(code, stdout, err, "--overwrite")
    assert link.is_symlink() and victim.read_bytes() == VICTIM_BYTES
    code, _, err = run(*build(cap, out, "--overwrite"))
    assert code == 0, err
    # The rename replaced the link itself: the output is a regular file, the victim is untouched.
    assert not link.is_symlink() and link.is_file()
    assert victim.read_bytes() == VICTIM_BYTES
    if check == "exr":
        assert "roughness" in read_raw(link)[0]
    elif check == "image":
        assert link.read_bytes().startswith(b"\x89PNG")
    elif check == "json":
        assert json.loads(link.read_text())["format"]
    else:
        assert link.read_bytes().lstrip().startswith(b"<")


def test_a_dangling_symlink_in_the_output_is_replaced_not_followed(tmp_path: Path, cap: Path) -> None:
    target = tmp_path / "victim-dir" / "created-through-the-link.exr"
    target.parent.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "frame0000.exr").symlink_to(target)
    code, _, err = run(*_decode(cap, out))
    assert code == 0, err
    assert not target.exists() and not any(target.parent.iterdir())
    assert not (out / "frame0000.exr").is_symlink()


def test_a_symlinked_sub_folder_of_the_output_is_not_written_through(tmp_path: Path, cap: Path) -> None:
    elsewhere = tmp_path / "victim-dir"
    elsewhere.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "ids").symlink_to(elsewhere, target_is_directory=True)
    code, stdout, err = run(*_export(cap, out, "--overwrite"))
    assert not any(elsewhere.iterdir())
    assert_refused(code, stdout, err, str(out / "ids"), "symlink")


def test_an_export_manifest_cannot_make_overwrite_delete_files_outside(tmp_path: Path, cap: Path,
                                                                       victim: Path) -> None:
    # --overwrite removes files the previous export.json listed; a forged list must not reach out.
    out = tmp_path / "out"
    out.mkdir()
    inside_link = out / "link.png"
    inside_link.symlink_to(victim)
    listed = {"../victim/victim.bin": "0" * 64, str(victim): "0" * 64, "link.png": "0" * 64}
    (out / "export.json").write_text(json.dumps({
        "format": "gbuftools-export", "frames": [{"files": listed}], "aggregates": {"../../victim.bin": ""}}))
    code, _, err = run(*_export(cap, out, "--overwrite"))
    assert code == 0, err
    assert victim.read_bytes() == VICTIM_BYTES
    assert inside_link.is_symlink()
    assert json.loads((out / "export.json").read_text())["totals"]["frames"] == 2
