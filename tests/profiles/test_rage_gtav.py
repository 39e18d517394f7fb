"""RAGE / GTA V profile (low-medium confidence): round trips, stencil 0x89 as ground truth, the sample dump.

The encodings are assumptions (see the profile), so these tests pin down what the
profile states. Tolerances (8-bit UNORM codes k/255):
- base_color: half a code, in the sRGB-encoded domain with diffuse_transfer = srgb;
- roughness (1 - glossiness), specular (intensity): exact against the stored code;
- normal: exact against normalize(2 code/255 - 1), angle < 0.45 degrees;
- stencil: exact;
- depth: float32 device depth through the convention's formula, relative 1e-6 for
  reversed Z; conventional Z (tested within 50 m) loses z/near float32 steps of 2^-24.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import gbuftools as gb
from gbuftools.errors import RulesError
from gbuftools.pipeline import evaluate_dir, open_capture
from gbuftools.profiles import load_profile
from gbuftools.sample_dumps import DUMPS, truth_channels
from tests.conftest import EXAMPLE_RULES, SAMPLE_DUMPS, random_canonical, srgb_code, write_capture
from tests.conftest import angle_deg as angles_deg

NEAR, FAR = 0.1, 10000.0
CAMERA = {"near": NEAR, "far": FAR}
PLAYER = 0x89


def gpu_code(v: np.ndarray) -> np.ndarray:
    return np.floor(np.clip(np.asarray(v, np.float64), 0, 1) * 255 + 0.5)








@pytest.mark.parametrize("transfer", ["srgb", "linear"])
@pytest.mark.parametrize("convention", ["reversed_finite", "reversed_infinite", "conventional"])
@pytest.mark.parametrize(("layout", "fmt"), [("flat", "exr"), ("folder", "png")])
def test_encode_write_read_decode(tmp_path: Path, layout: str, fmt: str, convention: str,
                                  transfer: str) -> None:
    gta = load_profile("rage-gtav", options={"depth_convention": convention, "diffuse_transfer": transfer})
    formats = {t: fmt if all(s.startswith("unorm") for s in spec.storage) else "exr"
               for t, spec in gta.targets.items()}
    frames = {}
    for i in range(2):
        values = random_canonical(gta, 9, 13, seed=i)
        top = 50.0 if convention == "conventional" else 0.9 * FAR
        values["depth"] = np.random.default_rng(i).uniform(0.2, top, (9, 13)).astype(np.float32)
        frames[f"shot_{i}"] = values
    root = write_capture(gta, frames, tmp_path / "capture", layout=layout, formats=formats, camera=CAMERA)
    for frame_id, frame in zip(frames, open_capture(root, gta), strict=True):
        want, got = frames[frame_id], frame.channels
        assert frame.valid.all()
        assert np.array_equal(got["stencil"], want["stencil"])
        if transfer == "srgb":
            assert np.abs(srgb_code(got["base_color"]) - srgb_code(want["base_color"])).max() <= 0.5 + 1e-3
        else:
            assert np.array_equal(got["base_color"], (gpu_code(want["base_color"]) / 255).astype(np.float32))
        v = gpu_code(want["normal"] * 0.5 + 0.5) / 255 * 2 - 1
        assert np.allclose(got["normal"], v / np.linalg.norm(v, axis=-1, keepdims=True), atol=1e-6)
        assert angles_deg(got["normal"], want["normal"]).max() < 0.45
        assert np.array_equal(got["roughness"],
                              np.float32(1) - (gpu_code(1 - want["roughness"]) / 255).astype(np.float32))
        assert np.array_equal(got["specular"], (gpu_code(want["specular"]) / 255).astype(np.float32))
        rel = np.abs(got["depth"].astype(np.float64) / want["depth"] - 1)
        # Conventional Z keeps d near 1, where a float32 step of 2^-24 moves z by z/near of it.
        bound = want["depth"] / NEAR * 2.0**-24 + 1e-6 if convention == "conventional" else 1e-6
        assert np.all(rel <= bound)


def test_sample_dump_decodes_to_the_generator_values() -> None:
    spec = DUMPS["rage-gtav"]
    gta = load_profile(spec.profile)
    capture = open_capture(SAMPLE_DUMPS / "rage-gtav", gta)
    assert capture.frame_ids() == [spec.frame_name.format(index=i) for i in spec.frames]
    for index, frame in zip(spec.frames, capture, strict=True):
        truth = truth_channels(spec, index)
        geo = np.isfinite(truth["depth"])
        assert np.array_equal(frame.valid, geo)
        got = frame.channels
        for name in ("roughness", "specular"):
            assert np.abs(got[name] - truth[name])[geo].max() <= 0.5 / 255 + 1e-6, name
        assert angles_deg(got["normal"][geo], truth["normal"][geo]).max() < 0.45
        assert np.abs(srgb_code(got["base_color"]) - srgb_code(truth["base_color"]))[geo].max() <= 0.5 + 1e-3
        assert np.array_equal(got["stencil"], truth["stencil"])
        assert np.abs(got["depth"][geo] / truth["depth"][geo] - 1).max() <= 1e-5


def test_player_stencil_0x89_is_ground_truth(tmp_path: Path) -> None:
    """examples/rules/gtav_player.toml scores the class `player` against stencil 0x89.
    The synthetic scene has no player, so a frame of it is repainted here with the
    metal sphere (stencil 3) as the player."""
    rules = gb.load_rules(EXAMPLE_RULES / "gtav_player.toml")
    assert rules.ground_truth is not None
    assert rules.ground_truth.channel == "stencil"
    assert dict(rules.ground_truth.values) == {"player": (PLAYER,)}

    shipped = evaluate_dir(SAMPLE_DUMPS / "rage-gtav", profile=load_profile("rage-gtav"), rules=rules)
    player = shipped.summary()["classes"]["player"]
    assert player["tp"] + player["fn"] == 0  # stencil 0-5 only: no true player pixels

    spec = DUMPS["rage-gtav"]
    gta = load_profile("rage-gtav")
    values = truth_channels(spec, 0)
    values["stencil"] = np.where(values["stencil"] == 3, PLAYER, values["stencil"]).astype(np.uint8)
    root = write_capture(gta, {"frame0000": values}, tmp_path / "capture",
                         formats={"Depth": "exr", "Stencil": "png"}, camera=CAMERA)
    report = evaluate_dir(root, profile=gta, rules=rules).summary()["classes"]["player"]
    assert report["tp"] + report["fn"] == int((values["stencil"] == PLAYER).sum()) > 0


def test_cross_engine_rules_need_metallic_which_gtav_does_not_store() -> None:
    rules = gb.load_rules(EXAMPLE_RULES / "cross_engine.toml")
    # The rules' mistake for this engine: named by the rules file and key, with the profile's reason.
    profile = load_profile("rage-gtav")
    with pytest.raises(RulesError, match=r"cross_engine\.toml: classes\[0\]\.boxes\[0\]\.metallic: .*'metallic' \("):
        evaluate_dir(SAMPLE_DUMPS / "rage-gtav", profile=profile, rules=rules)
    assert "metallic" in profile.not_recovered


def test_roughness_only_rules_score_as_unreal(tmp_path: Path) -> None:
    """The cross-engine rules without their metallic bounds (and without the metal
    class, which only metallic separates) score exactly as on the Unreal dump: both
    keep roughness in 8 bits, and GTA V's stencil holds the same scene ids."""
    text = (EXAMPLE_RULES / "cross_engine.toml").read_text()
    text = text.replace(", metallic = [0.0, 0.1] }", " }")
    start, end = text.index('[[classes]]\nname = "metal"'), text.index('[[classes]]\nname = "crate"')
    text = text[:start] + text[end:]
    text = text.replace("metal = [3]\n", "").replace('id = "cross-engine"', 'id = "roughness-only"')
    path = tmp_path / "roughness_only.toml"
    path.write_text(text)
    rules = gb.load_rules(path)
    assert "metallic" not in rules.channels
    unreal = evaluate_dir(SAMPLE_DUMPS / "unreal-gbuffer", profile=load_profile("unreal-gbuffer"),
                          rules=rules).summary()
    gta = evaluate_dir(SAMPLE_DUMPS / "rage-gtav", profile=load_profile("rage-gtav"), rules=rules).summary()
    assert gta["pixel_accuracy"] == pytest.approx(unreal["pixel_accuracy"], abs=1e-9)
    for name in ("foliage", "crate"):
        assert gta["classes"][name]["iou"] == pytest.approx(unreal["classes"][name]["iou"], abs=1e-9)
