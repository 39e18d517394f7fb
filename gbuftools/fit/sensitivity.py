"""How each bound of a rules file moves its class's IoU when shifted by a few codes; cliffs flagged."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools.errors import FitError
from gbuftools.fit.grids import HeldFrame, code_tables, hold_frames, move
from gbuftools.pipeline import open_capture, rules_channels
from gbuftools.profiles import Profile, load_profile
from gbuftools.rules import RuleSet

DEFAULT_STEPS = (1, 2, 4, 8)
# A bound is on a cliff when one code either way moves its class's IoU by more than
# this (absolute IoU): a capture whose values drift by a code would change the masks.
DEFAULT_CLIFF = 0.01


def _confusions(frames: Sequence[HeldFrame], lo: Any, hi: Any, box_class: Any, class_ids: Any) -> Any:
    from gbuftools.kernels import classify_confusion

    total = None
    for f in frames:
        res = classify_confusion(f.planes, f.valid, lo, hi, box_class, class_ids, f.truth)
        total = res.confusion if total is None else total + res.confusion
    return total


def _stacked(frames: list[HeldFrame]) -> list[HeldFrame]:
    """Frames of one width stacked into one tall frame: one kernel call per move instead of
    one per frame (the confusion is a sum over pixels, so stacking changes nothing)."""
    by_width: dict[int, list[HeldFrame]] = {}
    for f in frames:
        by_width.setdefault(f.valid.shape[1], []).append(f)
    out = []
    for group in by_width.values():
        if len(group) == 1:
            out.append(group[0])
            continue
        truth = [f.truth for f in group]
        out.append(HeldFrame("+".join(f.id for f in group), np.ascontiguousarray(np.concatenate(
            [f.planes for f in group], axis=1)), np.concatenate([f.valid for f in group]),
            None if any(t is None for t in truth) else np.concatenate(truth)))  # type: ignore[arg-type]
    return out


def _iou(counts: Any, k: int) -> float:
    tp = int(counts[k, k])
    den = int(counts[k, :].sum() + counts[:, k].sum() - tp)
    return tp / den if den else math.nan


def sensitivity(path: str | Path, *, profile: Profile | str, rules: RuleSet, gt_dir: str | Path | None = None,
                steps: Sequence[int] = DEFAULT_STEPS, cliff: float = DEFAULT_CLIFF,
                camera: Mapping[str, float] | None = None) -> dict[str, Any]:
    """IoU of each bound's class over the capture as the bound moves by ±k codes.

    Every frame is read and decoded once; each move reclassifies the frames in
    memory with the classify kernel. A code is a step of the channel's code table
    where the profile has one, else 1/1024 of the channel's range (1 % of the
    bound on an unbounded range such as depth).
    """
    if not steps or any(s <= 0 for s in steps):
        raise FitError(f"--steps: expected positive integers, found {list(steps)}")
    prof = load_profile(profile) if isinstance(profile, str) else profile
    gt = Path(gt_dir) if gt_dir is not None else None
    cap = open_capture(path, prof, channels=rules_channels(rules, gt_dir=gt), camera=camera)
    compiled = rules.compile()
    tables = code_tables(cap, compiled.refs)
    frames = _stacked(hold_frames(cap, rules, gt, need_truth=True))
    base = _confusions(frames, compiled.lo, compiled.hi, compiled.box_class, compiled.class_ids)
    names = [c.name for c in rules.classes]
    baseline = {n: _iou(base, k) for k, n in enumerate(names, start=1)}
    moves = sorted({-s for s in steps} | set(steps))
    rows = []
    box_of_class: dict[int, int] = {}
    for b in range(compiled.lo.shape[0]):
        k = int(compiled.box_class[b])
        box_of_class[k] = box_of_class.get(k, 0) + 1
        for c, ref in enumerate(compiled.refs):
            for side, arr in (("lo", compiled.lo), ("hi", compiled.hi)):
                value = float(arr[b, c])
                if not math.isfinite(value):
                    continue
                ious = {}
                for m in moves:
                    lo, hi = compiled.lo.copy(), compiled.hi.copy()
                    target = lo if side == "lo" else hi
                    target[b, c] = np.float32(move(tables[ref], ref, value, side, m))
                    conf = _confusions(frames, lo, hi, compiled.box_class, compiled.class_ids)
                    ious[m] = _iou(conf, k)
                ref_iou = baseline[names[k - 1]]
                one = [abs(ious[m] - ref_iou) for m in (-1, 1) if m in ious and not math.isnan(ious[m])]
                rows.append({"class": names[k - 1], "box": box_of_class[k], "channel": ref, "side": side,
                             "value": value, "unit": "code" if tables[ref] is not None else "step",
                             "iou": {str(m): v for m, v in ious.items()}, "baseline_iou": ref_iou,
                             "cliff": bool(one and max(one) > cliff) if 1 in steps else None})
    return {"rules": {"id": rules.id, "digest": rules.digest}, "frames": cap.frame_ids(),
            "steps": moves, "cliff_threshold": cliff, "baseline_iou": baseline, "bounds": rows}
