"""Drift check: the share of each class's pixels near a bound of its boxes or outside them all."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools.channels import split_component
from gbuftools.classify import classify
from gbuftools.errors import FitError
from gbuftools.fit.grids import code_tables, move, truth_of
from gbuftools.fit.sampling import planes
from gbuftools.pipeline import open_capture, rules_channels
from gbuftools.profiles import Profile, load_profile
from gbuftools.rules import RuleSet

DEFAULT_MARGIN = 2


def _inside(p: Any, lo: Any, hi: Any) -> Any:
    mask = np.ones(p.shape[1:], bool)
    for c in range(lo.size):
        if np.isfinite(lo[c]):
            mask &= p[c] >= lo[c]
        if np.isfinite(hi[c]):
            mask &= p[c] <= hi[c]
    return mask


def _at_end(grid: Any, ref: str, value: float, side: str) -> bool:
    if grid is not None:
        return bool(value <= grid[0]) if side == "lo" else bool(value >= grid[-1])
    channel, _ = split_component(ref)
    return value <= channel.lo if side == "lo" else value >= channel.hi


def drift(path: str | Path, *, profile: Profile | str, rules: RuleSet, margin: int = DEFAULT_MARGIN,
          by: str = "auto", gt_dir: str | Path | None = None, max_outside: float | None = None,
          max_near: float | None = None, camera: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Per class, the share of its pixels outside all of its boxes and within ``margin`` codes of a bound.

    A class's pixels are those its truth gives (``by="truth"``, the default when
    truth is available) or those the rules label as it (``by="prediction"``; then
    nothing lies outside, and "near" says how many labels a shift of ``margin``
    codes would lose). "Near" pixels are inside some box of the class but not
    inside any of its boxes shrunk by ``margin`` codes on every bounded side.
    Gates ``max_outside``/``max_near`` fail when a class's share exceeds them.
    """
    if margin < 0:
        raise FitError(f"--margin: expected a number of codes >= 0, found {margin}")
    if by not in ("auto", "truth", "prediction"):
        raise FitError(f"--by: expected auto, truth or prediction, found {by!r}")
    prof = load_profile(profile) if isinstance(profile, str) else profile
    gt = Path(gt_dir) if gt_dir is not None else None
    has_truth = gt is not None or rules.ground_truth is not None
    if by == "truth" and not has_truth:
        raise FitError(f"{rules.path}: --by truth needs a [ground_truth] table or --gt-dir")
    use_truth = has_truth if by == "auto" else by == "truth"
    cap = open_capture(path, prof, channels=rules_channels(rules, gt_dir=gt if use_truth else None), camera=camera)
    compiled = rules.compile()
    tables = code_tables(cap, compiled.refs)
    inner_lo, inner_hi = compiled.lo.copy(), compiled.hi.copy()
    for b in range(compiled.lo.shape[0]):
        for c, ref in enumerate(compiled.refs):
            lo, hi = float(compiled.lo[b, c]), float(compiled.hi[b, c])
            # A bound at the end of what the channel can hold (metallic >= 0) admits no
            # drift past it, so it never makes a pixel "near".
            if np.isfinite(lo) and not _at_end(tables[ref], ref, lo, "lo"):
                inner_lo[b, c] = move(tables[ref], ref, lo, "lo", margin)
            if np.isfinite(hi) and not _at_end(tables[ref], ref, hi, "hi"):
                inner_hi[b, c] = move(tables[ref], ref, hi, "hi", -margin)
    n = len(rules.classes)
    members = np.zeros(n + 1, np.int64)
    outside = np.zeros(n + 1, np.int64)
    near = np.zeros(n + 1, np.int64)
    for ff in cap.frames:
        frame = cap.read(ff)
        p = planes(frame, compiled.refs)
        if use_truth:
            idx = truth_of(frame, rules, gt)
        else:
            labels = classify(frame, rules)[0].labels
            ids = {c.id: i + 1 for i, c in enumerate(rules.classes)}
            idx = np.zeros(labels.shape, np.int32)
            for cid, k in ids.items():
                idx[labels == cid] = k
        assert idx is not None
        for k in range(1, n + 1):
            mine = (idx == k) & frame.valid
            boxes = np.flatnonzero(compiled.box_class == k)
            if not mine.any():
                continue
            any_box = np.zeros(mine.shape, bool)
            any_inner = np.zeros(mine.shape, bool)
            for b in boxes:
                any_box |= _inside(p, compiled.lo[b], compiled.hi[b])
                any_inner |= _inside(p, inner_lo[b], inner_hi[b])
            members[k] += int(mine.sum())
            outside[k] += int((mine & ~any_box).sum())
            near[k] += int((mine & any_box & ~any_inner).sum())
    classes = {}
    gates = []
    for k, c in enumerate(rules.classes, start=1):
        share_out = float(outside[k] / members[k]) if members[k] else math.nan
        share_near = float(near[k] / members[k]) if members[k] else math.nan
        classes[c.name] = {"pixels": int(members[k]), "outside": int(outside[k]), "near": int(near[k]),
                           "outside_share": share_out, "near_share": share_near}
        for metric, limit, value in (("outside_share", max_outside, share_out), ("near_share", max_near, share_near)):
            if limit is not None:
                gates.append({"class": c.name, "metric": metric, "operator": "<=", "threshold": limit,
                              "value": value, "passed": bool(math.isnan(value) or value <= limit)})
    return {"rules": {"id": rules.id, "digest": rules.digest}, "capture": str(path),
            "by": "truth" if use_truth else "prediction", "margin_codes": margin,
            "frames": cap.frame_ids(), "classes": classes, "gates": gates,
            "passed": all(g["passed"] for g in gates)}
