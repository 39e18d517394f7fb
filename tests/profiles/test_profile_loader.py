"""Tests of the engine-profile loader: built-ins, strict validation messages, options, digests, packs."""

from __future__ import annotations

import copy
import importlib.metadata
import re
import sys
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from gbuftools.errors import ProfileError
from gbuftools.profiles import discover, load_profile, parse_profile, registry
from gbuftools.profiles.schema import CONFIDENCE, load_profile_file
from tests.toml_text import write_toml

ROOT = Path(__file__).resolve().parents[2]
UNREAL = ROOT / "engine_profiles" / "unreal-gbuffer.toml"
BUILTINS = discover()


def unreal_data() -> dict[str, Any]:
    return tomllib.loads(UNREAL.read_text(encoding="utf-8"))


def test_toml_writer_round_trips_the_unreal_profile(tmp_path: Path) -> None:
    # The broken-variant tests below rely on the writer changing nothing but the mutation.
    data = unreal_data()
    written = write_toml(tmp_path / "copy.toml", data)
    assert tomllib.loads(written.read_text(encoding="utf-8")) == data
    assert load_profile_file(written).digest == load_profile_file(UNREAL).digest


# --- built-in profiles ---------------------------------------------------------------------------

@pytest.mark.parametrize("entry", BUILTINS, ids=[e.id for e in BUILTINS])
def test_builtin_profile_loads_with_cited_sources(entry: registry.ProfileEntry) -> None:
    assert entry.error is None
    assert entry.profile is not None
    assert entry.origin == "built-in"
    assert entry.profile.id == entry.id
    assert entry.profile.confidence in CONFIDENCE
    assert entry.profile.sources, "every profile cites at least one [[sources]] entry"
    for src in entry.profile.sources:
        assert src.fact and src.ref
        assert src.confidence in CONFIDENCE
    assert entry.profile.channels, "a profile that decodes nothing is useless"


def test_both_shipped_profiles_are_discovered() -> None:
    assert {"unreal-gbuffer", "unreal-bufferviz"} <= {e.id for e in BUILTINS}


@pytest.mark.parametrize("entry", BUILTINS, ids=[e.id for e in BUILTINS])
def test_builtin_digest_is_stable(entry: registry.ProfileEntry) -> None:
    assert entry.profile is not None
    digest = entry.profile.digest
    assert re.fullmatch(r"[0-9a-f]{64}", digest)
    assert load_profile_file(entry.path).digest == digest
    assert load_profile(entry.id).digest == digest
    # Naming the defaults explicitly is the same configuration as naming nothing.
    defaults = {name: o.default for name, o in entry.profile.options.items()}
    assert entry.profile.with_options(defaults).digest == digest
    assert entry.profile.with_options({}).digest == digest
    # The digest is about content, not where the file lives.
    data = tomllib.loads(entry.path.read_text(encoding="utf-8"))
    assert parse_profile(data, "elsewhere/copy.toml").digest == digest


@pytest.mark.parametrize("entry", BUILTINS, ids=[e.id for e in BUILTINS])
def test_builtin_digest_changes_with_content(entry: registry.ProfileEntry) -> None:
    assert entry.profile is not None
    data = tomllib.loads(entry.path.read_text(encoding="utf-8"))
    data["description"] += " (edited)"
    assert parse_profile(data, str(entry.path)).digest != entry.profile.digest


OPTION_CHOICES = [
    pytest.param(e.profile, name, choice, id=f"{e.id}-{name}={choice}")
    for e in BUILTINS if e.profile is not None
    for name, o in e.profile.options.items()
    for choice in o.choices if choice != o.default
]


def test_some_builtin_has_options() -> None:
    # Guards OPTION_CHOICES against silently parametrising over nothing.
    assert OPTION_CHOICES


@pytest.mark.parametrize(("profile", "option", "choice"), OPTION_CHOICES)
def test_builtin_digest_changes_with_each_option(profile: Any, option: str, choice: str) -> None:
    changed = profile.with_options({option: choice})
    assert changed.digest != profile.digest
    assert changed.selected[option] == choice
    # and going back restores the original digest
    default = profile.options[option].default
    assert changed.with_options({option: default}).digest == profile.digest


def test_every_option_combination_has_its_own_digest() -> None:
    p = load_profile("unreal-gbuffer")
    digests = {
        p.with_options({"gbufferc_alpha": a, "gbufferc_transfer": t}).digest
        for a in p.options["gbufferc_alpha"].choices
        for t in p.options["gbufferc_transfer"].choices
    }
    assert len(digests) == 4


