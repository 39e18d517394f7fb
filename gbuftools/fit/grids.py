"""The values a rule's channel can hold (code tables), moving a bound by codes, and frames held in memory."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gbuftools._typing import AnyArray, IndexArray
from gbuftools.channels import split_component
from gbuftools.decode import read_frame_targets, representable_values
from gbuftools.errors import CaptureError
from gbuftools.fit.sampling import planes
from gbuftools.fit.snap import as_grid, snap_hi, snap_lo
from gbuftools.io.capture import camera_for
from gbuftools.pipeline import Capture, frame_truth
from gbuftools.rules import RuleSet

# Where a channel has no code table, one "code" is 1/1024 of its range, or 1 % of
# the bound's magnitude on an unbounded range (depth): documented in the README.
RANGE_STEPS = 1024
RELATIVE_STEP = 0.01


def code_tables(cap: Capture, refs: Sequence[str], *, frame: int = 0) -> dict[str, AnyArray | None]:
    """Each reference's sorted float32 code-table values (from one frame's stored types), or None."""
    profile = cap.profile
    names = list(dict.fromkeys(split_component(r)[0].name for r in refs))
    stored = [n for n in names if n in profile.channels]
    ff = cap.frames[frame]
    raw = read_frame_targets(profile, ff, profile.targets_for(set(stored))) if stored else {}
    camera, _ = camera_for(cap.path, ff, dict(cap.camera), required=profile.camera_required)
    out: dict[str, AnyArray | None] = {}
    for ref in refs:
        channel, comp = split_component(ref)
        per_comp = representable_values(profile, raw, channel.name, camera=camera)
        table = per_comp[0 if comp is None else comp]
        out[ref] = None if table is None else as_grid(table)
    return out


def step(ref: str, value: float) -> float:
    """The documented step of a channel without a code table."""
    channel, _ = split_component(ref)
    if math.isfinite(channel.lo) and math.isfinite(channel.hi):
        return (channel.hi - channel.lo) / RANGE_STEPS
    return max(abs(value) * RELATIVE_STEP, 1e-6)


def move(grid: AnyArray | None, ref: str, value: float, side: str, k: int) -> float:
    """A bound moved by ``k`` codes (negative = down): along the code table when there is one.

    A lower bound counts from the smallest code it admits, an upper bound from the
    largest; a move past the first or last code stops there.
    """
    if grid is None:
        return value + k * step(ref, value)
    i = snap_lo(grid, value, strict=False) if side == "lo" else snap_hi(grid, value)
    if i is None:
        i = grid.size - 1 if side == "lo" else 0
    return float(grid[int(np.clip(i + k, 0, grid.size - 1))])


@dataclass(frozen=True, slots=True)
class HeldFrame:
    """One decoded frame reduced to what reclassifying needs: planes over refs, valid, truth."""

    id: str
    planes: AnyArray
    valid: AnyArray
    truth: IndexArray | None
    labels: AnyArray | None = None


def truth_of(frame: object, rules: RuleSet, gt_dir: Path | None) -> IndexArray | None:
    """Truth class indices with ``ignore_in_eval`` classes left out (-1), or None without truth."""
    if gt_dir is None and rules.ground_truth is None:
        return None
    t = frame_truth(frame, rules, gt_dir)  # type: ignore[arg-type]
    skip = [i + 1 for i, c in enumerate(rules.classes) if c.ignore_in_eval]
    if skip:
        t = np.where(np.isin(t, skip), -1, t)
    return np.ascontiguousarray(t, dtype=np.int32)


def find_frame(cap: Capture, frame_id: str) -> int:
    ids = cap.frame_ids()
    if frame_id not in ids:
        shown = ", ".join(ids[:20]) + (" …" if len(ids) > 20 else "")
        raise CaptureError(f"{cap.path}: no frame {frame_id!r} (frames: {shown})")
    return ids.index(frame_id)


def hold_frames(cap: Capture, rules: RuleSet, gt_dir: Path | None, *, need_truth: bool) -> list[HeldFrame]:
    """Read and decode every frame once, keeping only the rules' planes, valid and truth."""
    if need_truth and gt_dir is None and rules.ground_truth is None:
        raise CaptureError(f"{rules.path}: no ground truth: add a [ground_truth] table or pass --gt-dir")
    out = []
    for ff in cap.frames:
        frame = cap.read(ff)
        out.append(HeldFrame(ff.frame_id, planes(frame, rules.compile().refs), frame.valid,
                             truth_of(frame, rules, gt_dir)))
    return out
