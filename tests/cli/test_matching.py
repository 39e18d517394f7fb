"""Profile matching for `gbuf inspect` without --profile, and refusal of undecodable captures."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from gbuftools.cli import cli
from gbuftools.sample_dumps import DUMPS

ROOT = Path(__file__).resolve().parents[2]


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.mark.parametrize("dump", sorted(DUMPS))
def test_every_sample_dump_is_recognised_without_a_profile(dump: str) -> None:
    code, out, err = run("inspect", str(ROOT / "sample_dumps" / dump))
    assert code == 0, err
    assert out.startswith(f"capture {ROOT / 'sample_dumps' / dump}: profile {DUMPS[dump].profile},")


def test_a_multilayer_profile_rejects_exr_files_without_its_channels(tmp_path: Path) -> None:
    # {frame}.exr matches any EXR; the Blender profile must look at the channels.
    shutil.copy(ROOT / "sample_dumps" / "cryengine" / "frame0000_ZTarget.exr", tmp_path / "shot.exr")
    code, _, err = run("inspect", str(tmp_path))
    assert code == 3 and "blender:" in err and "Depth.Z" in err


def test_several_matches_are_listed_and_none_is_chosen(tmp_path: Path) -> None:
    both = tmp_path / "both"
    shutil.copytree(ROOT / "sample_dumps" / "unreal-bufferviz", both)
    for frame in (ROOT / "sample_dumps" / "unreal-gbuffer").iterdir():
        if frame.is_dir():
            shutil.copytree(frame, both / frame.name)
    code, _, err = run("inspect", str(both))
    assert code == 3
    assert "several profiles match (unreal-bufferviz, unreal-gbuffer)" in err and "--profile" in err
    code, out, _ = run("inspect", str(both), "--profile", "unreal-gbuffer")
    assert code == 0 and "frame0012" in out


def test_a_substrate_capture_is_refused_with_the_reason(tmp_path: Path) -> None:
    capture = tmp_path / "substrate"
    shutil.copytree(ROOT / "sample_dumps" / "unreal-gbuffer", capture)
    shutil.copy(capture / "frame0012" / "SceneDepth.exr", capture / "frame0012" / "Substrate.TopLayerTexture.exr")
    code, _, err = run("evaluate", str(capture), "-p", "unreal-gbuffer", "-r",
                       str(ROOT / "examples" / "rules" / "sample_scene.toml"))
    assert code == 3 and "Substrate.TopLayerTexture.exr" in err and "Substrate capture" in err
    code, _, err = run("inspect", str(capture))
    assert code == 3 and "unreal-gbuffer: refuses the capture" in err


def test_a_mobile_deferred_gbuffera_is_refused(tmp_path: Path) -> None:
    """UE mobile deferred stores an octahedral pair in GBufferA.rg: not unit-length biased XYZ."""
    import numpy as np
    import OpenEXR

    capture = tmp_path / "mobile"
    shutil.copytree(ROOT / "sample_dumps" / "unreal-gbuffer", capture)
    path = capture / "frame0012" / "GBufferA.exr"
    ch = {k: v.pixels.copy() for k, v in OpenEXR.File(str(path), separate_channels=True).parts[0].channels.items()}
    n = 2 * np.stack([ch["R"], ch["G"], ch["B"]], -1).astype(np.float32) - 1
    octa = n[..., :2] / np.abs(n).sum(-1, keepdims=True)
    ch["R"], ch["G"] = ((octa * 0.5 + 0.5).astype(np.float16)).transpose(2, 0, 1)
    ch["B"] = np.full_like(ch["B"], 0.5)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, ch).write(str(path))
    code, _, err = run("decode", str(capture), "-p", "unreal-gbuffer", "--fail-fast", "-o", str(tmp_path / "out"))
    assert code == 3
    assert "frame frame0012: channel normal" in err and "not unit length" in err and "mobile" in err