# --- options -------------------------------------------------------------------------------------

def test_gbufferc_alpha_ao_swaps_ao_for_indirect_irradiance() -> None:
    default = load_profile("unreal-gbuffer")
    assert "indirect_irradiance" in default.channels
    assert "ao" not in default.channels
    ao = load_profile("unreal-gbuffer", options={"gbufferc_alpha": "ao"})
    assert "ao" in ao.channels
    assert "indirect_irradiance" not in ao.channels
    assert ao.channels["ao"].source == "GBufferC.A"
    # Both stay known to the profile, so decode can say which option enables a channel.
    assert {"ao", "indirect_irradiance"} <= set(ao.all_channels)


def test_gbufferc_transfer_linear_prepends_linear_to_srgb() -> None:
    p = load_profile("unreal-gbuffer")
    assert [c.op for c in p.channels["base_color"].ops] == ["quantize", "srgb_to_linear"]
    linear = p.with_options({"gbufferc_transfer": "linear"})
    assert [c.op for c in linear.channels["base_color"].ops] == [
        "linear_to_srgb", "quantize", "srgb_to_linear"]
    # Other channels are untouched by this option.
    assert linear.channels["roughness"] == p.channels["roughness"]


def test_with_options_rejects_unknown_option_with_suggestion() -> None:
    p = load_profile("unreal-gbuffer")
    with pytest.raises(ProfileError) as exc:
        p.with_options({"gbufferc_alph": "ao"})
    msg = str(exc.value)
    assert str(UNREAL) in msg
    assert "'gbufferc_alph'" in msg
    assert "did you mean 'gbufferc_alpha'?" in msg
    assert "gbufferc_transfer" in msg  # the known options are listed


def test_with_options_rejects_bad_value_with_suggestion() -> None:
    p = load_profile("unreal-gbuffer")
    with pytest.raises(ProfileError) as exc:
        p.with_options({"gbufferc_transfer": "linaer"})
    msg = str(exc.value)
    assert "options.gbufferc_transfer" in msg
    assert "expected one of srgb, linear" in msg
    assert "did you mean 'linear'?" in msg


def test_load_profile_suggests_closest_id() -> None:
    with pytest.raises(ProfileError) as exc:
        load_profile("unreal-gbufer")
    msg = str(exc.value)
    assert "did you mean 'unreal-gbuffer'?" in msg
    assert "unreal-bufferviz" in msg  # the known ids are listed


# --- the strict loader: broken variants of unreal-gbuffer.toml -----------------------------------

Mutation = Callable[[dict[str, Any]], None]


def _set(path: str, value: Any) -> Mutation:
    """A mutation setting a dotted path (``channels.depth.decode.0.op``) to ``value``."""
    *parents, last = path.split(".")

    def mutate(d: dict[str, Any]) -> None:
        node: Any = d
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[int(last) if isinstance(node, list) else last] = value

    return mutate


def _pop(path: str) -> Mutation:
    *parents, last = path.split(".")

    def mutate(d: dict[str, Any]) -> None:
        node: Any = d
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node.pop(int(last) if isinstance(node, list) else last)

    return mutate


def _rename_channel(old: str, new: str) -> Mutation:
    def mutate(d: dict[str, Any]) -> None:
        d["channels"][new] = d["channels"].pop(old)

    return mutate


