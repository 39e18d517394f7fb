"""Cryptomatte: hash against mmh3, float conversion, manifests (header, sidecar), layers, truth by name."""

from __future__ import annotations

import json
import random
import struct
from pathlib import Path
from typing import Any

import mmh3
import numpy as np
import pytest

from gbuftools import cryptomatte as cm
from gbuftools.classify import truth_from_channel
from gbuftools.errors import CaptureError, RulesError
from gbuftools.frame import Frame, FrameMeta
from gbuftools.io import read_image_file, write_exr
from gbuftools.rules import parse_rules


def spec_conversion(h: int) -> int:
    """The specification's reference: flip one exponent bit when the exponent is 0 or 255."""
    exponent = (h >> 23) & 255
    return h ^ (1 << 23) if exponent in (0, 255) else h


def bits_to_float(bits: int) -> float:
    return struct.unpack("<f", struct.pack("<I", bits))[0]


def name_with_exponent(exponent: int) -> str:
    """A name whose hash has the given exponent bits (found by search, about 1 in 256)."""
    for i in range(100_000):
        name = f"obj_{i}"
        if (mmh3.hash(name, 0, signed=False) >> 23) & 255 == exponent:
            return name
    raise AssertionError(exponent)


# --- MurmurHash3_x86_32 against the mmh3 package -------------------------------------------------

NAMES = ["", "a", "ab", "abc", "abcd", "abcde", "Cube", "Cube.001", "ViewLayer.CryptoObject",
         "plant_1", "metal_sphere", "Material", "é", "naïve", "漢字", "🌿 leaf", "tab\tand\nnewline",
         "a" * 255, "\x00", "\x00\x00\x00\x00"]


@pytest.mark.parametrize("name", NAMES)
def test_hash_matches_mmh3_on_names(name: str) -> None:
    assert cm.murmurhash3_32(name) == mmh3.hash(name, 0, signed=False)
    assert cm.murmurhash3_32(name.encode("utf-8")) == mmh3.hash(name.encode("utf-8"), 0, signed=False)


def test_hash_matches_mmh3_on_random_text_bytes_and_seeds() -> None:
    rng = random.Random(1234)
    alphabet = "abcXYZ019_.- éüß漢字🌿\u0301"
    for _ in range(2000):
        text = "".join(rng.choice(alphabet) for _ in range(rng.randint(0, 40)))
        assert cm.murmurhash3_32(text) == mmh3.hash(text, 0, signed=False), text
        raw = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 33)))
        seed = rng.getrandbits(32)
        assert cm.murmurhash3_32(raw, seed) == mmh3.hash(raw, seed, signed=False), (raw, seed)


def test_layer_key_is_the_first_seven_hex_digits_of_the_layer_names_hash() -> None:
    for name in ("ViewLayer.CryptoObject", "ViewLayer.CryptoMaterial", "RenderLayer.CryptoAsset"):
        assert cm.layer_key(name) == f"{mmh3.hash(name, 0, signed=False):08x}"[:7]


# --- the float conversion ---------------------------------------------------------------------

@pytest.mark.parametrize(("raw", "stored"), [
    (0x00000000, 0x00800000),  # exponent 0, zero mantissa: would be +0.0
    (0x007FFFFF, 0x00FFFFFF),  # exponent 0: would be a denormal
    (0x80000001, 0x80800001),  # negative, exponent 0
    (0x7F800000, 0x7F000000),  # exponent 255, zero mantissa: would be +inf
    (0x7FC00000, 0x7F400000),  # exponent 255: would be NaN
    (0xFFFFFFFF, 0xFF7FFFFF),  # negative NaN pattern
    (0x3F800000, 0x3F800000),  # 1.0 is kept
    (0x00800000, 0x00800000),  # exponent 1 is kept
    (0x7F7FFFFF, 0x7F7FFFFF),  # exponent 254 is kept
])
def test_exponent_clamp_edge_cases(raw: int, stored: int) -> None:
    assert cm.to_float_bits(raw) == stored == spec_conversion(raw)
    assert cm.to_float_bits(stored) == stored  # idempotent: raw or converted manifests agree


