"""Decoding through code tables gives exactly what the array path gives, on every shipped layout."""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest

from gbuftools.classify import classify
from gbuftools.pipeline import open_capture
from gbuftools.rules import load_rules
from gbuftools.sample_dumps import DUMPS

ROOT = Path(__file__).resolve().parents[2]
# The package re-exports the function decode under the module's name; take the module itself.
decode_module = importlib.import_module("gbuftools.decode")


@pytest.mark.parametrize("dump", sorted(DUMPS))
def test_table_and_array_paths_agree_bit_for_bit(dump: str, monkeypatch: pytest.MonkeyPatch) -> None:
    capture = open_capture(ROOT / "sample_dumps" / dump, DUMPS[dump].profile)
    fast = capture.read(capture.frames[1])
    used = []
    real = decode_module._decode_by_table

    def spy(*args: object) -> object:
        out = real(*args)
        used.append(out is not None)
        return out

    monkeypatch.setattr(decode_module, "_decode_by_table", spy)
    capture.read(capture.frames[1])
    monkeypatch.setattr(decode_module, "_decode_by_table", lambda *_: None)
    slow = capture.read(capture.frames[1])
    assert set(fast.channels) == set(slow.channels)
    for name in fast.channels:
        a, b = fast.channels[name], slow.channels[name]
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert np.array_equal(fast.valid, slow.valid)
    # Every dump but Blender's (float32 scalars, half only in colour passes) stores a scalar
    # channel as half or 8/16-bit codes, so the tables are really exercised.
    assert any(used) == (dump != "blender")


@pytest.mark.parametrize("dump", sorted(DUMPS))
def test_vector_channels_through_per_component_tables_equal_the_array_path(dump: str,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    # base_color's quantize + sRGB and normal's quantize + bias run per component through code
    # tables, normal's normalize in the same pass; the values are those of the ops on the whole
    # stacked array, bit for bit.
    capture = open_capture(ROOT / "sample_dumps" / dump, DUMPS[dump].profile)
    vectors = [n for n, spec in capture.profile.channels.items() if len(spec.components) > 1]
    fast = capture.read(capture.frames[1])
    used = []
    real = decode_module._by_component_tables

    def spy(*args: object) -> object:
        out = real(*args)
        used.append(out[0] is not None)
        return out

    monkeypatch.setattr(decode_module, "_by_component_tables", spy)
    capture.read(capture.frames[1])
    monkeypatch.setattr(decode_module, "_by_component_tables", lambda *_: (None, 0, False))
    slow = capture.read(capture.frames[1])
    for name in vectors:
        if name in fast.channels:
            a, b = fast.channels[name], slow.channels[name]
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    if dump in ("unreal-gbuffer", "unity-builtin", "cryengine"):
        assert any(used), "no vector channel took the table path"


def test_a_bad_code_falls_back_to_the_array_path_and_its_error(tmp_path: Path) -> None:
    import OpenEXR

    from gbuftools.errors import InvalidPixelsError

    src = ROOT / "sample_dumps" / "unreal-bufferviz"
    for p in src.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    path = tmp_path / "HighresScreenshot00012_Metallic.exr"
    ch = {k: v.pixels.copy() for k, v in OpenEXR.File(str(path), separate_channels=True).parts[0].channels.items()}
    ch["R"][90, 160] = np.float16(np.nan)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, ch).write(str(path))
    capture = open_capture(tmp_path, "unreal-bufferviz")
    frame = capture.read(next(f for f in capture.frames if f.frame_id == "HighresScreenshot00012"))
    # The codes are checked by whoever reads them: making the array, or classifying from
    # the codes, and either way the array path's error is raised.
    message = r"frame HighresScreenshot00012: channel metallic: 1 valid pixel"
    with pytest.raises(InvalidPixelsError, match=message):
        frame.channels["metallic"]
    with pytest.raises(InvalidPixelsError, match=message):
        classify(frame, load_rules(ROOT / "examples" / "rules" / "sample_scene.toml"))