# (test id, mutation, exact key path the message starts with, fragments it must contain)
BROKEN: list[tuple[str, Mutation, str, tuple[str, ...]]] = [
    ("unknown-top-level-key", _set("descripton", "x"), "descripton",
     ("unknown key", "did you mean 'description'?")),
    ("unknown-target-key", _set("targets.GBufferA.chanels", ["R"]), "targets.GBufferA.chanels",
     ("unknown key", "did you mean 'channels'?")),
    ("unknown-op", _set("channels.depth.decode.0.op", "reverse_z"), "channels.depth.decode[0].op",
     ("unknown op 'reverse_z'", "reversed_z_to_view_depth")),
    ("misspelt-op", _set("channels.metallic.decode.0.op", "quantise"),
     "channels.metallic.decode[0].op", ("unknown op 'quantise'", "did you mean 'quantize'?")),
    ("unknown-op-parameter", _set("channels.metallic.decode.0.bitz", 8),
     "channels.metallic.decode[0].bitz", ("unknown key", "did you mean 'bits'?")),
    ("missing-op-parameter", _pop("channels.metallic.decode.0.bits"),
     "channels.metallic.decode[0].bits", ("op 'quantize' needs parameter 'bits'",)),
    ("normalize-on-scalar", _set("channels.metallic.decode", [{"op": "normalize"}]),
     "channels.metallic.decode[0] (normalize)", ("takes 3 component(s)", "carries 1")),
    ("integer-op-on-float", _set("channels.shading_model.decode",
                                 [{"op": "bitfield", "lsb": 0, "width": 4}]),
     "channels.shading_model.decode[0] (bitfield)", ("takes uint input", "carries float")),
    ("chain-ends-wrong-count", _set("channels.metallic.from", "GBufferB.RG"),
     "channels.metallic.decode", ("chain ends with 2 component(s)", "'metallic' has 1")),
    ("chain-ends-wrong-dtype", _set("channels.stencil.decode", [{"op": "quantize", "bits": 8}]),
     "channels.stencil.decode", ("chain ends with float values", "add unorm_to_uint")),
    ("unknown-target", _set("channels.metallic.from", "GBuferB.R"), "channels.metallic.from",
     ("unknown render target 'GBuferB'", "did you mean 'GBufferB'?")),
    ("unknown-channel-letter", _set("channels.metallic.from", "GBufferB.X"),
     "channels.metallic.from", ("has channels R, G, B, A", "cannot read 'X'")),
    ("from-without-channels", _set("channels.metallic.from", "GBufferB"),
     "channels.metallic.from", ("expected 'Target.Channels'",)),
    ("unknown-canonical-channel", _rename_channel("roughness", "roughnes"), "channels.roughnes",
     ("unknown canonical channel", "did you mean 'roughness'?")),
    ("camera-ref-not-required", _set("camera.required", []),
     "channels.depth.decode[0].near", ("camera parameter 'near'", "[camera].required")),
    ("camera-ref-misspelt", _set("channels.depth.decode.0.near", {"camera": "nera"}),
     "channels.depth.decode[0].near", ("camera parameter 'nera'", "did you mean 'near'?")),
    ("camera-ref-on-literal-param", _set("channels.metallic.decode.0.bits", {"camera": "near"}),
     "channels.metallic.decode[0].bits", ("not a camera reference",)),
    ("file-template-placeholder", _set("targets.GBufferA.files", ["{frame}_{eye}"]),
     "targets.GBufferA.files", ("placeholder", "'{frame}_{eye}'")),
    ("file-template-without-frame", _set("targets.GBufferA.files", ["GBufferA"]),
     "targets.GBufferA.files", ("placeholder",)),
    ("file-template-leaves-the-capture", _set("targets.GBufferA.files", ["../{frame}_GBufferA"]),
     "targets.GBufferA.files", ("inside the capture folder", "'../{frame}_GBufferA'")),
    ("file-template-absolute", _set("targets.GBufferA.files", ["/etc/{frame}"]),
     "targets.GBufferA.files", ("inside the capture folder", "'/etc/{frame}'")),
    ("file-template-drive", _set("targets.GBufferA.files", ["C:\\{frame}"]),
     "targets.GBufferA.files", ("inside the capture folder",)),
    ("unknown-storage", _set("targets.GBufferB.storage", "unorm9"), "targets.GBufferB.storage",
     ("unknown storage 'unorm9'", "did you mean 'unorm8'?")),
    ("storage-item-not-a-string", _set("targets.GBufferB.storage", [{"bits": 8}] * 4),
     "targets.GBufferB.storage", ("unknown storage",)),
    ("storage-count-mismatch", _set("targets.GBufferA.storage", ["unorm10"] * 3),
     "targets.GBufferA.storage", ("gives 3 entries for 4 channels",)),
    ("when-unknown-option", _set("channels.ao.when", {"gbufferc_alph": "ao"}),
     "channels.ao.when.gbufferc_alph", ("unknown profile option", "did you mean 'gbufferc_alpha'?")),
    ("when-unknown-value", _set("channels.base_color.decode.0.when", {"gbufferc_transfer": "linaer"}),
     "channels.base_color.decode[0].when.gbufferc_transfer",
     ("expected one of srgb, linear", "did you mean 'linear'?")),
    ("string-for-integer", _set("channels.metallic.decode.0.bits", "8"),
     "channels.metallic.decode[0].bits", ("expected integer, found string '8'",)),
    ("float-for-integer", _set("channels.metallic.decode.0.bits", 8.0),
     "channels.metallic.decode[0].bits", ("expected integer, found number 8.0",)),
    ("bool-for-number", _set("channels.depth.decode.0.near", True),
     "channels.depth.decode[0].near", ("expected number, found boolean True",)),
    ("bool-for-tolerance", _set("checks.0.tolerance", True), "checks[0].tolerance",
     ("expected number, found boolean",)),
    ("string-for-bool", _set("targets.GBufferD.optional", "yes"), "targets.GBufferD.optional",
     ("expected boolean, found string 'yes'",)),
    ("string-format-version", _set("format_version", "1"), "format_version",
     ("expected integer, found string '1'",)),
    ("missing-engine", _pop("engine"), "engine", ("required key is missing",)),
    ("missing-from", _pop("channels.metallic.from"), "channels.metallic.from",
     ("required key is missing",)),
    ("missing-sources", _pop("sources"), "sources", ("cites at least one source",)),
    ("wrong-format", _set("format", "gbuftools-rules"), "format",
     ("expected 'gbuftools-profile', found 'gbuftools-rules'",)),
    ("wrong-format-version", _set("format_version", 2), "format_version",
     ("supported versions", "found 2")),
    ("valid-finite-misspelt", _set("valid.finite", ["depht"]), "valid.finite",
     ("'depht' is not decoded", "did you mean 'depth'?")),
    ("valid-finite-not-decoded", _set("valid.finite", ["velocity"]), "valid.finite",
     ("'velocity' is not decoded",)),
    ("option-default-not-a-choice", _set("options.gbufferc_alpha.default", "a"),
     "options.gbufferc_alpha.default", ("expected one of indirect_irradiance, ao",)),
    ("source-confidence", _set("sources.0.confidence", "hi"), "sources[0].confidence",
     ("did you mean 'high'?",)),
    ("check-channel", _set("checks.0.channel", "normals"), "checks[0].channel",
     ("did you mean 'normal'?",)),
]


