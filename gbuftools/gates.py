"""Regression gates over evaluation reports: thresholds, baseline comparisons and JUnit XML for CI servers."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from gbuftools.errors import GateError
from gbuftools.io.remote import get_bytes, put_bytes
from gbuftools.metrics import BoundaryCounts, Confusion
from gbuftools.report import Report, to_jsonable

SUMMARY_METRICS = ("pixel_accuracy", "mean_iou", "mean_boundary_f")
CLASS_METRICS = ("iou", "dice", "precision", "recall", "boundary_f")
BOUNDARY_METRICS = ("mean_boundary_f", "boundary_f")
_CLASS_REF = re.compile(r"^class:(?P<cls>.+)\.(?P<metric>[a-z_]+)\Z")


@dataclass(frozen=True, slots=True)
class Metric:
    """A score a gate reads: a summary metric (``mean_iou``) or a class's (``class:foliage.iou``)."""

    name: str
    cls: str | None = None

    def __str__(self) -> str:
        return self.name if self.cls is None else f"class:{self.cls}.{self.name}"

    def value(self, report: Report, confusion: Confusion | None = None,
              boundary: BoundaryCounts | None = None) -> float:
        """The metric on ``confusion`` / ``boundary`` (the report's totals by default); NaN when undefined."""
        if self.cls is not None and self.cls not in report.class_names[1:]:
            raise GateError(f"gate {self}: no class {self.cls!r} in the report (classes: "
                            f"{', '.join(report.class_names[1:])})")
        if self.name in BOUNDARY_METRICS:
            b = report.boundary if boundary is None else boundary
            if b is None:
                raise GateError(f"gate {self}: the report has no boundary scores (written by a gbuftools "
                                "older than boundary F); evaluate the capture again")
            return b.mean_f(report.scored) if self.cls is None else b.f(report.class_names.index(self.cls))
        c = report.total if confusion is None else confusion
        if self.cls is None:
            return c.pixel_accuracy if self.name == "pixel_accuracy" else c.mean_iou(report.scored)
        return float(getattr(c, self.name)(report.class_names.index(self.cls)))


def parse_metric(text: str) -> Metric:
    """``mean_iou``, ``pixel_accuracy``, ``mean_boundary_f`` or
    ``class:NAME.(iou|dice|precision|recall|boundary_f)``."""
    text = text.strip()
    if text in SUMMARY_METRICS:
        return Metric(text)
    m = _CLASS_REF.match(text)
    if m and m["metric"] in CLASS_METRICS:
        return Metric(m["metric"], m["cls"])
    raise GateError(f"unknown metric {text!r}: expected one of {', '.join(SUMMARY_METRICS)} or "
                    f"class:NAME.METRIC with METRIC one of {', '.join(CLASS_METRICS)}")


def parse_gate(text: str, flag: str) -> tuple[Metric, float]:
    """``METRIC=VALUE`` with VALUE a number in [0, 1]."""
    key, eq, value = text.partition("=")
    if not eq:
        raise GateError(f"{flag} {text!r}: expected METRIC=VALUE, e.g. mean_iou=0.8")
    metric = parse_metric(key)
    try:
        number = float(value)
    except ValueError:
        raise GateError(f"{flag} {text!r}: {value.strip()!r} is not a number") from None
    if not 0.0 <= number <= 1.0:
        raise GateError(f"{flag} {text!r}: expected a value in [0, 1], found {number}")
    return metric, number


@dataclass(frozen=True, slots=True)
class GateResult:
    """One gate and its outcome. An undefined score (NaN: a class absent from truth and
    prediction) fails its gate: it is no evidence that the threshold holds."""

    kind: str
    metric: str
    threshold: float
    value: float
    baseline: float | None
    passed: bool

    @property
    def message(self) -> str:
        shown = "undefined" if math.isnan(self.value) else f"{self.value:.4f}"
        if self.kind == "fail-under":
            return f"{self.metric} = {shown}, needs >= {self.threshold:.4f}"
        base = "undefined" if self.baseline is None or math.isnan(self.baseline) else f"{self.baseline:.4f}"
        drop = (self.baseline - self.value) if self.baseline is not None else math.nan
        shown_drop = "undefined" if math.isnan(drop) else f"{drop:+.4f}"
        return (f"{self.metric}: baseline {base}, candidate {shown} (drop {shown_drop}), "
                f"allowed drop {self.threshold:.4f}")

    def to_dict(self) -> dict[str, Any]:
        return to_jsonable({"kind": self.kind, "metric": self.metric, "threshold": self.threshold,
                            "value": self.value, "baseline": self.baseline, "passed": self.passed,
                            "message": self.message})


def fail_under(report: Report, gates: list[tuple[Metric, float]]) -> list[GateResult]:
    """Each gate passes when its metric is at least the threshold."""
    out = []
    for metric, threshold in gates:
        v = metric.value(report)
        out.append(GateResult("fail-under", str(metric), threshold, v, None, not math.isnan(v) and v >= threshold))
    return out


