"""Outputs are deterministic: the same inputs and options give byte-identical files.

Every writer runs twice on one capture: once in this process and once in a
fresh interpreter with another ``PYTHONHASHSEED`` (so set or dict order that
hangs on string hashing would show), each into its own output folder. Decode
EXRs, segment PNGs, every export format, and the evaluate report's HTML and
JUnit files must be equal byte for byte; the report JSON may differ only in the
documented timing fields (README "Outputs are deterministic"), which the test
lists. ``tests/cli/test_jobs.py`` covers ``--jobs 1`` against ``--jobs 2``.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import pytest

from gbuftools.export import FORMAT_NAMES
from tests.hardening.helpers import RULES, copy_capture, run, run_in_fresh_python, tree_bytes

pytestmark = pytest.mark.slow

# The only fields of the JSON run records (the evaluate report, the resume manifests
# ``gbuf-manifest.json``) allowed to differ between two runs: seconds the run measured.
# A leaf differs legitimately when one of the keys on its path is one of these.
TIMING_KEYS = frozenset({"timing", "seconds", "seconds_per_frame", "frames_per_second"})
RUN_RECORDS = re.compile(r"(^|/|\.)gbuf-manifest\.json$|^report\.json$")

def _commands(cap: Path, out: Path) -> list[list[str]]:
    common = ["--profile", "unreal-gbuffer"]
    rules = ["--rules", str(RULES)]
    return [
        ["decode", str(cap), *common, "--output", str(out / "decode")],
        ["segment", str(cap), *common, *rules, "--output", str(out / "segment")],
        ["export", str(cap), *common, *rules, "--format", ",".join(FORMAT_NAMES), "--output", str(out / "export")],
        ["evaluate", str(cap), *common, *rules, "--output", str(out / "report.json"), "--html",
         str(out / "report.html"), "--worst", "1", "--junit", str(out / "report.xml"),
         "--fail-under", "mean_iou=0.5", "--fail-under", "class:crate.iou=0.5"],
    ]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("determinism")
    cap = copy_capture(root / "cap")
    first, second = root / "first", root / "second-run"
    for args in _commands(cap, first):
        code, _, err = run(*args)
        assert code == 0, (args[0], err)
    # Another string-hash seed than this process's (random unless PYTHONHASHSEED fixes it).
    seed = "2" if os.environ.get("PYTHONHASHSEED") == "1" else "1"
    for args, (code, _, err) in zip(_commands(cap, second),
                                    run_in_fresh_python(*_commands(cap, second), env={"PYTHONHASHSEED": seed}),
                                    strict=True):
        assert code == 0, (args[0], err)
    return first, second


def _is_timing(path: str) -> bool:
    return any(re.sub(r"\[\d+\]", "", key) in TIMING_KEYS for key in path.split("."))


def _leaves(node: Any, path: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        return {k: v for key, value in node.items()
                for k, v in _leaves(value, f"{path}.{key}" if path else key).items()}
    if isinstance(node, list):
        return {k: v for i, value in enumerate(node) for k, v in _leaves(value, f"{path}[{i}]").items()}
    return {path: node}


def _timing_differences(first: bytes, second: bytes) -> list[str]:
    """The leaves two JSON run records differ in; fails on any difference outside timing."""
    a, b = _leaves(json.loads(first)), _leaves(json.loads(second))
    # Same keys in the same order, so the documents differ at most in timing values.
    assert list(a) == list(b)
    differ = [k for k in a if a[k] != b[k]]
    assert all(_is_timing(k) for k in differ), [k for k in differ if not _is_timing(k)]
    return differ


@pytest.mark.parametrize("folder", ["decode", "segment", "export"])
def test_written_files_are_byte_identical(runs: tuple[Path, Path], folder: str) -> None:
    first, second = (tree_bytes(r / folder) for r in runs)
    assert sorted(first) == sorted(second) and first
    records = [n for n in first if RUN_RECORDS.search(n)]
    for name in records:
        _timing_differences(first[name], second[name])
    differ = [n for n in first if n not in records and first[n] != second[n]]
    assert not differ, f"{folder}: these files differ between two identical runs: {differ}"


def test_the_export_wrote_every_format(runs: tuple[Path, Path]) -> None:
    # So the comparison above covers each writer, not just the ones that happened to run.
    names = set(tree_bytes(runs[0] / "export"))
    for expected in ("ids/frame0000.png", "voc/SegmentationClass/frame0000.png",
                     "cityscapes/frame0000_gtFine_instanceIds.png", "coco/instances.json",
                     "coco/panoptic/frame0000.png", "coco/panoptic.json", "labels/frame0000.txt", "data.yaml",
                     "images/frame0012.png", "classes.json", "export.json"):
        assert expected in names, expected


@pytest.mark.parametrize("name", ["report.html", "report.xml"])
def test_html_and_junit_reports_are_byte_identical(runs: tuple[Path, Path], name: str) -> None:
    first, second = ((r / name).read_bytes() for r in runs)
    assert first == second


@pytest.mark.parametrize("name", ["report.json", "report.gbuf-manifest.json"])
def test_report_records_differ_only_in_timing_fields(runs: tuple[Path, Path], name: str) -> None:
    if name != "report.json" and not (runs[0] / name).exists():
        pytest.skip(f"{name} is not written by this version")
    differ = _timing_differences(*((r / name).read_bytes() for r in runs))
    # Two runs of real work never take identical times, so this shows the fields exist and are timing.
    assert differ, f"{name}: no timing field differs; update TIMING_KEYS and the README"