def _assert_names_key_path(msg: str, source: str, key_path: str, fragments: tuple[str, ...]) -> None:
    # "<source>: <key path>" then ':' or ' (': the path is exact, not a prefix of a longer one.
    assert re.match(re.escape(f"{source}: {key_path}") + r"(:| \()", msg), msg
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in {msg!r}"


@pytest.mark.parametrize(("mutate", "key_path", "fragments"),
                         [pytest.param(m, k, f, id=i) for i, m, k, f in BROKEN])
def test_broken_profile_file_names_file_and_key_path(
        tmp_path: Path, mutate: Mutation, key_path: str, fragments: tuple[str, ...]) -> None:
    data = unreal_data()
    mutate(data)
    path = write_toml(tmp_path / "broken-unreal.toml", data)
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    _assert_names_key_path(str(exc.value), str(path), key_path, fragments)


@pytest.mark.parametrize(("mutate", "key_path", "fragments"),
                         [pytest.param(m, k, f, id=i) for i, m, k, f in BROKEN[:6]])
def test_parse_profile_names_the_given_source(
        mutate: Mutation, key_path: str, fragments: tuple[str, ...]) -> None:
    data = unreal_data()
    mutate(data)
    with pytest.raises(ProfileError) as exc:
        parse_profile(data, "pack:vendor/custom.toml")
    _assert_names_key_path(str(exc.value), "pack:vendor/custom.toml", key_path, fragments)


def test_the_unmutated_profile_parses() -> None:
    # Without this, every BROKEN case could pass because the base itself fails.
    p = parse_profile(unreal_data(), "ok.toml")
    assert p.id == "unreal-gbuffer"


def test_chain_is_typechecked_under_the_option_that_enables_an_op() -> None:
    # An op guarded by `when` is still checked: a bad op that only runs with
    # gbufferc_transfer=linear must fail at load, not on the first linear capture.
    data = unreal_data()
    data["channels"]["base_color"]["decode"][0] = {
        "op": "bitfield", "lsb": 0, "width": 4, "when": {"gbufferc_transfer": "linear"}}
    with pytest.raises(ProfileError) as exc:
        parse_profile(data, "x.toml")
    _assert_names_key_path(str(exc.value), "x.toml", "channels.base_color.decode[0] (bitfield)",
                           ("takes uint input",))


def test_not_toml_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "garbage.toml"
    path.write_text('format = "gbuftools-profile"\n[[[targets\n', encoding="utf-8")
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ")
    assert "is not valid TOML" in msg


