"""Rules TOML text for fitted boxes: a readable file with a comment header, loadable by ``load_rules``."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gbuftools.errors import OutputError, OutputExistsError
from gbuftools.io import write_bytes_atomic
from gbuftools.rules import FORMAT

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _key(name: str) -> str:
    # fullmatch: "$" also matches before a final newline, which would leave "plant\n" bare.
    return name if _BARE_KEY.fullmatch(name) else _string(name)


def _number(v: float | int) -> str:
    if isinstance(v, int):
        return str(v)
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(float(v))


def _string(s: str) -> str:
    # A JSON string is a TOML basic string, except that TOML also wants DEL escaped and has no
    # surrogate-pair escapes (hence the characters themselves, not ensure_ascii).
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def rules_text(*, rules_id: str, description: str, classes: Sequence[dict[str, Any]],
               ground_truth: dict[str, Any] | None, header: Sequence[str] = ()) -> str:
    """The TOML of a rules file.

    ``classes`` items hold ``name``, ``id``, ``color`` and ``boxes`` (each a sequence
    of ``(ref, lo, hi)``); ``ground_truth`` is ``{"channel": ..., "classes": {name:
    [values]}}`` or None (label images). ``header`` lines become ``#`` comments.
    """
    out = [f"# {line}".rstrip() for line in header]
    if out:
        out.append("")
    out += [f"format = {_string(FORMAT)}", "format_version = 1", f"id = {_string(rules_id)}",
            f"description = {_string(description)}"]
    for c in classes:
        out += ["", "[[classes]]", f"name = {_string(c['name'])}", f"id = {c['id']}",
                f"color = [{', '.join(str(v) for v in c['color'])}]"]
        if not c["boxes"]:
            out.append("boxes = []")
            continue
        out.append("boxes = [")
        for box in c["boxes"]:
            items = ", ".join(f"{_key(ref)} = [{_number(lo)}, {_number(hi)}]" for ref, lo, hi in box)
            out.append(f"  {{ {items} }},")
        out.append("]")
    if ground_truth is not None:
        out += ["", "[ground_truth]", f"channel = {_string(ground_truth['channel'])}", "[ground_truth.classes]"]
        for name, values in ground_truth["classes"].items():
            out.append(f"{_key(name)} = [{', '.join(str(v) for v in values)}]")
    return "\n".join(out) + "\n"


def write_rules(path: Path, text: str, *, overwrite: bool = False) -> None:
    """Write a rules file atomically, refusing to replace an existing one unless asked."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path}: exists already; pass --overwrite to replace it")
    if not path.parent.is_dir():
        raise OutputError(f"{path}: the folder {path.parent} does not exist")
    try:
        write_bytes_atomic(path, text.encode())
    except OSError as err:
        raise OutputError(f"{path}: cannot write the rules file: {err.strerror or err}") from err
