"""Reports how many bad-input cases and CLI runs the corpus made in this session."""

from __future__ import annotations

import pytest


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    from tests.bad_inputs.test_corpus import COUNTS

    if COUNTS["cases"]:
        terminalreporter.write_line(
            f"bad-input corpus: {COUNTS['cases']} case(s) built, {COUNTS['runs']} CLI run(s)")