def test_non_utf8_bytes_name_the_file_and_offset(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'format = "gbuftools-profile"\ndescription = "caf\xe9"\n')
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ")
    assert "not UTF-8" in msg
    assert f"byte {path.read_bytes().index(0xE9)}" in msg


def test_missing_file_is_a_profile_error(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    assert str(path) in str(exc.value)


# --- third-party packs ---------------------------------------------------------------------------

PACK_GROUP = registry.ENTRY_POINT_GROUP


@pytest.fixture
def pack(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[..., None]]:
    """Install fake entry points (and importable pack packages) for one test."""
    monkeypatch.syspath_prepend(str(tmp_path))
    created: list[str] = []

    def install(points: dict[str, str], packages: dict[str, dict[str, dict[str, Any] | bytes]]) -> None:
        for pkg, files in packages.items():
            folder = tmp_path / pkg
            folder.mkdir()
            (folder / "__init__.py").write_text("")
            for name, content in files.items():
                if isinstance(content, bytes):
                    (folder / name).write_bytes(content)
                else:
                    write_toml(folder / name, content)
            created.append(pkg)
        eps = [importlib.metadata.EntryPoint(name, value, PACK_GROUP) for name, value in points.items()]

        def fake_entry_points(**kw: Any) -> list[importlib.metadata.EntryPoint]:
            return [ep for ep in eps if kw.get("group") in (None, ep.group)]

        monkeypatch.setattr(registry.importlib.metadata, "entry_points", fake_entry_points)

    yield install
    for pkg in created:
        sys.modules.pop(pkg, None)


def test_broken_pack_is_listed_and_builtins_still_load(pack: Callable[..., None]) -> None:
    good = unreal_data()
    good["id"] = "vendor-gbuffer"
    bad = copy.deepcopy(good)
    bad["id"] = "vendor-broken"
    bad["channels"]["depth"]["decode"][0]["op"] = "reverse_z"
    # An unhashable storage item once escaped as TypeError and took discover() down with it.
    crashy = copy.deepcopy(good)
    crashy["id"] = "vendor-crashy"
    crashy["targets"]["GBufferB"]["storage"] = [{"bits": 8}] * 4
    pack({"vendor": "gbuf_test_pack_vendor", "ghost": "gbuf_test_pack_that_does_not_exist"},
         {"gbuf_test_pack_vendor": {"vendor-gbuffer.toml": good, "vendor-broken.toml": bad,
                                    "vendor-crashy.toml": crashy}})

    entries = {e.id: e for e in discover()}
    for builtin in BUILTINS:
        assert entries[builtin.id].error is None
        assert entries[builtin.id].profile is not None
        assert entries[builtin.id].profile.digest == builtin.profile.digest  # type: ignore[union-attr]

    ghost = entries["ghost"]
    assert ghost.profile is None
    assert ghost.origin == "pack ghost"
    assert "cannot load entry point 'gbuf_test_pack_that_does_not_exist'" in ghost.error

    broken = entries["vendor-broken"]
    assert broken.profile is None
    assert broken.origin == "pack vendor"
    assert "channels.depth.decode[0].op" in broken.error
    assert str(broken.path) in broken.error
    assert entries["vendor-crashy"].profile is None
    assert "targets.GBufferB.storage" in entries["vendor-crashy"].error

    assert entries["vendor-gbuffer"].profile is not None
    assert entries["vendor-gbuffer"].origin == "pack vendor"

    # The registry serves the built-ins and the pack's good profile, and names the broken one.
    assert load_profile("unreal-gbuffer").id == "unreal-gbuffer"
    assert load_profile("vendor-gbuffer").id == "vendor-gbuffer"
    with pytest.raises(ProfileError, match=r"profile 'vendor-broken' \(.*\) is broken: .*reverse_z"):
        load_profile("vendor-broken")
    with pytest.raises(ProfileError, match="is broken: cannot load entry point"):
        load_profile("ghost")


def test_pack_with_undecodable_file_does_not_hide_its_good_profiles(pack: Callable[..., None]) -> None:
    good = unreal_data()
    good["id"] = "other-gbuffer"
    pack({"other": "gbuf_test_pack_other"},
         {"gbuf_test_pack_other": {"a-garbage.toml": b"\xff\xfe not toml", "other.toml": good}})
    entries = {e.id: e for e in discover()}
    assert entries["a-garbage"].profile is None
    assert "not UTF-8" in entries["a-garbage"].error
    assert entries["other-gbuffer"].profile is not None