def test_conversion_agrees_with_the_specification_and_gives_normal_floats() -> None:
    rng = random.Random(7)
    for _ in range(20000):
        h = rng.getrandbits(32)
        bits = cm.to_float_bits(h)
        assert bits == spec_conversion(h)
        f = np.array([bits], np.uint32).view(np.float32)[0]
        assert np.isfinite(f)
        assert f != 0
        assert abs(f) >= np.finfo(np.float32).tiny
        assert cm.to_float(h) == bits_to_float(bits)


@pytest.mark.parametrize("exponent", [0, 255])
def test_names_whose_hash_has_exponent_0_or_255_get_normal_ids(exponent: int) -> None:
    name = name_with_exponent(exponent)
    h = mmh3.hash(name, 0, signed=False)
    assert cm.name_id(name) == spec_conversion(h) != h
    assert np.isfinite(cm.to_float(h))


# --- manifests and layers in real files -------------------------------------------------------

def crypto_file(tmp_path: Path, *, layer: str = "ViewLayer.CryptoObject", names: tuple[str, ...] = (
        "Cube", "Plant_01", "Leaf.003"), uppercase: bool = False, sidecar: str | None = None,
        manifest_text: str | None = None) -> tuple[Path, np.ndarray]:
    ids = np.array([[cm.name_id(n) for n in names], [0] * len(names)], np.uint32)
    chans, attrs, text = cm.encode_layer(layer, [ids, ids[::-1]], [np.full(ids.shape, 0.75, np.float32),
                                                                    np.full(ids.shape, 0.25, np.float32)],
                                         names=names, manifest_file=sidecar, uppercase=uppercase)
    if manifest_text is not None:
        attrs[f"cryptomatte/{cm.layer_key(layer)}/manifest"] = manifest_text
    path = tmp_path / "render.exr"
    write_exr(path, chans, attrs)
    if sidecar is not None:
        (tmp_path / sidecar).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / sidecar).write_text(text, encoding="utf-8")
    return path, ids


def test_header_manifest_round_trips_through_a_real_file(tmp_path: Path) -> None:
    path, ids = crypto_file(tmp_path)
    image = read_image_file(path)
    (layer,) = cm.discover_layers(image.attributes, image.channels)
    assert layer.name == "ViewLayer.CryptoObject"
    assert layer.key == cm.layer_key(layer.name)
    assert layer.ranks == 2
    assert layer.id_channel(0) == "ViewLayer.CryptoObject00.r"
    assert layer.coverage_channel(1) == "ViewLayer.CryptoObject00.a"
    assert cm.layer_of("ViewLayer.CryptoObject00.r", [layer]) == (layer, 0)
    assert cm.layer_of("ViewLayer.CryptoObject00.b", [layer]) == (layer, 1)
    assert cm.layer_of("ViewLayer.CryptoObject00.g", [layer]) is None
    names = cm.manifest(layer, path)
    assert names == {n: cm.name_id(n) for n in ("Cube", "Plant_01", "Leaf.003")}
    # The pixels hold the same bits the manifest gives.
    stored = image.channels["ViewLayer.CryptoObject00.r"].view(np.uint32)
    assert np.array_equal(stored, ids)
    # Blender writes the raw hash; the manifest's hex is that, not the converted bits.
    raw = json.loads(layer.manifest or "")
    assert raw["Cube"] == f"{mmh3.hash('Cube', 0, signed=False):08x}"


def test_a_manifest_of_converted_bits_maps_to_the_same_ids(tmp_path: Path) -> None:
    names = (name_with_exponent(0), name_with_exponent(255), "Cube")
    converted = json.dumps({n: f"{cm.name_id(n):08x}" for n in names})
    path, _ = crypto_file(tmp_path, names=names, manifest_text=converted)
    image = read_image_file(path)
    (layer,) = cm.discover_layers(image.attributes, image.channels)
    assert cm.manifest(layer, path) == {n: cm.name_id(n) for n in names}


