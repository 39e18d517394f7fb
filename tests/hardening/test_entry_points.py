"""Third-party profile packs: real distributions found through entry points, each listed with its
origin, and a broken or clashing pack disables only itself.

The packs are installed the way pip leaves them: a package folder and a
``*.dist-info`` folder (METADATA, entry_points.txt) on ``sys.path``, here a tmp
folder put on PYTHONPATH for a fresh ``python -m gbuftools``, so
``importlib.metadata`` finds them exactly as it finds installed wheels.

Decisions tested here (README "Profiles"): a built-in id always means the built-in
profile, and a pack profile reusing it is listed as disabled; two packs giving one
id are both disabled, since which wins would hang on the order of ``sys.path``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.hardening.helpers import ROOT, UNREAL_TOML, copy_capture, run_in_fresh_python

pytestmark = pytest.mark.slow

GOOD = ('extends = "unreal-gbuffer"\nid = "vendor-good"\n'
        'description = "a vendor calibration of the Unreal G-buffer"\n')
# A whole copy of the built-in under its own id (``extends`` of itself would be a cycle).
CLASH = UNREAL_TOML.read_text(encoding="utf-8").replace('description = "',
                                                         'description = "A PACK COPY THAT MUST NOT WIN: ', 1)
TWIN = 'extends = "unreal-gbuffer"\nid = "vendor-twin"\ndescription = "twin from {pack}"\n'


def _distribution(site: Path, dist: str, version: str, points: dict[str, str],
                  package: str | None = None, files: dict[str, str] | None = None, init: str = "") -> None:
    """One installed distribution: METADATA and entry_points.txt in ``<dist>-<version>.dist-info``."""
    info = site / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    lines = "".join(f"{name} = {value}\n" for name, value in points.items())
    (info / "entry_points.txt").write_text(f"[gbuftools.profiles]\n{lines}")
    if package is not None:
        folder = site / package
        folder.mkdir()
        (folder / "__init__.py").write_text(init)
        for name, text in (files or {}).items():
            (folder / name).write_text(text)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    site = tmp_path_factory.mktemp("site")
    _distribution(site, "gbuf-escape-pack-good", "1.2.0", {"good": "gbuf_escape_pack_good"}, "gbuf_escape_pack_good",
                  {"vendor-good.toml": GOOD, "broken.toml": "id = 'broken\nnot toml at all [[",
                   "clash.toml": CLASH, "twin.toml": TWIN.format(pack="good"),
                   "twin-child.toml": 'extends = "vendor-twin"\nid = "vendor-twin-child"\n'})
    _distribution(site, "gbuf-escape-pack-twin", "0.3", {"twin": "gbuf_escape_pack_twin"}, "gbuf_escape_pack_twin",
                  {"twin.toml": TWIN.format(pack="twin")})
    _distribution(site, "gbuf-escape-pack-bad", "0.1", {"bad": "gbuf_escape_pack_bad"}, "gbuf_escape_pack_bad",
                  init='raise ImportError("gbuf_escape_pack_bad needs libfoo, which is not installed")\n')
    _distribution(site, "gbuf-escape-pack-exit", "0.1", {"exiting": "gbuf_escape_pack_exit"},
                  "gbuf_escape_pack_exit", init="import sys\nsys.exit(7)\n")
    _distribution(site, "gbuf-escape-pack-ghost", "0.1", {"ghost": "gbuf_escape_pack_not_there"})
    return site


@pytest.fixture(scope="module")
def results(site: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int, str, str]]:
    """Every command of this module in one fresh interpreter with the packs on its path."""
    work = tmp_path_factory.mktemp("packs-work")
    cap = copy_capture(work / "cap", ("frame0000",))
    commands = {
        "json": ["profiles", "--json"],
        "table": ["profiles"],
        "show-builtin": ["profiles", "show", "unreal-gbuffer"],
        "show-twin": ["profiles", "show", "vendor-twin"],
        "decode": ["decode", cap, "--profile", "vendor-good", "--output", work / "out"],
    }
    done = run_in_fresh_python(*commands.values(), pythonpath=site)
    for _, out, err in done:
        assert "Traceback" not in out + err
    return dict(zip(commands, done, strict=True)) | {"out": (0, str(work / "out"), "")}


@pytest.fixture(scope="module")
def listing(results: dict[str, tuple[int, str, str]]) -> list[dict[str, Any]]:
    code, out, err = results["json"]
    assert code == 0, err
    return json.loads(out)


def _entries(listing: list[dict[str, Any]], pid: str) -> list[dict[str, Any]]:
    return [e for e in listing if e["id"] == pid]


def test_every_builtin_still_loads_beside_the_packs(listing: list[dict[str, Any]]) -> None:
    builtins = sorted(p.stem for p in (ROOT / "engine_profiles").glob("*.toml"))
    loaded = sorted(e["id"] for e in listing if e["origin"] == "built-in" and e["error"] is None)
    assert loaded == builtins


def test_a_pack_profile_is_listed_with_its_distribution(listing: list[dict[str, Any]], site: Path) -> None:
    (good,) = _entries(listing, "vendor-good")
    assert good["error"] is None and good["engine"] == "unreal"
    assert good["origin"] == "pack good (gbuf-escape-pack-good 1.2.0)"
    assert Path(good["path"]) == site / "gbuf_escape_pack_good" / "vendor-good.toml"


def test_a_broken_toml_disables_only_that_profile(listing: list[dict[str, Any]], site: Path) -> None:
    (broken,) = _entries(listing, "broken")
    assert broken["origin"] == "pack good (gbuf-escape-pack-good 1.2.0)"
    assert str(site / "gbuf_escape_pack_good" / "broken.toml") in broken["error"]
    assert _entries(listing, "vendor-good")[0]["error"] is None  # same pack, still loads


def test_a_pack_reusing_a_builtin_id_is_disabled_and_the_builtin_wins(listing: list[dict[str, Any]]) -> None:
    builtin, clash = sorted(_entries(listing, "unreal-gbuffer"), key=lambda e: e["origin"] != "built-in")
    assert builtin["origin"] == "built-in" and builtin["error"] is None
    assert clash["origin"].startswith("pack good") and clash["engine"] is None
    assert "is the built-in profile's" in clash["error"] and "disabled" in clash["error"]


def test_two_packs_giving_one_id_are_both_disabled(listing: list[dict[str, Any]]) -> None:
    twins = _entries(listing, "vendor-twin")
    assert sorted(e["origin"] for e in twins) == ["pack good (gbuf-escape-pack-good 1.2.0)",
                                                  "pack twin (gbuf-escape-pack-twin 0.3)"]
    for twin in twins:
        other = next(e for e in twins if e is not twin)
        assert twin["error"] is not None and other["origin"] in twin["error"] and "disabled" in twin["error"]


def test_extends_of_an_id_two_packs_give_is_refused(listing: list[dict[str, Any]], site: Path) -> None:
    (child,) = _entries(listing, "twin-child")
    assert child["error"] is not None and "'vendor-twin' is given by several packs" in child["error"]
    assert str(site / "gbuf_escape_pack_twin" / "twin.toml") in child["error"]


@pytest.mark.parametrize(("name", "phrases"), [
    ("bad", ("ImportError", "needs libfoo")),
    ("exiting", ("SystemExit",)),
    ("ghost", ("ModuleNotFoundError", "gbuf_escape_pack_not_there")),
])
def test_a_pack_that_cannot_be_imported_is_listed_broken(listing: list[dict[str, Any]], name: str,
                                                         phrases: tuple[str, ...]) -> None:
    (entry,) = _entries(listing, name)
    assert entry["origin"].startswith(f"pack {name} (gbuf-escape-pack-")
    assert entry["error"].startswith("cannot load entry point")
    for phrase in phrases:
        assert phrase in entry["error"]


def test_the_text_listing_and_the_commands_use_the_same_decisions(
        results: dict[str, tuple[int, str, str]]) -> None:
    code, table, err = results["table"]
    assert code == 0, err
    rows = {line.split()[0]: line for line in table.splitlines()[2:]}
    assert "pack good (gbuf-escape-pack-good 1.2.0)" in rows["vendor-good"]
    assert "BROKEN" in rows["bad"] and "BROKEN" in rows["broken"]

    code, shown, err = results["show-builtin"]
    assert code == 0, err
    assert f"file: {ROOT / 'engine_profiles' / 'unreal-gbuffer.toml'}" in shown
    assert "MUST NOT WIN" not in shown

    code, _, err = results["show-twin"]
    assert code == 3 and err.startswith("gbuf: error: profile 'vendor-twin'") and "is broken" in err

    # A pack profile is usable like a built-in one.
    code, _, err = results["decode"]
    assert code == 0, err
    assert (Path(results["out"][1]) / "frame0000.exr").is_file()