@pytest.mark.parametrize("dump", sorted(DUMPS))
def test_classifying_from_codes_equals_classifying_decoded_floats(dump: str) -> None:
    from gbuftools.classify import classify, coded_truth, truth_from_channel
    from gbuftools.frame import Frame
    from gbuftools.rules import load_rules

    capture = open_capture(ROOT / "sample_dumps" / dump, DUMPS[dump].profile)
    # The richest of the example rule sets this profile can evaluate.
    for name in ("sample_scene", "cross_engine", "cross_engine_roughness"):
        rules = load_rules(ROOT / "examples" / "rules" / f"{name}.toml")
        if set(rules.channels) <= set(capture.profile.decodable):
            break
    coded = capture.read(capture.frames[0])
    floats = Frame(coded.id, {n: coded.channels[n] for n in coded.channels}, coded.valid, coded.meta)
    assert not floats.coded
    truth = np.random.default_rng(0).integers(-1, len(rules.classes) + 1, coded.size).astype(np.int32)
    a_labels, a_conf = classify(coded, rules, truth=truth)
    b_labels, b_conf = classify(floats, rules, truth=truth)
    assert np.array_equal(a_labels.labels, b_labels.labels)
    assert np.array_equal(a_conf.counts, b_conf.counts)
    # Truth from the dump's own id channel: looked up per code inside the table kernel when
    # the channel is held as codes, or as an index array; the same scores either way.
    if rules.ground_truth is not None and rules.ground_truth.channel in capture.profile.decodable:
        frame = capture.read(capture.frames[0])
        by_codes = coded_truth(frame, rules)
        as_array = truth_from_channel(frame, rules)
        if by_codes is not None:
            assert np.array_equal(by_codes.indices(), as_array)
            narrow = by_codes.indices(narrow=True)
            assert narrow.dtype == np.int8 and np.array_equal(narrow, as_array)
            c_labels, c_conf = classify(frame, rules, truth=by_codes)
            d_labels, d_conf = classify(floats, rules, truth=as_array)
            assert np.array_equal(c_labels.labels, d_labels.labels)
            assert np.array_equal(c_conf.counts, d_conf.counts) and c_conf.ignored == d_conf.ignored


def test_narrow_truth_indices_keep_int32_when_a_class_index_does_not_fit_int8() -> None:
    from gbuftools.classify import CodedTruth

    codes = np.array([[0, 1], [2, 3]], np.uint8)
    table = np.full(256, -1, np.int32)
    table[1:3] = (5, 127)
    assert CodedTruth(codes, table).indices(narrow=True).dtype == np.int8
    table[3] = 128
    wide = CodedTruth(codes, table).indices(narrow=True)
    assert wide.dtype == np.int32 and wide.tolist() == [[-1, 5], [127, 128]]


def test_an_overshooting_code_on_a_kept_channel_is_an_error(tmp_path: Path) -> None:
    """A channel kept as codes (never gathered) is still range-checked when read: a half
    1.0625 in the metallic buffer visualisation, on a valid pixel, is caught by the code
    table's flags in the classification pass and reported with the array path's message."""
    import OpenEXR

    from gbuftools.errors import InvalidPixelsError

    src = ROOT / "sample_dumps" / "unreal-bufferviz"
    for p in src.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    path = tmp_path / "HighresScreenshot00012_Metallic.exr"
    ch = {k: v.pixels.copy() for k, v in OpenEXR.File(str(path), separate_channels=True).parts[0].channels.items()}
    capture = open_capture(tmp_path, "unreal-bufferviz")
    target = next(f for f in capture.frames if f.frame_id == "HighresScreenshot00012")
    frame = capture.read(target)
    assert "metallic" in frame.coded
    y, x = np.argwhere(frame.valid)[0]
    ch["R"][y, x] = np.float16(1.0625)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, ch).write(str(path))
    message = r"channel metallic: values must lie in \[0.0, 1.0\], found \[0, 1.0625\]"
    bad = capture.read(target)
    assert "metallic" in bad.coded
    with pytest.raises(InvalidPixelsError, match=message):
        classify(bad, load_rules(ROOT / "examples" / "rules" / "sample_scene.toml"))
    with pytest.raises(InvalidPixelsError, match=message):
        bad.channels["metallic"]


