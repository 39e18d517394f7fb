"""Blender profile: multilayer EXR round trips (4.x and 5.x pass names), Cryptomatte names, the sample dump.

Tolerances per channel (Blender stores floats; nothing is quantised):
- depth, roughness, metallic, specular (float32 passes and Value AOVs): bit-exact;
  background depth (1e10 in the file) decodes to inf;
- normal (float32 XYZ pass, renormalised): angle to the input < 1e-4 degrees;
- diffuse_color, emissive, base_color (colour passes, saved as half as Blender's
  "Float (Half)" does): relative 2^-11, absolute 2^-24 for half denormals;
- stencil (Object Index), object_id and material_id (Cryptomatte bits or index
  passes): exact; names: the manifest exactly.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from gbuftools.channels import CHANNELS
from gbuftools.cli import cli
from gbuftools.cryptomatte import name_id
from gbuftools.encode import encode
from gbuftools.errors import CaptureError, ChannelMissingError, ProfileError
from gbuftools.io import read_image_file, write_exr
from gbuftools.pipeline import decode_dir, evaluate_dir, open_capture
from gbuftools.profiles import Profile, load_profile, parse_profile
from gbuftools.rules import load_rules
from gbuftools.sample_dumps import (
    DUMPS,
    SCENE_MATERIALS,
    SCENE_OBJECTS,
    MultilayerSpec,
    truth_channels,
    write_multilayer,
)
from tests.conftest import EXAMPLE_RULES, ROOT, SAMPLE_DUMPS, random_canonical

HALF_REL = 2.0**-11
HALF_ABS = 2.0**-24
OBJECT_NAMES = {n: name_id(n) for n in SCENE_OBJECTS.values()}
MATERIAL_NAMES = {n: name_id(n) for n in set(SCENE_MATERIALS.values())}


@pytest.fixture
def crypto() -> Profile:
    return load_profile("blender")


@pytest.fixture
def pass_index() -> Profile:
    return load_profile("blender", options={"ids": "pass_index"})


def canonical(profile: Profile, h: int, w: int, seed: int) -> dict[str, np.ndarray]:
    """Random canonical values as a Blender render holds them: ids are Cryptomatte hashes of the
    scene's names, or (pass_index) the Object Index pass, which stencil also reads."""
    values = random_canonical(profile, h, w, seed=seed)
    rng = np.random.default_rng(seed + 100)
    if profile.selected["ids"] == "cryptomatte":
        values["object_id"] = rng.choice(np.array(list(OBJECT_NAMES.values()), np.uint32), (h, w))
        values["material_id"] = rng.choice(np.array(list(MATERIAL_NAMES.values()), np.uint32), (h, w))
    else:
        values["object_id"] = values["stencil"].astype(np.uint32)
    values["depth"][0, :3] = np.inf  # background
    return values


def assert_close(profile: Profile, got: dict[str, np.ndarray], want: dict[str, np.ndarray],
                 geo: np.ndarray) -> None:
    """Each channel within its storage's precision (module docstring)."""
    for name, spec in profile.channels.items():
        if name not in want:
            assert name not in got, name  # a pass the file was written without
            continue
        g, w = got[name], want[name]
        target = profile.targets[spec.target]
        storage = {target.storage[target.channels.index(c)] for c in spec.components}
        if CHANNELS[name].is_integer:
            assert np.array_equal(g, w), name
        elif name == "depth":
            assert np.array_equal(g[geo], w[geo]), name
            assert np.all(np.isinf(g[~geo])), name
        elif name == "normal":
            # The angle from the cross product: arccos of a dot near 1 would amplify rounding.
            a, b = g[geo].astype(np.float64), w[geo].astype(np.float64)
            angle = np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("ij,ij->i", a, b))
            assert np.degrees(angle).max() < 1e-4
        elif storage == {"float16"}:
            assert np.all(np.abs(g - w) <= HALF_REL * np.abs(w) + HALF_ABS), name
        else:
            assert storage == {"float32"}, name
            assert np.array_equal(g, w), name


# --- round trips through real files ---------------------------------------------------------------

