"""A tiny TOML writer for tests: top-level keys as lines, every table inline (TOML allows that at any depth)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _key(k: str) -> str:
    # fullmatch: "$" would also match before a trailing newline, leaving "0\n" bare.
    return k if _BARE.fullmatch(k) else _string(k)


def _string(text: str) -> str:
    # JSON strings are TOML basic strings, except that TOML wants DEL escaped too.
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def dumps(doc: dict[str, Any]) -> str:
    """A TOML document of ``doc``: top-level keys as lines, everything below as inline values."""
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in doc.items())


def write_toml(path: Path, doc: dict[str, Any]) -> Path:
    path.write_text(dumps(doc), encoding="utf-8")
    return path
