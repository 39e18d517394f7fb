"""The README opens with the two commands CI runs, and its library example runs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    return [b.strip() for b in re.findall(r"```sh\n(.*?)```", text, flags=re.S)][:2]


def test_ci_runs_exactly_the_readme_commands() -> None:
    install, tests = _readme_commands()
    assert "pip install" in install and "gbuf evaluate sample_dumps/" in install
    assert "pytest" in tests
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert install in ci
    assert tests in ci


def test_readme_library_examples_run(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    text = (ROOT / "README.md").read_text()
    section = text.split("## As a library", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 2
    monkeypatch.chdir(ROOT)
    namespace: dict[str, object] = {}
    for block in blocks:
        exec(compile(block, "README.md", "exec"), namespace)
    accuracy, mean_iou = (float(x) for x in capsys.readouterr().out.split())
    assert 0.95 < accuracy <= 1 and 0.5 < mean_iou <= 1
    assert namespace["labels"].labels.dtype.name == "uint16"  # type: ignore[attr-defined]


def test_cross_engine_table_is_what_the_tool_measures() -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("cross_engine_table", ROOT / "tools" / "cross_engine_table.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    measured = module.table()
    assert measured in (ROOT / "README.md").read_text()
    # Every built-in profile has a row.
    for toml in (ROOT / "engine_profiles").glob("*.toml"):
        assert f"| `{toml.stem}` |" in measured


def test_every_exit_code_is_in_the_readme_table() -> None:
    from gbuftools.cli import ExitCode

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    table = text[text.index("### Exit codes"):]
    rows = {int(m) for m in re.findall(r"^\| (\d+) \|", table[:table.index("\n\n", table.index("| code"))], re.M)}
    assert rows == {int(c) for c in ExitCode}
