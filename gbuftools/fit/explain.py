"""Why one pixel gets its label: its canonical values, every box's bounds passed or failed, the first match."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools.channels import split_component
from gbuftools.classify import classify
from gbuftools.errors import CaptureError
from gbuftools.fit.grids import find_frame, truth_of
from gbuftools.pipeline import open_capture, rules_channels
from gbuftools.profiles import Profile, load_profile
from gbuftools.rules import RuleSet


def explain_pixel(path: str | Path, *, profile: Profile | str, rules: RuleSet, frame: str, x: int, y: int,
                  gt_dir: str | Path | None = None, camera: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Explain the label of pixel (x, y) (column, row from the top left) of one frame.

    Returns a document with the pixel's values of every channel reference the
    rules read, its truth (when the rules or ``gt_dir`` give one), each class's
    boxes with each bound's pass/fail, the first matching class, and the label
    the classify kernel writes there (the two always agree).
    """
    prof = load_profile(profile) if isinstance(profile, str) else profile
    gt = Path(gt_dir) if gt_dir is not None else None
    cap = open_capture(path, prof, channels=rules_channels(rules, gt_dir=gt), camera=camera)
    index = find_frame(cap, frame)
    decoded = cap.read(cap.frames[index])
    h, w = decoded.size
    if not (0 <= x < w and 0 <= y < h):
        raise CaptureError(f"frame {frame}: pixel ({x}, {y}) is outside the {w}x{h} frame "
                           f"(x in 0..{w - 1}, y in 0..{h - 1})")
    values: dict[str, float] = {}
    for ref in rules.refs:
        channel, comp = split_component(ref)
        arr = decoded.channels[channel.name]
        values[ref] = float(arr[y, x] if comp is None else arr[y, x, comp])
    valid = bool(decoded.valid[y, x])
    names = ["unlabelled", *(c.name for c in rules.classes)]
    truth = truth_of(decoded, rules, gt)
    truth_doc: dict[str, Any] | None = None
    if truth is not None:
        t = int(truth[y, x])
        truth_doc = {"class": "ignored" if t < 0 else names[t]}
        if gt is None and rules.ground_truth is not None:
            truth_doc[rules.ground_truth.channel] = int(decoded.channels[rules.ground_truth.channel][y, x])
    classes = []
    first = None
    for c in rules.classes:
        boxes = []
        for b, box in enumerate(c.boxes):
            bounds = []
            for ref, lo, hi in box.bounds:
                v = np.float32(values[ref])
                bounds.append({"channel": ref, "lo": lo, "hi": hi, "value": values[ref],
                               "passed": bool(np.float32(lo) <= v <= np.float32(hi))})
            matched = valid and all(bd["passed"] for bd in bounds)
            boxes.append({"box": b + 1, "bounds": bounds, "matched": matched})
            if matched and first is None:
                first = c.name
        classes.append({"name": c.name, "id": c.id, "boxes": boxes,
                        "matched": any(bx["matched"] for bx in boxes)})
    labels, _ = classify(decoded, dataclasses.replace(rules, on_overlap="first"))
    label = int(labels.labels[y, x])
    by_id = {c.id: c.name for c in rules.classes}
    return {
        "frame": frame, "pixel": {"x": x, "y": y}, "size": {"width": w, "height": h}, "valid": valid,
        "values": values, "truth": truth_doc, "classes": classes,
        "first_match": first if first is not None else ("unlabelled (not a valid pixel)" if not valid
                                                        else "unlabelled"),
        "label": {"id": label, "class": by_id.get(label, "unlabelled")},
    }