@pytest.mark.parametrize("ids", ["cryptomatte", "pass_index"])
@pytest.mark.parametrize("layout", ["flat", "folder"])
def test_declared_names_round_trip_through_one_exr_per_frame(ids: str, layout: str,
                                                             make_capture: Callable[..., Path]) -> None:
    """The declared (Blender 4.x) names with no view-layer prefix, every target in one file."""
    profile = load_profile("blender", options={"ids": ids})
    frames = {f"{i:04d}": canonical(profile, 9, 13, seed=i) for i in range(2)}
    root = make_capture(profile, frames, layout=layout, near=None)
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*.exr"))
    assert files == (["0000.exr", "0001.exr"] if layout == "flat" else ["0000/render.exr", "0001/render.exr"])
    capture = open_capture(root, profile)
    assert capture.frame_ids() == list(frames)
    for frame_id, frame in zip(frames, capture, strict=True):
        geo = np.isfinite(frames[frame_id]["depth"])
        assert np.array_equal(frame.valid, geo)
        assert_close(profile, dict(frame.channels), frames[frame_id], geo)
        if ids == "cryptomatte":
            # No Cryptomatte header in these files: ids decode, names are missing and say why.
            assert frame.meta.names == {}
            assert "belongs to no Cryptomatte layer" in frame.meta.unnamed["object_id"]


@pytest.mark.parametrize(("layer", "aliases", "ids"), [
    ("ViewLayer", True, "cryptomatte"), ("ViewLayer", False, "cryptomatte"),
    ("My Render Layer", True, "pass_index"), ("RenderLayer", False, "pass_index")])
def test_blender_multilayer_files_with_4x_and_5x_pass_names(tmp_path: Path, layer: str, aliases: bool,
                                                            ids: str) -> None:
    profile = load_profile("blender", options={"ids": ids})
    values = canonical(profile, 8, 11, seed=5)
    path = write_multilayer(tmp_path / "cap" / "0001.exr", profile, encode(profile, values), values,
                            MultilayerSpec(layer=layer, aliases=aliases))
    names = set(read_image_file(path).channels)
    index, diffuse = ("Object Index", "Diffuse Color") if aliases else ("IndexOB", "DiffCol")
    assert {f"{layer}.Depth.Z", f"{layer}.{index}.X", f"{layer}.{diffuse}.R", f"{layer}.roughness.X",
            f"{layer}.base_color.B"} <= names
    assert read_image_file(path).channels[f"{layer}.Depth.Z"][0, 0] == np.float32(1e10)
    frame = next(iter(open_capture(tmp_path / "cap", profile)))
    geo = np.isfinite(values["depth"])
    assert_close(profile, dict(frame.channels), values, geo)
    if ids == "cryptomatte":
        assert frame.meta.names == {"object_id": OBJECT_NAMES, "material_id": MATERIAL_NAMES}
    else:
        assert frame.meta.names == {}


def test_uppercase_cryptomatte_channels_of_older_cycles_decode(tmp_path: Path, crypto: Profile) -> None:
    values = canonical(crypto, 6, 7, seed=2)
    path = write_multilayer(tmp_path / "cap" / "0001.exr", crypto, encode(crypto, values), values,
                            MultilayerSpec())
    image = read_image_file(path)
    upper = {k[:-1] + k[-1].upper() if ".Crypto" in k else k: v for k, v in image.channels.items()}
    assert "ViewLayer.CryptoObject00.R" in upper
    write_exr(path, upper, image.attributes)
    frame = next(iter(open_capture(tmp_path / "cap", crypto)))
    assert np.array_equal(frame.channels["object_id"], values["object_id"])
    assert frame.meta.names["object_id"] == OBJECT_NAMES


def test_cryptomatte_ids_saved_as_half_are_refused(tmp_path: Path, crypto: Profile) -> None:
    values = canonical(crypto, 4, 4, seed=1)
    path = write_multilayer(tmp_path / "cap" / "0001.exr", crypto, encode(crypto, values), values,
                            MultilayerSpec())
    image = read_image_file(path)
    pixels = dict(image.channels)
    with np.errstate(over="ignore"):
        pixels["ViewLayer.CryptoObject00.r"] = pixels["ViewLayer.CryptoObject00.r"].astype(np.float16)
    write_exr(path, pixels, image.attributes)
    with pytest.raises(CaptureError, match=r"ViewLayer.CryptoObject00.r' are stored as float16; they need "
                                           r"float32"):
        next(iter(open_capture(tmp_path / "cap", crypto, channels=["object_id"])))