def test_code_flags_mark_refused_codes_and_values_outside_the_range() -> None:
    half = np.dtype(np.float16)
    key = (half.str, (("one_minus", ()),), np.dtype(np.float32).str)
    flags = decode_module._code_flags(key, "roughness")
    code = {v: int(np.array([v], np.float16).view(np.uint16)[0]) for v in (0.25, 2.0, -0.5)}
    nan_code = int(np.array([np.nan], np.float16).view(np.uint16)[0])
    assert flags[code[0.25]] == 0
    assert flags[code[2.0]] == 2 and flags[code[-0.5]] == 2  # 1 - x leaves [0, 1]: breaks on valid pixels
    assert flags[nan_code] & 1  # refused anywhere
    depth_key = (half.str, (("reversed_z_to_view_depth", (("near", 10.0),)),), np.dtype(np.float32).str)
    depth_flags = decode_module._code_flags(depth_key, "depth")
    assert depth_flags[code[-0.5]] & 1 and depth_flags[code[0.25]] == 0


@pytest.mark.parametrize("bits", [2, 8, 10, 12])
@pytest.mark.parametrize("op", ["quantize", "unorm_to_uint"])
def test_unorm_data_saved_as_float_decodes_through_codes(bits: int, op: str, tmp_path: Path) -> None:
    """A UNORM texel stored as float32 (a float EXR of an 8- or 10-bit target) is snapped to
    its code by a kernel and decoded through a table over the 2^bits codes: the same values
    as the array path, codes of the narrowest type, and refused values still refused."""
    from gbuftools.io import pick_target, read_image_file, write_exr
    from gbuftools.profiles.schema import ChannelSpec, OpCall

    rng = np.random.default_rng(bits)
    x = (rng.integers(0, 2**bits, (19, 23)) / (2**bits - 1)).astype(np.float32)
    x += rng.uniform(-2e-4, 2e-4, x.shape).astype(np.float32)
    name = "roughness" if op == "quantize" else "stencil"
    if op == "unorm_to_uint" and bits > 8:
        name = "object_id"
    spec = ChannelSpec(name=name, target="T", components=("R",), ops=(OpCall(op, (("bits", bits),)),),
                       when=(), note="")

    def raw_of(data: np.ndarray) -> object:
        write_exr(tmp_path / "t.exr", {"R": data})
        return pick_target(read_image_file(tmp_path / "t.exr"), ("R",), name="T")

    raw = raw_of(x)
    coded = decode_module._decode_by_table(spec, raw, {})
    assert coded is not None and coded.codes.dtype == (np.uint8 if bits <= 8 else np.uint16)
    slow = decode_module._run_chain(spec, raw, {}, "test")
    assert np.array_equal(coded.gather(coded.table, coded.codes).astype(slow.dtype), slow)
    bad = x.copy()
    bad[3, 4] = 1.5
    assert decode_module._decode_by_table(spec, raw_of(bad), {}) is None