@pytest.mark.parametrize("where", ["manifest.json", "sidecars/frame_0001.json"])
def test_sidecar_manifest_relative_to_the_image(tmp_path: Path, where: str) -> None:
    path, _ = crypto_file(tmp_path, sidecar=where)
    image = read_image_file(path)
    (layer,) = cm.discover_layers(image.attributes, image.channels)
    assert layer.manifest is None
    assert layer.manif_file == where
    assert cm.manifest(layer, path) == {n: cm.name_id(n) for n in ("Cube", "Plant_01", "Leaf.003")}


def test_sidecar_manifest_by_absolute_path_and_missing_sidecar(tmp_path: Path) -> None:
    side = tmp_path / "elsewhere" / "m.json"
    side.parent.mkdir()
    side.write_text(json.dumps({"Cube": f"{mmh3.hash('Cube', 0, signed=False):08x}"}))
    layer = cm.CryptoLayer("abc", "L", cm.HASH, cm.CONVERSION, None, str(side), ())
    assert cm.manifest(layer, tmp_path / "x.exr") == {"Cube": cm.name_id("Cube")}
    gone = cm.CryptoLayer("abc", "L", cm.HASH, cm.CONVERSION, None, "nope.json", ())
    with pytest.raises(CaptureError, match=r"names its manifest 'nope.json'.*cannot be read"):
        cm.manifest(gone, tmp_path / "x.exr")
    assert cm.manifest(cm.CryptoLayer("abc", "L", cm.HASH, cm.CONVERSION, None, None, ()), side) is None


def test_layer_channels_match_case_insensitively_and_after_a_part_prefix(tmp_path: Path) -> None:
    path, _ = crypto_file(tmp_path, uppercase=True)
    image = read_image_file(path)
    assert "ViewLayer.CryptoObject00.R" in image.channels
    (layer,) = cm.discover_layers(image.attributes, image.channels)
    assert layer.channels == (tuple(f"ViewLayer.CryptoObject00.{c}" for c in "RGBA"),)
    prefixed = [f"ViewLayer.CryptoObject-left.ViewLayer.CryptoObject0{i}.{c}" for i in (0, 1) for c in "rgba"]
    (layer,) = cm.discover_layers({"cryptomatte/abc/name": "ViewLayer.CryptoObject"}, prefixed)
    assert layer.ranks == 4
    assert layer.id_channel(3).endswith("CryptoObject01.b")
    # A layer whose four channels are not all there is not a usable rank pair.
    (layer,) = cm.discover_layers({"cryptomatte/abc/name": "X"}, ["X00.r", "X00.g", "X00.b"])
    assert layer.channels == ()


@pytest.mark.parametrize(("field", "value", "message"), [
    ("hash", "md5", "uses hash 'md5'; only 'MurmurHash3_32'"),
    ("conversion", "uint32_to_float32_v2", "uses 'uint32_to_float32_v2'"),
])
def test_unsupported_hash_or_conversion_is_refused(field: str, value: str, message: str) -> None:
    attrs = {"cryptomatte/abc/name": "L", f"cryptomatte/abc/{field}": value}
    with pytest.raises(CaptureError, match=message) as err:
        cm.discover_layers(attrs, [], source="f.exr")
    assert "f.exr" in str(err.value)
    assert f"cryptomatte/abc/{field}" in str(err.value)


@pytest.mark.parametrize(("text", "message"), [
    ("{not json", "not valid JSON"),
    ('["Cube"]', "must be a JSON object"),
    ('{"Cube": 12}', "entry 'Cube': expected up to 8 hex digits, found 12"),
    ('{"Cube": "xyz"}', "entry 'Cube'"),
    ('{"Cube": "123456789"}', "entry 'Cube'"),
])
def test_malformed_manifests_name_the_problem(text: str, message: str) -> None:
    with pytest.raises(CaptureError, match=message) as err:
        cm.parse_manifest(text, "shot.exr: cryptomatte/abc/manifest")
    assert "shot.exr: cryptomatte/abc/manifest" in str(err.value)


