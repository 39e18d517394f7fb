"""Progress bars: percentage and ETA on a terminal, not a byte when stderr is not one or under -q."""

from __future__ import annotations

import io
import logging
from pathlib import Path

import pytest
from click.testing import CliRunner
from rich.console import Console

from gbuftools.cli import cli
from gbuftools.cli._progress import frame_bar

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"


class Clock:
    """A clock that moves one second per frame, so the ETA is known exactly."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_nothing_is_written_when_stderr_is_not_a_terminal(caplog: pytest.LogCaptureFixture) -> None:
    stream = io.StringIO()
    with caplog.at_level(logging.INFO, logger="gbuftools"), frame_bar("scored", 3, stream=stream) as progress:
        for frame in ("a", "b", "c"):
            progress(frame)
    assert stream.getvalue() == ""
    assert [r.getMessage() for r in caplog.records] == ["scored frame a", "scored frame b", "scored frame c"]


@pytest.fixture(autouse=True)
def _colour_allowed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NO_COLOR", raising=False)


def test_a_terminal_gets_a_bar_with_percentage_and_eta() -> None:
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120, color_system=None)
    clock = Clock()
    with frame_bar("scored", 4, console=console, get_time=clock) as progress:
        for frame in ("f0", "f1", "f2", "f3"):
            clock.now += 1.0
            progress(frame)
    text = out.getvalue()
    assert "scored f1" in text and "2/4" in text and " 50%" in text
    # Two frames took two seconds: two more will take two more.
    assert "ETA 0:00:02" in text
    assert "4/4" in text and "100%" in text


def test_the_bar_is_sized_by_a_counting_function_only_on_a_terminal() -> None:
    calls: list[int] = []

    def count() -> int:
        calls.append(1)
        return 2

    with frame_bar("drew", count, stream=io.StringIO()) as progress:
        progress("x")
    assert calls == []
    out = io.StringIO()
    with frame_bar("drew", count, console=Console(file=out, force_terminal=True, width=100)) as progress:
        progress("x")
    assert calls == [1] and "1/2" in out.getvalue()


def test_quiet_silences_the_bar_on_a_terminal_too() -> None:
    out = io.StringIO()
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        with frame_bar("scored", 2, console=Console(file=out, force_terminal=True)) as progress:
            progress("a")
    finally:
        root.setLevel(level)
    assert out.getvalue() == ""


def test_no_color_silences_the_bar(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NO_COLOR", "1")
    out = io.StringIO()
    with frame_bar("scored", 2, console=Console(file=out, force_terminal=True)) as progress:
        progress("a")
    assert out.getvalue() == ""


def test_commands_under_a_pipe_print_no_bar() -> None:
    result = CliRunner().invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES)])
    assert result.exit_code == 0, result.stderr
    assert "ETA" not in result.stderr and "%" not in result.stderr and "\x1b" not in result.stderr