def test_two_view_layers_in_one_file_are_an_error_naming_both(tmp_path: Path, crypto: Profile) -> None:
    depth = np.ones((2, 2), np.float32)
    (tmp_path / "cap").mkdir()
    write_exr(tmp_path / "cap" / "0001.exr", {"Day.Depth.Z": depth, "Night.Depth.Z": depth})
    with pytest.raises(ChannelMissingError, match=r"channel 'Depth.Z' is ambiguous, the file has several: "
                                                  r"Day.Depth.Z, Night.Depth.Z"):
        next(iter(open_capture(tmp_path / "cap", crypto)))


def test_an_eevee_render_without_index_passes_decodes_the_rest_and_says_why(tmp_path: Path,
                                                                            crypto: Profile) -> None:
    values = canonical(crypto, 6, 6, seed=4)
    del values["stencil"]
    write_multilayer(tmp_path / "cap" / "0001.exr", crypto, encode(crypto, values), values, MultilayerSpec())
    frame = next(iter(open_capture(tmp_path / "cap", crypto)))
    assert "stencil" not in frame.channels
    assert "object_id" in frame.channels
    assert "has no channel 'IndexOB.X' / 'Object Index.X'" in frame.meta.absent["stencil"]
    message = r"stencil not decoded by profile blender; stencil: .* has no channel 'IndexOB.X' / 'Object Index.X'"
    rules = load_rules(EXAMPLE_RULES / "cross_engine.toml")
    with pytest.raises(ChannelMissingError, match=message):
        evaluate_dir(tmp_path / "cap", profile=crypto, rules=rules, fail_fast=True)
    # Without fail_fast the frame is reported as failed, with the same reason.
    report = evaluate_dir(tmp_path / "cap", profile=crypto, rules=rules)
    assert not report.frames and report.failed[0][0] == "0001"
    assert re.search(message, report.failed[0][1])
    pass_index = load_profile("blender", options={"ids": "pass_index"})
    frame = next(iter(open_capture(tmp_path / "cap", pass_index)))
    assert "EEVEE writes no Object Index pass" in frame.meta.absent["object_id"]


def test_optional_channels_resolve_by_alias_and_never_fall_back_to_a_lone_channel(tmp_path: Path) -> None:
    from gbuftools.io import read_target

    path = tmp_path / "one.exr"
    write_exr(path, {"RenderLayer.Object Index.X": np.full((2, 2), 3.0, np.float32)})
    raw = read_target(path, ("IndexOB.X",), name="Render", aliases={"IndexOB.X": ("Object Index.X",)})
    assert raw.resolved == {"IndexOB.X": "RenderLayer.Object Index.X"}
    raw = read_target(path, ("roughness.X",), name="AOV", optional=("roughness.X",))
    assert raw.absent == ("roughness.X",)
    assert raw.channels == {}
    assert raw.size == (2, 2)
    with pytest.raises(ChannelMissingError, match=r"has no channel 'IndexMA.X' \(tried 'IndexMA.X', "
                                                  r"'Material Index.X'\)"):
        read_target(path, ("IndexOB.X", "IndexMA.X"), aliases={"IndexMA.X": ("Material Index.X",),
                                                               "IndexOB.X": ("Object Index.X",)})


def test_a_render_without_depth_is_an_error_naming_the_pass(tmp_path: Path, crypto: Profile) -> None:
    (tmp_path / "cap").mkdir()
    write_exr(tmp_path / "cap" / "0001.exr", {"ViewLayer.Normal.X": np.ones((2, 2), np.float32)})
    with pytest.raises(ChannelMissingError, match=r"target Render has no channel 'Depth\.Z'"):
        next(iter(open_capture(tmp_path / "cap", crypto)))


def test_user_profile_with_other_aov_names_extends_blender(tmp_path: Path) -> None:
    mine = load_profile(ROOT / "examples" / "profiles" / "blender-my-aovs.toml")
    assert mine.extends == "blender"
    assert mine.channels["roughness"].source == "StudioAOV.Rough.X"
    rng = np.random.default_rng(0)
    rough, metal = rng.random((3, 4), dtype=np.float32), rng.random((3, 4), dtype=np.float32)
    (tmp_path / "cap").mkdir()
    write_exr(tmp_path / "cap" / "0001.exr", {"ViewLayer.Depth.Z": np.ones((3, 4), np.float32),
                                              "ViewLayer.Roughness.X": rough, "ViewLayer.Metal.X": metal})
    frame = next(iter(open_capture(tmp_path / "cap", mine)))
    assert np.array_equal(frame.channels["roughness"], rough)
    assert np.array_equal(frame.channels["metallic"], metal)
    assert "Spec.X" in frame.meta.absent["specular"]


