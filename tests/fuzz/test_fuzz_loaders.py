"""Profile and rules loaders over arbitrary documents: a result or a GbufError, never a crash.

Documents are made three ways: the shipped files with one value swapped for a value of
another type or an unknown key added (keys taken from the schema itself, so every branch of
the loaders is reached), the same files with their text cut, spliced or corrupted, and
arbitrary bytes (non-UTF-8, NUL, deep nesting). Loading each must give a Profile/RuleSet or
raise a ``ProfileError``/``RulesError`` whose message names the file; nothing else.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gbuftools.errors import GbufError, ProfileError, RulesError
from gbuftools.profiles import load_profile
from gbuftools.rules import load_rules
from tests.fuzz.conftest import count_example, fuzz_settings
from tests.toml_text import dumps

ROOT = Path(__file__).resolve().parents[2]
PROFILES = sorted((ROOT / "engine_profiles").glob("*.toml"))
RULES = sorted((ROOT / "examples" / "rules").glob("*.toml"))
def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path of a parsed document (dict keys and list indices)."""
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _paths(v, (*prefix, i))
    return out


def _keys(value: Any) -> set[str]:
    return {p[-1] for p in _paths(value) if isinstance(p[-1], str)}


_TEXT = st.text(st.characters(exclude_categories=("Cs",)), max_size=12)
_SCALARS = st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(), _TEXT,
                     st.sampled_from([0, 1, -1, 2**31, 0.5, "", "{frame}", "../x", "/etc/passwd",
                                      "unorm8", "float32", "GBufferB.R", "quantize"]))


def _values(keys: list[str]) -> st.SearchStrategy[Any]:
    return st.recursive(_SCALARS, lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from(keys) | _TEXT, inner, max_size=4)), max_leaves=12)


@st.composite
def _mutated(draw: st.DrawFn, docs: list[dict[str, Any]]) -> dict[str, Any]:
    doc = json.loads(json.dumps(draw(st.sampled_from(docs))))  # a deep copy
    keys = sorted(set().union(*(_keys(d) for d in docs)))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent: Any = doc
        for step in path[:-1]:
            parent = parent[step]
        action = draw(st.sampled_from(["replace", "delete", "add"]))
        if action == "replace":
            parent[path[-1]] = draw(_values(keys))
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.sampled_from(keys) | _TEXT)] = draw(_values(keys))
        else:
            parent.append(draw(_values(keys)))
    return doc


def _load(loader: Callable[[Path], Any], path: Path, error: type[GbufError]) -> None:
    """Load ``path``; anything but success or ``error`` naming the file fails the example."""
    raised: GbufError | None = None
    try:
        loader(path)
    except GbufError as err:
        raised = err
    if raised is None:
        return
    assert isinstance(raised, error), (type(raised), raised)
    # A profile that extends a shipped one may report a problem in that one, by its id.
    assert str(path) in str(raised) or "profile" in str(raised), f"message names no file: {raised}"


_PROFILE_DOCS = [tomllib.loads(p.read_text(encoding="utf-8")) for p in PROFILES]
_RULES_DOCS = [tomllib.loads(p.read_text(encoding="utf-8")) for p in RULES]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One folder for every example of the module (hypothesis reruns a test many times)."""
    return tmp_path_factory.mktemp("fuzz-loaders")


def _write(tmp: Path, name: str, data: bytes) -> Path:
    path = tmp / name
    path.write_bytes(data)
    return path


@fuzz_settings(2)
@given(doc=_mutated(_PROFILE_DOCS))
def test_profiles_with_values_of_the_wrong_type(scratch: Path, doc: dict[str, Any]) -> None:
    count_example()
    path = _write(scratch, "fuzzed.toml", dumps(doc).encode("utf-8"))
    tomllib.loads(path.read_text(encoding="utf-8"))  # the writer itself must be right
    _load(load_profile, path, ProfileError)


@fuzz_settings(2)
@given(doc=_mutated(_RULES_DOCS))
def test_rules_with_values_of_the_wrong_type(scratch: Path, doc: dict[str, Any]) -> None:
    count_example()
    path = _write(scratch, "fuzzed.toml", dumps(doc).encode("utf-8"))
    tomllib.loads(path.read_text(encoding="utf-8"))
    _load(load_rules, path, RulesError)


@st.composite
def _damaged_text(draw: st.DrawFn, files: list[Path]) -> bytes:
    data = bytearray(draw(st.sampled_from(files)).read_bytes())
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(data)))
        action = draw(st.sampled_from(["cut", "insert", "flip", "truncate", "nest"]))
        if action == "cut":
            del data[at:at + draw(st.integers(1, 40))]
        elif action == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=8) | st.sampled_from(
                [b"[", b"{", b"]", b"}", b"=", b"\"", b"\n", b"\x00", b"\xff", b"'''", b"[[", b"."]))
        elif action == "flip" and at < len(data):
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif action == "truncate":
            del data[at:]
        else:
            depth = draw(st.integers(1, 3000))
            data[at:at] = b"x = " + b"[" * depth + b"]" * depth + b"\n"
    return bytes(data)


@fuzz_settings(2)
@given(data=_damaged_text(PROFILES))
def test_profile_text_damaged(scratch: Path, data: bytes) -> None:
    count_example()
    _load(load_profile, _write(scratch, "damaged.toml", data), ProfileError)


@fuzz_settings(2)
@given(data=_damaged_text(RULES))
def test_rules_text_damaged(scratch: Path, data: bytes) -> None:
    count_example()
    _load(load_rules, _write(scratch, "damaged.toml", data), RulesError)


@fuzz_settings(2)
@given(data=st.binary(max_size=300) | st.text(max_size=200).map(lambda t: t.encode("utf-8", "surrogatepass")))
def test_arbitrary_bytes(scratch: Path, data: bytes) -> None:
    count_example()
    _load(load_profile, _write(scratch, "bytes.toml", data), ProfileError)
    _load(load_rules, _write(scratch, "bytes-rules.toml", data), RulesError)


def test_deep_nesting_of_every_kind(tmp_path: Path) -> None:
    # Each level of a few shapes, up to far past Python's recursion limit.
    for depth in (31, 32, 33, 100, 999, 1000, 5000, 20_000):
        for text in ("x = " + "[" * depth + "]" * depth,
                     "x = " + "{ a = " * depth + "1" + " }" * depth,
                     ".".join(["a"] * depth) + " = 1",
                     "[" + ".".join(["t"] * depth) + "]\n"):
            _load(load_profile, _write(tmp_path, "deep.toml", text.encode()), ProfileError)
            _load(load_rules, _write(tmp_path, "deep-rules.toml", text.encode()), RulesError)
