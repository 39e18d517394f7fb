"""Multi-part EXR captures decode like one file per target, and lossy codecs are flagged."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from gbuftools.encode import encode
from gbuftools.errors import LossyCompressionWarning
from gbuftools.io.exr import read_exr
from gbuftools.pipeline import open_capture
from gbuftools.profiles import load_profile
from tests.conftest import random_canonical

ROOT = Path(__file__).resolve().parents[2]


def _one_file_profile(tmp_path: Path) -> Path:
    """unreal-gbuffer with every target read from one multi-part file <frame>.exr."""
    text = (ROOT / "engine_profiles" / "unreal-gbuffer.toml").read_text()
    for target in ("GBufferA", "GBufferB", "GBufferC", "CustomStencil", "GBufferD", "GBufferE",
                   "GBufferF", "Velocity"):
        text = text.replace(f'files = ["{{frame}}_{target}", "{{frame}}/{target}"]', 'files = ["{frame}"]')
    text = text.replace('files = ["{frame}_SceneDepth", "{frame}/SceneDepth", "{frame}_SceneDepthZ", '
                        '"{frame}/SceneDepthZ"]', 'files = ["{frame}"]')
    text = text.replace('id = "unreal-gbuffer"', 'id = "unreal-gbuffer-multipart"')
    path = tmp_path / "multipart.toml"
    path.write_text(text)
    return path


def test_multipart_exr_targets_are_found_by_part_name(tmp_path: Path,
                                                      make_capture: Callable[..., Path]) -> None:
    profile = load_profile("unreal-gbuffer")
    values = random_canonical(profile, 6, 10, seed=7)
    separate = make_capture(profile, {"shot": values}, folder=tmp_path / "separate")

    stored = encode(profile, values, camera={"near": 10.0})
    parts = []
    for target, comps in stored.items():
        dtype = np.float32 if target == "SceneDepth" else np.float16
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, "name": target}
        parts.append(OpenEXR.Part(header, {c: a.astype(dtype) for c, a in comps.items()}))
    multi = tmp_path / "multi"
    multi.mkdir()
    OpenEXR.File(parts).write(str(multi / "shot.exr"))
    (multi / "camera.json").write_text('{"near": 10.0}')

    one_file = load_profile(_one_file_profile(tmp_path))
    a = next(iter(open_capture(separate, profile)))
    b = next(iter(open_capture(multi, one_file)))
    assert set(b.meta.sources.values()) == {str(multi / "shot.exr")}
    for name in profile.channels:
        assert np.array_equal(a.channels[name], b.channels[name]), name


@pytest.mark.parametrize("codec", ["DWAA_COMPRESSION", "DWAB_COMPRESSION", "B44_COMPRESSION", "B44A_COMPRESSION",
                                   "LJ2K_COMPRESSION"])
def test_lossy_codec_warns_and_names_the_file_and_the_codec(codec: str, make_capture: Callable[..., Path]) -> None:
    profile = load_profile("unreal-bufferviz")
    root = make_capture(profile, {"shot": random_canonical(profile, 16, 16, seed=1)})
    roughness = root / "shot_Roughness.exr"
    data = OpenEXR.File(str(roughness), separate_channels=True).parts[0].channels["R"].pixels
    OpenEXR.File({"compression": getattr(OpenEXR, codec), "type": OpenEXR.scanlineimage},
                 {"R": data}).write(str(roughness))
    name = codec.removesuffix("_COMPRESSION")
    with pytest.warns(LossyCompressionWarning, match=rf"shot_Roughness.exr: lossy EXR compression \({name}\) "):
        next(iter(open_capture(root, profile, channels=["roughness"])))


@pytest.mark.parametrize("codec", ["HTJ2K256_COMPRESSION", "HTJ2K32_COMPRESSION", "ZSTD_COMPRESSION",
                                   "PXR24_COMPRESSION", "PIZ_COMPRESSION"])
def test_lossless_codecs_keep_half_and_float_exactly_and_do_not_warn(codec: str, tmp_path: Path) -> None:
    # What keeps a codec out of the warning: every half value back bit for bit, and float32 too
    # except for PXR24, which rounds float32 to 24 bits (ids and device depth survive that).
    rng = np.random.default_rng(3)
    half = rng.random((48, 40)).astype(np.float16)
    full = rng.random((48, 40)).astype(np.float32)
    path = tmp_path / "t.exr"
    OpenEXR.File({"compression": getattr(OpenEXR, codec), "type": OpenEXR.scanlineimage},
                 {"H": half, "F": full}).write(str(path))
    channels, facts, _ = read_exr(path)  # the suite turns a warning into an error
    assert facts["lossy"] == "False" and facts["lossy_codecs"] == ""
    assert np.array_equal(channels["H"].view(np.uint16), half.view(np.uint16))
    if codec == "PXR24_COMPRESSION":
        assert np.allclose(channels["F"], full, rtol=3.1e-5, atol=0)
    else:
        assert np.array_equal(channels["F"].view(np.uint32), full.view(np.uint32))
