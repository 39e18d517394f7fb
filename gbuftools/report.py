"""Evaluation reports: per-frame and total scores, serialised to a stable, versioned JSON document."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gbuftools._version import __version__
from gbuftools.metrics import BOUNDARY_COLUMNS, BoundaryCounts, Confusion

FORMAT = "gbuftools-report"
FORMAT_VERSION = 1
STAGES = ("read", "decode", "classify", "score", "write")


@dataclass(frozen=True, slots=True)
class FrameResult:
    """One frame's scores: its confusion and, unless the caller skipped it, its boundary counts."""

    frame: str
    confusion: Confusion
    timing: dict[str, float] = field(default_factory=dict)
    boundary: BoundaryCounts | None = None


@dataclass(frozen=True, slots=True)
class Report:
    """The result of ``evaluate``: every frame's confusion, their sum, and provenance.

    ``scored`` lists the class indices that enter ``mean_iou`` and ``mean_boundary_f``
    (classes marked ``ignore_in_eval`` are left out). Boundary scores are present when every
    frame has boundary counts (reports written before they existed have none).
    """

    frames: tuple[FrameResult, ...]
    class_names: tuple[str, ...]
    class_ids: tuple[int, ...]
    scored: tuple[int, ...]
    profile: dict[str, Any]
    rules: dict[str, Any]
    inputs: dict[str, Any]
    failed: tuple[tuple[str, str], ...] = ()
    """Frames that could not be scored, as (frame id, error message); they add nothing to the scores."""

    @property
    def total(self) -> Confusion:
        acc = Confusion.zeros(self.class_names)
        for f in self.frames:
            acc = acc + f.confusion
        return acc

    @property
    def boundary(self) -> BoundaryCounts | None:
        """The sum of the frames' boundary counts; None when a frame has none (or there is no frame)."""
        if not self.frames or any(f.boundary is None for f in self.frames):
            return None
        acc = BoundaryCounts.zeros(self.class_names, self.frames[0].boundary.tolerance)  # type: ignore[union-attr]
        for f in self.frames:
            acc = acc + f.boundary  # type: ignore[operator]
        return acc

    def _summary(self, c: Confusion, b: BoundaryCounts | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {
            "pixel_accuracy": c.pixel_accuracy,
            "mean_iou": c.mean_iou(self.scored),
        }
        if b is not None:
            out["mean_boundary_f"] = b.mean_f(self.scored)
            out["boundary_tolerance"] = b.tolerance
        out.update({
            "pixels": c.total,
            "ignored_pixels": c.ignored,
            "classes": {self.class_names[k]: {"id": self.class_ids[k], **c.class_scores(k),
                                              **(b.class_scores(k) if b is not None else {})}
                        for k in range(1, len(self.class_names))},
        })
        return out

    def summary(self) -> dict[str, Any]:
        return self._summary(self.total, self.boundary)

    def timing(self) -> dict[str, float]:
        """Mean seconds per frame for each stage."""
        n = len(self.frames)
        return {s: (sum(f.timing.get(s, 0.0) for f in self.frames) / n if n else math.nan) for s in STAGES}

    def to_dict(self) -> dict[str, Any]:
        total, boundary = self.total, self.boundary
        doc = to_jsonable({
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "writer": {"name": "gbuftools", "version": __version__},
            "profile": self.profile,
            # from_dict reads `scored` back from here; without it a round trip would
            # score every class in mean_iou, ignore_in_eval ones included.
            "rules": {**self.rules, "scored": list(self.scored)},
            "inputs": self.inputs,
            "summary": self._summary(total, boundary),
            "confusion": {"rows": "truth", "columns": "prediction",
                          "labels": list(self.class_names), "counts": total.counts.tolist()},
            "frames": [{"frame": f.frame, **self._frame_summary(f.confusion, f.boundary if boundary else None),
                        "timing": f.timing} for f in self.frames],
            "timing": {"seconds_per_frame": self.timing(), "frames": len(self.frames),
                       # Stage time per frame summed: the throughput the paper quotes (0.067 s per
                       # frame), measured here in the same run as the scores.
                       "frames_per_second": (1.0 / sum(self.timing().values())) if self.frames else None},
            "failed_frames": [{"frame": f, "error": e} for f, e in self.failed],
        })
        if boundary is not None:
            # Added within format_version 1: readers that predate it ignore the key, and
            # from_dict reads documents without it as reports without boundary scores.
            doc["boundary"] = {"tolerance": boundary.tolerance, "distance": "euclidean", "neighbours": 4,
                               "columns": list(BOUNDARY_COLUMNS), "labels": list(self.class_names),
                               "counts": boundary.counts.tolist()}
        return doc

    def _frame_summary(self, c: Confusion, b: BoundaryCounts | None) -> dict[str, Any]:
        s = self._summary(c, b)
        s["confusion"] = c.counts.tolist()
        if b is not None:
            s["boundary_counts"] = b.counts.tolist()
        return s

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Report:
        """Rebuild a Report from ``to_dict`` output (every format_version so far: 1)."""
        if data.get("format") != FORMAT or data.get("format_version") not in (1,):
            raise ValueError(f"not a {FORMAT} document of a known version: "
                             f"{data.get('format')!r} {data.get('format_version')!r}")
        names = tuple(data["confusion"]["labels"])
        ids = (0, *(data["summary"]["classes"][n]["id"] for n in names[1:]))
        tolerance = data["boundary"]["tolerance"] if "boundary" in data else None
        frames = tuple(
            FrameResult(f["frame"], Confusion(np.array(f["confusion"], dtype=np.int64), names,
                                              int(f["ignored_pixels"])), dict(f.get("timing", {})),
                        None if tolerance is None else
                        BoundaryCounts(np.array(f["boundary_counts"], dtype=np.int64).reshape(len(names), 4),
                                       names, int(tolerance)))
            for f in data["frames"])
        return cls(frames, names, ids, tuple(data["rules"].get("scored", range(1, len(names)))),
                   data["profile"], data["rules"], data["inputs"],
                   tuple((f["frame"], f["error"]) for f in data.get("failed_frames", ())))


def to_jsonable(obj: Any) -> Any:
    """Non-finite floats become None: JSON has no NaN, and an undefined score is null, never 0."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return to_jsonable(float(obj))
    return obj
