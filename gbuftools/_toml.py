"""Strict reading of TOML tables: unknown keys, wrong types and bad values name their key path."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from gbuftools.channels import suggest

T = TypeVar("T")
_MISSING = object()


def _type_name(t: type | tuple[type, ...]) -> str:
    names = {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
             dict: "table"}
    if isinstance(t, tuple):
        return " or ".join(names.get(x, x.__name__) for x in t)
    return names.get(t, t.__name__)


def _found(value: Any) -> str:
    return f"{_type_name(type(value))} {value!r}" if not isinstance(value, dict) else "a table"


class Table:
    """A TOML table being validated: every key read is ticked off, the rest are errors.

    ``error`` is the exception class to raise (ProfileError, RulesError);
    messages read ``<file>: <key.path>: <problem>``.
    """

    def __init__(self, data: dict[str, Any], path: str, source: str,
                 error: Callable[[str], Exception]) -> None:
        self.data = data
        self.path = path
        self.source = source
        self.error = error
        self._seen: set[str] = set()

    def where(self, key: str | int | None = None) -> str:
        if key is None:
            return self.path or "(top level)"
        if isinstance(key, int):
            return f"{self.path}[{key}]"
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str | int | None, problem: str) -> Exception:
        return self.error(f"{self.source}: {self.where(key)}: {problem}")

    def get(self, key: str, types: type | tuple[type, ...], default: Any = _MISSING) -> Any:
        self._seen.add(key)
        if key not in self.data:
            if default is _MISSING:
                raise self.fail(key, f"required key is missing (expected {_type_name(types)})")
            return default
        value = self.data[key]
        allowed = types if isinstance(types, tuple) else (types,)
        # TOML integers are acceptable where a number is asked; booleans never are.
        ok = isinstance(value, allowed) and not (isinstance(value, bool) and bool not in allowed)
        if not ok and float in allowed and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if not ok:
            raise self.fail(key, f"expected {_type_name(types)}, found {_found(value)}")
        return value

    def table(self, key: str, *, required: bool = True) -> Table | None:
        value = self.get(key, dict, _MISSING if required else None)
        if value is None:
            return None
        return Table(value, self.where(key), self.source, self.error)

    def tables(self, key: str, *, required: bool = False) -> list[Table]:
        """An array of tables (``[[key]]``)."""
        value = self.get(key, list, _MISSING if required else [])
        out = []
        for i, item in enumerate(value):
            if not isinstance(item, dict):
                raise self.fail(key, f"item {i}: expected a table, found {_found(item)}")
            out.append(Table(item, f"{self.where(key)}[{i}]", self.source, self.error))
        return out

    def sub(self, key: str) -> Table:
        """A table nested under ``key`` without marking ``key`` (for dict-of-tables walks)."""
        value = self.data[key]
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, found {_found(value)}")
        return Table(value, self.where(key), self.source, self.error)

    def choice(self, key: str, choices: tuple[str, ...], default: Any = _MISSING) -> str:
        value = self.get(key, str, default)
        if value not in choices:
            raise self.fail(key, f"expected one of {', '.join(choices)}, found {value!r}"
                            + suggest(str(value), choices))
        return str(value)

    def str_list(self, key: str, default: Any = _MISSING) -> tuple[str, ...]:
        value = self.get(key, list, default)
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise self.fail(key, f"item {i}: expected a string, found {_found(item)}")
        return tuple(value)

    def finish(self, known: tuple[str, ...] | None = None) -> None:
        """Reject every key that was not read. ``known`` lists extra legal keys."""
        legal = self._seen | set(known or ())
        for key in self.data:
            if key not in legal:
                raise self.fail(key, "unknown key" + suggest(key, legal)
                                + (f"; known keys here: {', '.join(sorted(legal))}" if legal else ""))


def read_toml(path: Path, error: Callable[[str], Exception], what: str) -> dict[str, Any]:
    """Read a TOML file, turning every I/O and syntax problem into ``error``."""
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise error(f"{path}: cannot read {what}: {err.strerror or err}") from err
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{path}: {what} is not UTF-8 text (byte {err.start}: "
                    f"{raw[err.start:err.start + 1]!r})") from err
    for number, line in enumerate(text.splitlines(), 1):
        # tomllib takes time quadratic in the parts of a dotted key (20 000 parts: 4 s), so
        # a key far longer than any real one is refused before parsing.
        if line.partition("=")[0].count(".") > _MAX_KEY_PARTS:
            raise error(f"{path}: line {number}: a dotted key of more than {_MAX_KEY_PARTS} parts; "
                        f"keys nest at most {MAX_DEPTH} levels")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: {what} is not valid TOML: {err}") from err
    except RecursionError as err:
        # tomllib parses nested arrays and inline tables recursively: a few thousand
        # brackets exhaust the interpreter's stack before any syntax error is seen.
        raise error(f"{path}: {what} nests arrays or tables too deeply to read "
                    f"(at most {MAX_DEPTH} levels are allowed)") from err
    too_deep = _too_deep(data)
    if too_deep is not None:
        raise error(f"{path}: {too_deep}: nested more than {MAX_DEPTH} levels deep; profiles and "
                    "rules need a few levels at most")
    return data


# No profile or rules key needs more than a handful of levels; the limit keeps every later
# recursive walk (digests, JSON, error messages) far from Python's stack limit.
MAX_DEPTH = 32
_MAX_KEY_PARTS = 256


def _too_deep(data: dict[str, Any]) -> str | None:
    """The key path of the first value nested deeper than MAX_DEPTH, or None (no recursion)."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        value, where, depth = stack.pop()
        if depth > MAX_DEPTH:
            return where or "(top level)"
        if isinstance(value, dict):
            stack.extend((v, f"{where}.{k}" if where else str(k), depth + 1) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))
    return None
