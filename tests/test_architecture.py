"""Project rules that review alone would miss: layering, module docstrings, numba flags, no prints."""

from __future__ import annotations

import ast
import logging
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "gbuftools"
MODULES = sorted(PACKAGE.rglob("*.py"))


def test_import_contracts_hold(monkeypatch: pytest.MonkeyPatch) -> None:
    from importlinter.cli import lint_imports

    monkeypatch.chdir(ROOT)
    monkeypatch.syspath_prepend(str(ROOT))
    # The contracts live in pyproject.toml ([tool.importlinter]): layers as in DESIGN.md,
    # click only in cli, OpenEXR/OpenImageIO only in io, numba only in kernels.
    # lint_imports disables the loggers of the package it analyses; later tests read
    # gbuftools' log lines, so put them back.
    loggers = {name: logging.getLogger(name).disabled for name in ("gbuftools", *logging.root.manager.loggerDict)}
    try:
        assert lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True) == 0
    finally:
        for name, disabled in loggers.items():
            logging.getLogger(name).disabled = disabled


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_module_opens_with_a_one_line_responsibility(path: Path) -> None:
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc, f"{path} has no module docstring"
    assert doc.splitlines()[0].endswith("."), f"{path}: first docstring line should be one sentence"


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and ((isinstance(n.func, ast.Name) and n.func.id == name)
                 or (isinstance(n.func, ast.Attribute) and n.func.attr == name))]


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_print_and_no_hard_coded_numba_flags(path: Path) -> None:
    tree = ast.parse(path.read_text())
    assert not _calls(tree, "print"), f"{path}: the library never prints; cli/_render.py writes output"
    for call in _calls(tree, "njit") + _calls(tree, "jit"):
        flags = {k.arg for k in call.keywords if k.arg is not None}
        assert not flags, f"{path}: numba flags {flags} belong in gbuftools/kernels/_config.py"


def test_ruff_is_clean() -> None:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "gbuftools", "tests", "tools", "benchmarks"],
                          cwd=ROOT, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
