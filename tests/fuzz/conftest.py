"""Hypothesis settings of the fuzz tests: a bounded run by default, a long one on request.

The default ("gbuftools-fuzz") keeps the whole folder within a minute for CI. The long run
is one command::

    GBUF_FUZZ=long python -m pytest tests/fuzz -q --hypothesis-show-statistics

which uses "gbuftools-fuzz-long" (50x the examples). ``GBUF_FUZZ_EXAMPLES=N`` sets the
count of every fuzz test directly. The profiles are applied per test (``FUZZ``), so loading
this folder does not change the settings of the rest of the suite.
"""

from __future__ import annotations

import os
from datetime import timedelta

import pytest
from hypothesis import HealthCheck, settings

# A slow example is a hang in the making: each must finish within this (numba's first
# compile included, which is why it is generous).
_DEADLINE = timedelta(seconds=20)
_CHECKS = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]

settings.register_profile("gbuftools-fuzz", max_examples=60, deadline=_DEADLINE,
                          suppress_health_check=_CHECKS, derandomize=False, print_blob=True)
settings.register_profile("gbuftools-fuzz-long", max_examples=3000, deadline=_DEADLINE,
                          suppress_health_check=_CHECKS, print_blob=True)


def fuzz_settings(scale: float = 1.0) -> settings:
    """The settings of one fuzz test; ``scale`` weighs its example count (cheap targets run more)."""
    base = settings.get_profile("gbuftools-fuzz-long" if os.environ.get("GBUF_FUZZ") == "long"
                                else "gbuftools-fuzz")
    fixed = os.environ.get("GBUF_FUZZ_EXAMPLES", "")
    count = int(fixed) if fixed.isdigit() else max(1, int(base.max_examples * scale))
    return settings(base, max_examples=count)


_EXAMPLES = {"count": 0}


def count_example() -> None:
    """Tick one fuzz example (hypothesis' own statistics are per test; this is the total)."""
    _EXAMPLES["count"] += 1


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if _EXAMPLES["count"]:
        terminalreporter.write_line(f"fuzz: {_EXAMPLES['count']} example(s) run")