def test_encode_layer_pads_an_odd_rank_count_and_checks_its_arguments() -> None:
    ids = np.array([[cm.name_id("a")]], np.uint32)
    chans, attrs, _ = cm.encode_layer("L", [ids], [np.ones((1, 1), np.float32)], names=["a"])
    assert sorted(chans) == ["L00.a", "L00.b", "L00.g", "L00.r"]
    assert chans["L00.b"].view(np.uint32)[0, 0] == 0
    assert chans["L00.a"][0, 0] == 0
    assert attrs[f"cryptomatte/{cm.layer_key('L')}/hash"] == "MurmurHash3_32"
    with pytest.raises(ValueError, match="one coverage array per id array"):
        cm.encode_layer("L", [ids], [], names=[])


# --- ground truth by name patterns -----------------------------------------------------------

CLASSES = [{"name": "foliage", "id": 1, "boxes": [{"roughness": [0.5, 1.0]}]},
           {"name": "rock", "id": 2, "boxes": [{"roughness": [0.0, 0.5]}]}]


def name_rules(names: dict[str, Any], **gt: Any) -> Any:
    return parse_rules({"classes": CLASSES, "ground_truth": {"channel": "object_id", "names": names,
                                                             **gt}}, "names.toml")


def named_frame(names: dict[str, int] | None, ids: np.ndarray, unnamed: str = "") -> Frame:
    meta = FrameMeta("f0", "blender", "0" * 64, "blender", "rh", "m", ids.shape,
                     names={} if names is None else {"object_id": names},
                     unnamed={"object_id": unnamed} if unnamed else {})
    return Frame("f0", {"object_id": ids.astype(np.uint32),
                        "roughness": np.zeros(ids.shape, np.float32)}, np.ones(ids.shape, bool), meta)


MANIFEST = {n: cm.name_id(n) for n in ("Plant_01", "Plant_02", "Leaf.003", "Rock", "rock_small", "Ground")}


def test_name_patterns_map_ids_to_classes_case_sensitively() -> None:
    r = name_rules({"foliage": ["Plant*", "Leaf.*"], "rock": ["Rock"]}, ignore_names=["Ground"])
    ids = np.array([[MANIFEST["Plant_01"], MANIFEST["Leaf.003"], MANIFEST["Rock"]],
                    [MANIFEST["rock_small"], MANIFEST["Ground"], 0]], np.uint32)
    truth = truth_from_channel(named_frame(MANIFEST, ids), r)
    # rock_small is not 'Rock' (case-sensitive); background id 0 and unmatched names are unlabelled.
    assert truth.tolist() == [[1, 1, 2], [0, -1, 0]]


def test_a_name_matching_two_classes_is_an_error() -> None:
    r = name_rules({"foliage": ["Plant*"], "rock": ["*_01"]})
    with pytest.raises(RulesError, match=r"name 'Plant_01' matches the patterns of several classes: "
                                         r"foliage \('Plant\*'\), rock \('\*_01'\)"):
        truth_from_channel(named_frame(MANIFEST, np.zeros((1, 1))), r)
    r = name_rules({"foliage": ["Plant*"]}, ignore_names=["Plant_0?"])
    with pytest.raises(RulesError, match="several classes"):
        truth_from_channel(named_frame(MANIFEST, np.zeros((1, 1))), r)


def test_a_pattern_matching_no_name_is_an_error_naming_the_manifest() -> None:
    r = name_rules({"foliage": ["plant*"], "rock": ["Rock"]})
    with pytest.raises(RulesError, match=r"pattern\(s\) 'plant\*' \(foliage\) match no object_id name of "
                                         r"the frame's manifest \(6 names: 'Ground', 'Leaf.003'"):
        truth_from_channel(named_frame(MANIFEST, np.zeros((1, 1))), r)


