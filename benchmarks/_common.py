"""What every benchmark script shares: the source tree on sys.path, median timing, the test oracles."""

from __future__ import annotations

import importlib.util
import pathlib
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from types import ModuleType

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def median_seconds(fn: Callable[[], object], reps: int) -> float:
    """Median wall time of ``reps`` calls: robust to the odd slow run on a shared machine."""
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def median_ms(fn: Callable[[], object], reps: int) -> float:
    return 1000 * median_seconds(fn, reps)


def side_by_side_ms(fns: Sequence[Callable[[], object]], reps: int) -> list[float]:
    """Median wall time in ms of each function over ``reps`` rounds that time each once in turn,
    rather than one function's calls after the other's: a shared machine's slow spells then fall
    on both sides of a ratio alike. Each timed call follows an untimed one of the same function,
    so that it finds the cache as that function's back-to-back calls leave it, not as the other
    function did (a decode's output evicts the codes a read-only pass would find cached)."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(reps):
        for fn, out in zip(fns, times, strict=True):
            fn()
            start = time.perf_counter()
            fn()
            out.append(time.perf_counter() - start)
    return [1000 * statistics.median(t) for t in times]


def reference() -> ModuleType:
    """tests/reference.py (the numpy oracles), loaded by path: benchmarks are not a package."""
    spec = importlib.util.spec_from_file_location("gbuf_tests_reference", ROOT / "tests" / "reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