# --- the sample dump ------------------------------------------------------------------------------

def test_scene_names_are_the_synthetic_scenes_objects() -> None:
    from gbuftools.synthetic import _build_scene

    assert {o.object_id: o.name for o in _build_scene(0).objects} == dict(SCENE_OBJECTS)


def test_sample_dump_decodes_to_the_generator_values(crypto: Profile) -> None:
    spec = DUMPS["blender"]
    capture = open_capture(SAMPLE_DUMPS / "blender", crypto)
    assert capture.frame_ids() == [spec.frame_name.format(index=i) for i in spec.frames]
    for index, frame in zip(spec.frames, capture, strict=True):
        truth = truth_channels(spec, index)
        geo = np.isfinite(truth["depth"])
        assert np.array_equal(frame.valid, geo)
        assert "emissive" in frame.meta.absent  # the scene emits nothing: no Emission pass
        assert_close(crypto, dict(frame.channels), truth, geo)
        assert frame.meta.names == {"object_id": OBJECT_NAMES, "material_id": MATERIAL_NAMES}
        # Ids are the names' hashes: the truth's object 5 is plant_1.
        assert np.array_equal(frame.channels["object_id"] == name_id("plant_1"), truth["stencil"] == 1)


def test_sample_dump_with_pass_indices_and_without_a_material_index_pass(pass_index: Profile) -> None:
    frame = next(iter(open_capture(SAMPLE_DUMPS / "blender", pass_index)))
    truth = truth_channels(DUMPS["blender"], 0)
    assert np.array_equal(frame.channels["object_id"], truth["stencil"].astype(np.uint32))
    assert "has no channel 'IndexMA.X' / 'Material Index.X'" in frame.meta.absent["material_id"]


def test_gbuf_decode_writes_every_channel_the_dump_holds(tmp_path: Path, crypto: Profile) -> None:
    out = decode_dir(SAMPLE_DUMPS / "blender", tmp_path / "out", profile=crypto)
    channels = set(read_image_file(out[0]).channels)
    assert {"depth", "normal.X", "roughness", "object_id", "material_id", "stencil", "valid"} <= channels
    assert "emissive.R" not in channels


def test_cross_engine_rules_and_name_truth_score_alike_and_close_to_unreal() -> None:
    blender = load_profile("blender")
    stencil = evaluate_dir(SAMPLE_DUMPS / "blender", profile=blender,
                           rules=load_rules(EXAMPLE_RULES / "cross_engine.toml"))
    names = evaluate_dir(SAMPLE_DUMPS / "blender", profile=blender,
                         rules=load_rules(EXAMPLE_RULES / "blender_names.toml"))
    # Object names pick the same pixels as the stencil values do: the same confusion, frame by frame.
    for a, b in zip(stencil.frames, names.frames, strict=True):
        assert np.array_equal(a.confusion.counts, b.confusion.counts)
    unreal = evaluate_dir(SAMPLE_DUMPS / "unreal-gbuffer", profile=load_profile("unreal-gbuffer"),
                          rules=load_rules(EXAMPLE_RULES / "cross_engine.toml")).summary()
    s = names.summary()
    assert s["pixel_accuracy"] >= unreal["pixel_accuracy"] - 0.001
    for name in ("foliage", "metal", "crate"):
        assert abs(s["classes"][name]["iou"] - unreal["classes"][name]["iou"]) <= 0.005, name


def test_profiles_show_lists_every_canonical_channel_with_reasons() -> None:
    result = CliRunner().invoke(cli, ["profiles", "show", "blender"])
    assert result.exit_code == 0, result.output
    rows = {line.split()[0]: line for line in result.stdout.splitlines() if line.split()
            and line.split()[0] in CHANNELS}
    assert set(rows) == set(CHANNELS)
    for name in ("ao", "velocity", "specular_color", "shading_model"):
        assert "not recovered" in rows[name], name
    assert "approximate" in rows["diffuse_color"]
    assert "approximate" in rows["specular"]
    assert "Cryptomatte" in rows["object_id"]
    assert "exact" in rows["depth"]
    shown = CliRunner().invoke(cli, ["profiles", "show", "blender", "--option", "ids=pass_index"]).stdout
    assert "Object Index pass" in shown