def test_names_missing_from_the_frame_is_an_error_with_the_reason() -> None:
    r = name_rules({"foliage": ["Plant*"]})
    with pytest.raises(RulesError, match="names for channel 'object_id', but frame f0 has none: profile "
                                         "blender decodes object_id without names"):
        truth_from_channel(named_frame(None, np.zeros((1, 1))), r)
    with pytest.raises(RulesError, match=r"has none: x\.exr: Cryptomatte layer 'L' has no manifest"):
        truth_from_channel(named_frame(None, np.zeros((1, 1)), "x.exr: Cryptomatte layer 'L' has no "
                                                               "manifest"), r)


def test_two_names_of_different_classes_sharing_an_id_is_an_error() -> None:
    clash = {"Plant_01": 0x3F800000, "Rock": 0x3F800000}
    r = name_rules({"foliage": ["Plant*"], "rock": ["Rock"]})
    with pytest.raises(RulesError, match="'Plant_01' and 'Rock' share the id 0x3f800000"):
        truth_from_channel(named_frame(clash, np.zeros((1, 1))), r)
    same = {"Plant_01": 0x3F800000, "Plant_02": 0x3F800000}
    r = name_rules({"foliage": ["Plant*"]})
    assert truth_from_channel(named_frame(same, np.full((1, 1), 0x3F800000)), r).tolist() == [[1]]


@pytest.mark.parametrize(("gt", "where", "message"), [
    ({"names": {"folage": ["a"]}}, "ground_truth.names.folage", "not a class of this file"),
    ({"names": {"foliage": []}}, "ground_truth.names.foliage", "an empty list matches no name"),
    ({"names": {"foliage": [""]}}, "ground_truth.names.foliage", "an empty pattern"),
    ({"names": {"foliage": "Plant*"}}, "ground_truth.names.foliage", "expected array"),
    ({"names": {"foliage": [3]}}, "ground_truth.names.foliage", "item 0: expected a string"),
    ({"names": {}}, "ground_truth.names", "maps no class to names"),
    ({"names": {"foliage": ["P*"], "rock": ["P*"]}}, "ground_truth.names.rock",
     "pattern 'P*' already belongs to class 'foliage'"),
    ({"names": {"foliage": ["P*"]}, "classes": {"rock": [1]}}, "ground_truth.names", "not both"),
    ({"names": {"foliage": ["P*"]}, "ignore": [0]}, "ground_truth.names", "ignore_names takes patterns"),
    ({"names": {"foliage": ["P*"]}, "ignore_names": "G*"}, "ground_truth.ignore_names", "expected array"),
    ({"names": {"foliage": ["P*"]}, "colour": 1}, "ground_truth.colour", "unknown key"),
    ({"classes": {"foliage": [1]}, "ignore_names": ["G*"]}, "ground_truth.ignore_names", "unknown key"),
])
def test_name_truth_loader_errors_name_the_key(gt: dict[str, Any], where: str, message: str) -> None:
    with pytest.raises(RulesError) as err:
        parse_rules({"classes": CLASSES, "ground_truth": {"channel": "object_id", **gt}}, "names.toml")
    assert f"names.toml: {where}: " in str(err.value), str(err.value)
    assert message in str(err.value), str(err.value)


def test_name_truth_serialises_with_its_patterns() -> None:
    r = name_rules({"foliage": ["Plant*"]}, ignore_names=["Ground"])
    assert r.to_dict()["ground_truth"] == {"channel": "object_id", "names": {"foliage": ["Plant*"]},
                                           "ignore_names": ["Ground"]}


def test_the_sidecar_a_manifest_is_read_from_is_named_so_runs_record_it(tmp_path: Path) -> None:
    path, _ = crypto_file(tmp_path, sidecar="sidecars/frame_0001.json")
    (layer,) = cm.discover_layers(read_image_file(path).attributes, read_image_file(path).channels)
    assert cm.sidecar_of(layer, path) == tmp_path / "sidecars" / "frame_0001.json"
    (tmp_path / "h").mkdir()
    in_header, _ = crypto_file(tmp_path / "h")
    (header_layer,) = cm.discover_layers(read_image_file(in_header).attributes, read_image_file(in_header).channels)
    assert cm.sidecar_of(header_layer, in_header) is None