@pytest.mark.parametrize("storage", [np.float16, np.float32])
@pytest.mark.parametrize("bits", [8, 10])
@pytest.mark.parametrize("data", ["unit", "sky", "octahedral", "xy_cleared", "nan"])
def test_normalize_fused_with_the_gather_decodes_and_refuses_as_the_array_path(
        storage: type, bits: int, data: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """quantize, unorm_to_snorm and a unit-length-checked normalize through the component tables
    and one fused pass: the array path's values bit for bit (cleared texels and short vectors
    included), its unit-length refusal with the same message, and a refused code still sent
    down the array path, whose error names it."""
    from gbuftools.errors import InvalidPixelsError
    from gbuftools.io import pick_target, read_image_file, write_exr
    from gbuftools.profiles.schema import ChannelSpec, OpCall

    rng = np.random.default_rng(bits)
    n = rng.normal(size=(37, 41, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    if data == "octahedral":
        # Unreal's mobile deferred layout: an octahedral pair in R, G and a constant B.
        n[..., :2] = n[..., :2] / np.abs(n).sum(-1, keepdims=True)
        n[..., 2] = 0
    scale = 2**bits - 1
    biased = np.round((n * 0.5 + 0.5) * scale) / scale
    biased[rng.random(n.shape[:2]) < (0.8 if data == "sky" else 0.1)] = 0  # cleared texels, -1 after the bias
    biased[rng.random(n.shape[:2]) < 0.05] = np.round(0.5 * scale) / scale  # the shortest vectors the codes hold
    if data == "xy_cleared":
        # (-1, -1, ~0) is no cleared texel: counted, it is too long for a unit normal.
        biased[rng.random(n.shape[:2]) < 0.6] = (0, 0, np.round(0.5 * scale) / scale)
    if data == "nan":
        biased[5, 7, 1] = np.nan
    write_exr(tmp_path / "t.exr", {c: biased[..., i].astype(storage) for i, c in enumerate("RGB")})
    raw = pick_target(read_image_file(tmp_path / "t.exr"), ("R", "G", "B"), name="T")
    ops = (OpCall("quantize", (("bits", bits),)), OpCall("unorm_to_snorm", ()),
           OpCall("normalize", (("unit_tolerance", 0.05),)))
    spec = ChannelSpec(name="normal", target="T", components=("R", "G", "B"), ops=ops, when=(), note="")

    def chain() -> np.ndarray | str:
        try:
            return decode_module._run_chain(spec, raw, {}, "frame f: channel normal")
        except InvalidPixelsError as err:
            return str(err)

    fast = chain()
    if data in ("unit", "sky"):
        assert decode_module._by_component_tables(spec, raw, {}, "")[1] == len(ops)  # the fused pass ran
    if data in ("octahedral", "xy_cleared"):
        with pytest.raises(InvalidPixelsError, match="not unit length"):  # refused in the fused pass
            decode_module._by_component_tables(spec, raw, {}, "frame f: channel normal")
    monkeypatch.setattr(decode_module, "_by_component_tables", lambda *_: (None, 0, False))
    slow = chain()
    if data in ("unit", "sky"):
        assert isinstance(fast, np.ndarray) and fast.dtype == slow.dtype and np.array_equal(fast, slow)
    else:
        assert fast == slow
        assert ("decode[0] (quantize)" if data == "nan" else "decode[2] (normalize)") in fast


@pytest.mark.parametrize(("ops", "bounded"), [
    ((("quantize", (("bits", 8),)), ("srgb_to_linear", ())), True),
    # Half codes of 2.0 and beyond decode to themselves: the tables prove nothing.
    ((("srgb_to_linear", ()),), False),
])
def test_a_vector_channel_is_range_checked_unless_its_tables_prove_the_range(
        ops: tuple, bounded: bool, tmp_path: Path) -> None:
    """Base colour gathered from tables whose every number is in [0, 1] needs no range pass; from
    tables that hold larger numbers it is checked, and an overshooting texel is refused."""
    from gbuftools.errors import InvalidPixelsError
    from gbuftools.io import pick_target, read_image_file, write_exr
    from gbuftools.profiles.schema import ChannelSpec, OpCall

    colour = np.random.default_rng(4).random((9, 11, 3)).astype(np.float16)
    spec = ChannelSpec(name="base_color", target="T", components=("R", "G", "B"),
                       ops=tuple(OpCall(op, params) for op, params in ops), when=(), note="")
    write_exr(tmp_path / "t.exr", {c: colour[..., i] for i, c in enumerate("RGB")})
    raw = pick_target(read_image_file(tmp_path / "t.exr"), ("R", "G", "B"), name="T")
    value, proven = decode_module._chain(spec, raw, {}, "frame f: channel base_color")
    assert proven is bounded
    assert np.array_equal(value, decode_module._run_chain(spec, raw, {}, "frame f: channel base_color"))
    colour[2, 3, 1] = 1.5
    write_exr(tmp_path / "t.exr", {c: colour[..., i] for i, c in enumerate("RGB")})
    raw = pick_target(read_image_file(tmp_path / "t.exr"), ("R", "G", "B"), name="T")
    if bounded:
        # quantize refuses 1.5 itself, so the tables' proof holds only for values they list.
        with pytest.raises(InvalidPixelsError, match=r"decode\[0\] \(quantize\)"):
            decode_module._chain(spec, raw, {}, "frame f: channel base_color")
        return
    value, proven = decode_module._chain(spec, raw, {}, "frame f: channel base_color")
    assert not proven
    with pytest.raises(InvalidPixelsError, match=r"values must lie in \[0.0, 1.0\]"):
        decode_module._check_range("base_color", value, np.ones((9, 11), bool), "frame f", "t.exr")


def test_an_infinity_in_a_code_table_is_out_of_range_and_nan_is_a_refusal() -> None:
    assert decode_module._within_range(np.array([np.nan, 0.0, 1.0], np.float32), "base_color")
    assert not decode_module._within_range(np.array([-np.inf, 0.5], np.float32), "base_color")
    assert not decode_module._within_range(np.array([0.5, 1.01], np.float32), "base_color")


def test_kept_truth_tables_follow_the_rule_set_and_its_ignored_classes() -> None:
    # A coded truth channel's class table and its ignore_in_eval form are kept per rule set and
    # code table: rule sets that map the same stencil differently, or skip a class, each get
    # theirs, in any order, scored as the per-pixel truth arrays of a float frame score.
    import tomllib

    from gbuftools.classify import coded_truth
    from gbuftools.frame import Frame
    from gbuftools.rules import parse_rules

    path = ROOT / "examples" / "rules" / "sample_scene.toml"
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    moved = {**doc, "ground_truth": {"channel": "stencil", "classes": {"foliage": [3], "metal": [1, 2, 4]}}}
    skipped = {**doc, "classes": [{**c, "ignore_in_eval": c["name"] == "metal"} for c in doc["classes"]]}
    variants = [parse_rules(d, name) for d, name in ((doc, "as shipped"), (moved, "moved"), (skipped, "skipped"))]
    capture = open_capture(ROOT / "sample_dumps" / "unreal-gbuffer", "unreal-gbuffer",
                           channels=[*variants[0].channels, "stencil"])
    frame = capture.read(capture.frames[0])
    stencil = np.asarray(frame.channels["stencil"]).astype(np.int64)
    floats = Frame(frame.id, {n: frame.channels[n] for n in frame.channels}, frame.valid, frame.meta)
    for rules in (*variants, variants[0], variants[2], variants[1]):
        index = {c.name: i + 1 for i, c in enumerate(rules.classes)}
        want = np.zeros(stencil.shape, np.int32)
        for name, values in rules.ground_truth.values:
            want[np.isin(stencil, values)] = index[name]
        truth = coded_truth(frame, rules)
        assert truth is not None and np.array_equal(truth.indices(), want), rules.path
        by_codes = classify(frame, rules, truth=truth)[1]
        by_pixels = classify(floats, rules, truth=want)[1]
        assert np.array_equal(by_codes.counts, by_pixels.counts), rules.path
        assert by_codes.ignored == by_pixels.ignored, rules.path
    # One truth for two rule sets that map alike but skip differently: each applies its own skips.
    shared = coded_truth(frame, variants[0])
    assert classify(frame, variants[0], truth=shared)[1].ignored == 0
    assert classify(frame, variants[2], truth=shared)[1].ignored == int((stencil == 3).sum()) > 0