# --- the loader's new keys ------------------------------------------------------------------------

def blender_content() -> dict[str, Any]:
    return tomllib.loads((ROOT / "engine_profiles" / "blender.toml").read_text())


def _set(content: dict[str, Any], path: str, value: Any) -> None:
    *head, last = path.split("/")
    node = content
    for key in head:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if value is None:
        del node[last]
    else:
        node[int(last) if isinstance(node, list) else last] = value


@pytest.mark.parametrize(("path", "value", "where", "message"), [
    ("targets/Render/aliases/Nope.X", ["A.X"], "targets.Render.aliases.Nope.X",
     "not a channel of this target"),
    ("targets/Render/aliases/DiffCol.R", ["Normal.X"], "targets.Render.aliases.DiffCol.R",
     "alias 'Normal.X' is itself a channel"),
    ("targets/Render/aliases/DiffCol.G", ["Diffuse Color.R"], "targets.Render.aliases.DiffCol.G",
     "already an alias of 'DiffCol.R'"),
    ("targets/Render/aliases/DiffCol.R", [], "targets.Render.aliases.DiffCol.R", "gives no alias"),
    ("targets/Render/aliases/DiffCol.R", "Diffuse Color.R", "targets.Render.aliases.DiffCol.R",
     "expected array"),
    ("targets/Render/optional_channels", ["Normal.W"], "targets.Render.optional_channels",
     "item 0: 'Normal.W' is not a channel"),
    ("targets/Render/optional_channels", ["Normal.X", "Normal.X"], "targets.Render.optional_channels",
     "names a channel twice"),
    ("channels/normal/from", [], "channels.normal.from", "an empty list names no channel"),
    ("channels/normal/from", ["Render.Normal.X", "AOV.roughness.X", "Render.Normal.Z"],
     "channels.normal.from", "item 1: every channel of one canonical channel comes from one target"),
    ("channels/normal/from", ["Render.Normal.X", "Render.Normal.W", "Render.Normal.Z"],
     "channels.normal.from", "item 1: target 'Render' declares no channel 'Normal.W'"),
    ("channels/normal/from", ["Render.Normal.X", 3, "Render.Normal.Z"], "channels.normal.from",
     "item 1: expected a string"),
    ("channels/normal/from", ["Render.Normal.X", "Render.Normal.X", "Render.Normal.Z"],
     "channels.normal.from", "item 1: names channel 'Normal.X' twice"),
    ("channels/normal/from", ["Rendr.Normal.X"], "channels.normal.from", "unknown render target 'Rendr'"),
    ("channels/stencil/names", "cryptomatte", "channels.stencil.names", "names come with 32-bit ids"),
    ("channels/object_id/0/names", "manifest", "channels.object_id[0].names", "expected one of cryptomatte"),
    ("channels/object_id/0/decode", [{"op": "float_bits_to_uint"}, {"op": "bitmask", "mask": 255}],
     "channels.object_id[0].names", "exactly one op, float_bits_to_uint"),
    ("targets/Cryptomatte/storage", "float16", "channels.object_id[0].names", "one float32 channel"),
    ("channels/object_id/1/when", None, "channels.object_id[1].when", "each alternative source"),
    ("channels/object_id/1/when", {"ids": "cryptomatte"}, "channels.object_id",
     "alternatives [0, 1] are all selected with options {'ids': 'cryptomatte'}"),
    ("channels/object_id", [], "channels.object_id", "an empty array gives no source"),
])
def test_loader_errors_for_the_new_keys_name_the_key_path(path: str, value: Any, where: str,
                                                          message: str) -> None:
    content = blender_content()
    _set(content, path, value)
    with pytest.raises(ProfileError) as err:
        parse_profile(content, "blender.toml")
    assert f"blender.toml: {where}: " in str(err.value), str(err.value)
    assert message in str(err.value), str(err.value)


def test_the_option_chooses_the_id_sources() -> None:
    crypto, index = load_profile("blender"), load_profile("blender", options={"ids": "pass_index"})
    assert crypto.channels["object_id"].source == "Cryptomatte.CryptoObject00.r"
    assert crypto.channels["object_id"].names == "cryptomatte"
    assert index.channels["object_id"].source == "Render.IndexOB.X"
    assert not index.channels["object_id"].names
    assert index.channels["material_id"].source == "Render.IndexMA.X"
    assert crypto.digest != index.digest