@dataclass(frozen=True, slots=True)
class Comparison:
    """A candidate report against a baseline: gates, and what got worse per class and per frame."""

    gates: list[GateResult]
    classes: dict[str, dict[str, dict[str, float | None]]]
    frames: list[dict[str, Any]]
    only_in_baseline: list[str] = field(default_factory=list)
    only_in_candidate: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)

    def to_dict(self) -> dict[str, Any]:
        return to_jsonable({"format": "gbuftools-comparison", "format_version": 1, "passed": self.passed,
                            "gates": [g.to_dict() for g in self.gates], "classes": self.classes,
                            "frames": self.frames, "only_in_baseline": self.only_in_baseline,
                            "only_in_candidate": self.only_in_candidate})


def compare(baseline: Report, candidate: Report, max_drop: list[tuple[Metric, float]]) -> Comparison:
    """Gate the candidate on how far each metric fell below the baseline.

    Per class, every class metric of both reports (boundary F only when both have it);
    per frame (those in both), pixel accuracy, mean IoU (and mean boundary F when both
    have it) with the drop, worst first. A class the candidate lacks is an error: the two
    reports scored different rules.
    """
    missing = [n for n in baseline.class_names[1:] if n not in candidate.class_names]
    if missing:
        raise GateError(f"the candidate report has no class {', '.join(map(repr, missing))} of the baseline; "
                        "compare reports made with the same rules")
    gates = []
    for metric, allowed in max_drop:
        base, cand = metric.value(baseline), metric.value(candidate)
        ok = not math.isnan(cand) and (math.isnan(base) or base - cand <= allowed + 1e-12)
        gates.append(GateResult("max-drop", str(metric), allowed, cand, base, ok))
    both = baseline.boundary is not None and candidate.boundary is not None
    class_metrics = [m for m in CLASS_METRICS if both or m not in BOUNDARY_METRICS]
    classes: dict[str, dict[str, dict[str, float | None]]] = {}
    for name in baseline.class_names[1:]:
        classes[name] = {}
        for m in class_metrics:
            b, c = Metric(m, name).value(baseline), Metric(m, name).value(candidate)
            classes[name][m] = {"baseline": b, "candidate": c, "drop": b - c}
    base_frames = {f.frame: f for f in baseline.frames}
    cand_frames = {f.frame: f for f in candidate.frames}
    frames = []
    for frame, result in cand_frames.items():
        if frame not in base_frames:
            continue
        row: dict[str, Any] = {"frame": frame}
        for m in SUMMARY_METRICS:
            if m in BOUNDARY_METRICS and not both:
                continue
            base = base_frames[frame]
            b = Metric(m).value(baseline, base.confusion, base.boundary)
            c = Metric(m).value(candidate, result.confusion, result.boundary)
            row[m] = {"baseline": b, "candidate": c, "drop": b - c}
        frames.append(row)
    frames.sort(key=lambda r: -(r["pixel_accuracy"]["drop"] if not math.isnan(r["pixel_accuracy"]["drop"]) else 0))
    return Comparison(gates, classes, frames,
                      sorted(set(base_frames) - set(cand_frames)), sorted(set(cand_frames) - set(base_frames)))


def write_junit(path: str | Path, suite: str, gates: list[GateResult], failed_frames: dict[str, str] | None = None,
                *, overwrite: bool = False) -> None:
    """A JUnit XML file (a path, or an fsspec URL where it is uploaded whole): one test case per
    gate and per failed frame, as CI servers show them."""
    failed_frames = failed_frames or {}
    failures = sum(not g.passed for g in gates) + len(failed_frames)
    root = ET.Element("testsuites", name="gbuftools", tests=str(len(gates) + len(failed_frames)),
                      failures=str(failures))
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(gates) + len(failed_frames)),
                       failures=str(failures), errors="0", skipped="0")
    for g in gates:
        case = ET.SubElement(ts, "testcase", classname=f"gbuftools.{g.kind}", name=g.metric)
        if not g.passed:
            ET.SubElement(case, "failure", message=g.message, type="GateFailed").text = g.message
        else:
            ET.SubElement(case, "system-out").text = g.message
    for frame, error in failed_frames.items():
        case = ET.SubElement(ts, "testcase", classname="gbuftools.frame", name=frame)
        ET.SubElement(case, "failure", message=error, type="FrameFailed").text = error
    ET.indent(root)
    put_bytes(path, ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n", what="JUnit report",
              overwrite=overwrite)


def load_report(path: str | Path) -> Report:
    """A report written by ``gbuf evaluate --output`` (a path or an fsspec URL), with errors that
    name the file."""
    import json

    try:
        data = json.loads(get_bytes(path))
    except OSError as err:
        raise GateError(f"{path}: cannot read the report: {err.strerror or err}") from err
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise GateError(f"{path}: not a JSON report ({err})") from err
    try:
        return Report.from_dict(data)
    except (ValueError, KeyError, TypeError, AttributeError, IndexError) as err:
        raise GateError(f"{path}: not a gbuftools report (from `gbuf evaluate --output`): {err}") from err


__all__ = ["Comparison", "GateResult", "Metric", "compare", "fail_under", "load_report", "parse_gate",
           "parse_metric", "write_junit"]
