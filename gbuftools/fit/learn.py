"""``fit_rules``: sample labelled training frames, fit boxes per class, score train and held-out frames."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools._version import __version__
from gbuftools.channels import split_component
from gbuftools.classify import class_names
from gbuftools.errors import CaptureError, FitError
from gbuftools.fit.boxes import ClassFit, Grid, IBox, best_single_box, decimal_bounds, fit_class, inside, make_grid
from gbuftools.fit.grids import code_tables
from gbuftools.fit.sampling import (
    DEFAULT_CHANNELS,
    DEFAULT_MAX_SAMPLES,
    GT_CHANNELS,
    Samples,
    check_channels,
    check_classes,
    choose_holdout,
    planes,
    sample_frame,
    truth_rules,
)
from gbuftools.fit.writer import rules_text
from gbuftools.metrics import Confusion
from gbuftools.pipeline import Capture, frame_truth, map_frames, open_capture, resolve_jobs
from gbuftools.profiles import Profile, load_profile
from gbuftools.rules import RuleSet, parse_rules

log = logging.getLogger("gbuftools")

METHODS = ("tree", "single-box")


@dataclass(frozen=True, slots=True)
class FitResult:
    """Fitted rules, their text, the frames used and the scores of the real classify path.

    ``scores`` maps ``"train"`` and ``"held_out"`` (None without held-out frames) to
    the summed confusion of every pixel of those frames.
    """

    rules: RuleSet
    text: str
    train_frames: tuple[str, ...]
    held_out_frames: tuple[str, ...]
    scores: Mapping[str, Confusion | None]
    samples: Mapping[str, Mapping[str, int]]
    class_fits: Mapping[str, ClassFit]
    notes: tuple[str, ...]
    options: Mapping[str, Any]
    seconds: Mapping[str, float] = field(default_factory=dict)
    # (frame id, error) of the frames that could not be read, left out of the fit and the scores.
    failed: tuple[tuple[str, str], ...] = ()

    def summary(self) -> dict[str, Any]:
        """A JSON-ready account of the fit (scores as IoU, precision, recall per class)."""
        return {
            "rules": {"id": self.rules.id, "digest": self.rules.digest},
            "train_frames": list(self.train_frames),
            "held_out_frames": list(self.held_out_frames),
            "scores": {k: None if v is None else confusion_scores(v, self.rules) for k, v in self.scores.items()},
            "samples": {k: dict(v) for k, v in self.samples.items()},
            "classes": {name: {"boxes": len(cf.boxes), "tree_leaves": cf.leaves,
                               "leaves_meeting_precision": cf.candidates, "never_matching_leaves": cf.never_match,
                               "sample_precision": cf.train_precision, "sample_recall": cf.train_recall}
                        for name, cf in self.class_fits.items()},
            "options": dict(self.options),
            "notes": list(self.notes),
            "seconds": dict(self.seconds),
            "failed_frames": [{"frame": f, "error": e} for f, e in self.failed],
        }


def confusion_scores(conf: Confusion, rules: RuleSet) -> dict[str, Any]:
    """Pixel accuracy, mean IoU and per class IoU, precision, recall, tp, fp, fn."""
    scored = tuple(i + 1 for i, c in enumerate(rules.classes) if not c.ignore_in_eval)
    return {
        "pixel_accuracy": conf.pixel_accuracy,
        "mean_iou": conf.mean_iou(scored),
        "pixels": conf.total,
        "classes": {c.name: {k: conf.class_scores(i + 1)[k] for k in ("iou", "precision", "recall", "tp", "fp", "fn")}
                    for i, c in enumerate(rules.classes)},
    }


def _failed(failed: dict[str, str], fid: str, error: CaptureError, fail_fast: bool) -> None:
    """Record a frame that cannot be read, or raise its error with ``fail_fast``."""
    if fail_fast:
        raise error
    if fid not in failed:
        log.warning("frame %s failed: %s", fid, error)
        failed[fid] = str(error)


def _collect(cap: Capture, frames: Sequence[str], truth: RuleSet, refs: tuple[str, ...], gt_dir: Path | None,
             max_samples: int, seed: int, progress: Callable[[str], None] | None,
             failed: dict[str, str], fail_fast: bool) -> Samples:
    n_classes = len(truth.classes)
    per_class = max(1, max_samples // (max(len(frames), 1) * (n_classes + 1)))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x73616D70]))
    by_id = {f.frame_id: f for f in cap.frames}
    vals, tru, wts, idx = [], [], [], []
    available = np.zeros(n_classes + 1, np.int64)
    for i, fid in enumerate(frames):
        try:
            frame = cap.read(by_id[fid])
            t = frame_truth(frame, truth, gt_dir)
            values = planes(frame, refs)  # a pass the frame lacks is its failure too
        except CaptureError as err:
            _failed(failed, fid, err, fail_fast)
            continue
        v, y, w, counts = sample_frame(values, frame.valid, t, n_classes=n_classes,
                                       per_class=per_class, rng=rng)
        vals.append(v)
        tru.append(y)
        wts.append(w)
        idx.append(np.full(y.size, i, np.int32))
        available += counts
        if progress:
            progress(f"sampled frame {fid}: {y.size} pixels")
    if not vals:
        raise FitError(f"{cap.where}: no training frame could be read ({len(frames)} failed; the first: "
                       f"{next(iter(failed.values()), '?')})")
    return Samples(refs, np.concatenate(vals), np.concatenate(tru), np.concatenate(wts), np.concatenate(idx),
                   available)


def _all_open_box(grids: Sequence[Grid]) -> tuple[tuple[str, float, float], ...]:
    """A box that bounds nothing is not writable: bound one channel to its whole range instead."""
    g = grids[0]
    lo, hi = g.range
    return ((g.ref, lo, hi),) if math.isfinite(lo) or math.isfinite(hi) else ((g.ref, -3.0e38, 3.0e38),)


def fit_rules(path: str | Path, *, profile: Profile | str, classes: Sequence[tuple[str, tuple[int, ...]]],
              gt: str | None = None, gt_dir: str | Path | None = None,
              channels: Sequence[str] = DEFAULT_CHANNELS, max_boxes: int = 4, min_precision: float = 0.95,
              holdout: float = 0.25, holdout_frames: str | None = None, seed: int = 0,
              max_samples: int = DEFAULT_MAX_SAMPLES, max_leaves: int = 32, min_leaf: int = 10,
              method: str = "tree", camera: Mapping[str, float] | None = None, rules_id: str = "fitted",
              rules_path: str = "<fitted rules>", progress: Callable[[str], None] | None = None,
              jobs: int | None = 1, scheduler: str | None = None, fail_fast: bool = False) -> FitResult:
    """Learn each class as a union of boxes from labelled frames, and score the rules honestly.

    Parameters
    ----------
    path
        The capture folder.
    profile
        Engine profile (loaded, or an id).
    classes
        ``(name, truth values)`` in priority order (first match wins). With
        ``gt`` the values are that channel's values; with ``gt_dir`` each class
        has one value, the class id in the label images.
    gt, gt_dir
        Truth: an integer channel of the capture (``stencil``, ``object_id``,
        ``material_id``), or a folder of label images ``<frame>.png``.
    channels
        Channel references the boxes may bound (``roughness``, ``base_color.g``).
    max_boxes, min_precision
        At most this many boxes per class, each (and their union) at least this
        precise on the training samples.
    holdout, holdout_frames
        The fraction of whole frames held out (seeded), or an fnmatch pattern of
        frame ids to hold out.
    max_samples
        Pixels sampled in all, split evenly over training frames and classes
        (rare classes keep all their pixels up to their share).
    method
        ``"tree"`` (decision-tree leaves, the default) or ``"single-box"`` (the
        best single box per class, a baseline).
    jobs, scheduler
        Worker processes that score the rules over every pixel of the train and held-out
        frames, or a Dask scheduler's address whose cluster scores them instead (sampling
        and fitting stay in this process); the scores are the same either way.
    fail_fast
        Raise the error of the first frame that cannot be read. Without it such a frame is
        logged, left out of the sampling and the scores, named in the rules' header and listed
        in the result's ``failed``.

    Returns
    -------
    FitResult
        The rules (with a ``[ground_truth]`` table when truth is a channel), the
        TOML text with its comment header, and train/held-out scores computed by
        :func:`gbuftools.pipeline.score_frame` over every pixel.
    """
    t_start = time.perf_counter()
    prof = load_profile(profile) if isinstance(profile, str) else profile
    if (gt is None) == (gt_dir is None):
        raise FitError("give the truth as --gt CHANNEL or --gt-dir DIR (exactly one)")
    if gt is not None and gt not in GT_CHANNELS:
        raise FitError(f"--gt: expected one of {', '.join(GT_CHANNELS)}, found {gt!r}")
    if gt is not None and gt not in prof.decodable:
        raise FitError(f"--gt {gt}: profile {prof.id} does not decode {gt!r} (it decodes: "
                       f"{', '.join(prof.decodable)}); use --gt-dir with label images")
    if method not in METHODS:
        raise FitError(f"method: expected one of {', '.join(METHODS)}, found {method!r}")
    if max_boxes < 1:
        raise FitError(f"--max-boxes: expected at least 1, found {max_boxes}")
    if not 0.0 < min_precision <= 1.0:
        raise FitError(f"--min-precision: expected a number in (0, 1], found {min_precision}")
    if max_samples < 100:
        raise FitError(f"--max-samples: expected at least 100, found {max_samples}")
    label_dir = Path(gt_dir) if gt_dir is not None else None
    if label_dir is not None and not label_dir.is_dir():
        raise FitError(f"--gt-dir {label_dir}: folder not found")
    check_classes(classes, gt=gt)
    refs = check_channels(prof, channels)
    truth = truth_rules(classes, gt=gt)
    wanted = [*dict.fromkeys(split_component(r)[0].name for r in refs), *([gt] if gt else [])]
    cap = open_capture(path, prof, channels=wanted, camera=camera)
    train, held = choose_holdout(cap.frame_ids(), fraction=holdout, pattern=holdout_frames, seed=seed)
    notes: list[str] = []
    if not held:
        notes.append("no held-out frames: every score below is a training score and says nothing about "
                     "unseen frames" + (" (the capture has one frame)" if len(train) == 1 else ""))
    failed: dict[str, str] = {}
    samples = _collect(cap, train, truth, refs, label_dir, max_samples, seed, progress, failed, fail_fast)
    t_sampled = time.perf_counter()
    names = [c.name for c in truth.classes]
    for k, (name, values) in enumerate(classes, start=1):
        if samples.available[k] == 0:
            where = f"{gt} value(s) {','.join(map(str, values))}" if gt else f"label id {values[0]}"
            read = [fid for fid in train if fid not in failed]
            left_out = f"; {len(train) - len(read)} training frame(s) could not be read" if failed else ""
            raise FitError(f"class {name!r} ({where}) has no valid pixels in the training frames "
                           f"({', '.join(read)}){left_out}; check the values, or hold out other frames")
    readable = next(fid for fid in train if fid not in failed)
    tables = code_tables(cap, refs, frame=cap.frame_ids().index(readable))
    grids = [make_grid(r, tables[r], samples.values[:, c]) for c, r in enumerate(refs)]
    for g in grids:
        if g.exact:
            continue
        why = ("a derived channel" if split_component(g.ref)[0].name not in prof.channels
               else "float32 storage, or an op that mixes components")
        notes.append(f"{g.ref}: not snapped, no code table ({why}); bounds are rounded within the gap "
                     "between neighbouring training samples")

    remaining = np.ones(samples.size, bool)
    class_fits: dict[str, ClassFit] = {}
    class_boxes: list[list[tuple[tuple[str, float, float], ...]]] = []
    for k, name in enumerate(names, start=1):
        sel = remaining
        pos = samples.truth[sel] == k
        if not pos.any():
            class_fits[name] = ClassFit((), 0, 0, 0, math.nan, math.nan)
            class_boxes.append([])
            notes.append(f"{name}: every sampled pixel of the class already falls in a box of an earlier class "
                         "(first match wins), so it gets no box; reorder the --class options")
            continue
        if method == "tree":
            cf = fit_class(samples.values[sel], pos, samples.weight[sel], grids, max_boxes=max_boxes,
                           min_precision=min_precision, max_leaves=max_leaves, min_leaf=min_leaf, seed=seed)
        else:
            single: IBox | None = best_single_box(samples.values[sel], pos, samples.weight[sel], grids)
            cf = ClassFit(() if single is None else (single,), 1, 1, int(single is None), math.nan, math.nan)
        class_fits[name] = cf
        bounds = [decimal_bounds(b, grids) or _all_open_box(grids) for b in cf.boxes]
        class_boxes.append(bounds)
        if cf.never_match:
            notes.append(f"{name}: {cf.never_match} tree leaf/leaves can never match (no representable value "
                         "inside after snapping) and were dropped")
        if not cf.boxes and method == "tree":
            notes.append(f"{name}: no box reaches precision {min_precision} on the training samples; the class "
                         "has no boxes (lower --min-precision or add channels)")
        for b in bounds:
            remaining &= ~inside(samples.values, b, refs)
    t_fitted = time.perf_counter()

    ground_truth = None if gt is None else {"channel": gt, "classes": {n: list(v) for n, v in classes}}
    cdicts = [{"name": c.name, "id": c.id, "color": list(c.color), "boxes": class_boxes[i]}
              for i, c in enumerate(truth.classes)]
    description = f"fitted by gbuf fit on {Path(path).name} ({', '.join(names)})"
    body = rules_text(rules_id=rules_id, description=description, classes=cdicts, ground_truth=ground_truth)
    rules = _parse(body, rules_path, rules_id)

    by_id = {f.frame_id: f for f in cap.frames}
    scores: dict[str, Confusion | None] = {}
    for split, ids in (("train", train), ("held_out", held)):
        total = None
        # Every pixel of the split's frames through the real classify path, in ``jobs``
        # worker processes; integer confusions, so the same sums at any count.
        split_cap = dataclasses.replace(cap, frames=tuple(by_id[fid] for fid in ids))
        for fid, result, error in map_frames(split_cap, ("score", rules, label_dir, None),
                                             resolve_jobs(jobs, split_cap) if ids else 1,
                                             scheduler=scheduler if ids else None):
            if error is not None:
                _failed(failed, fid, error, fail_fast)
                continue
            total = result.confusion if total is None else total + result.confusion
            if progress:
                progress(f"scored {split} frame {fid}")
        scores[split] = total
    t_scored = time.perf_counter()

    sample_counts = {name: {"sampled": int((samples.truth == k).sum()), "pixels": int(samples.available[k])}
                     for k, name in enumerate(["(other)", *names])}
    options = {"channels": list(refs), "max_boxes": max_boxes, "min_precision": min_precision,
               "holdout": holdout if holdout_frames is None else None, "holdout_frames": holdout_frames,
               "seed": seed, "max_samples": max_samples, "max_leaves": max_leaves, "min_leaf": min_leaf,
               "method": method, "truth": f"channel {gt}" if gt else f"label images {label_dir}"}
    # One line each: the notes become comment lines of the rules file.
    notes += [f"frame {fid} was left out: {' '.join(error.split())}" for fid, error in failed.items()]
    if held and all(f in failed for f in held):
        notes.append("every held-out frame failed: the scores below are training scores and say nothing "
                     "about unseen frames")
    train, held = [f for f in train if f not in failed], [f for f in held if f not in failed]
    header = _header(path, prof, cap, train, held, options, sample_counts, grids, scores, rules, notes)
    text = rules_text(rules_id=rules_id, description=description, classes=cdicts, ground_truth=ground_truth,
                      header=header)
    rules = _parse(text, rules_path, rules_id)
    seconds = {"sample": t_sampled - t_start, "fit": t_fitted - t_sampled, "score": t_scored - t_fitted,
               "total": time.perf_counter() - t_start}
    return FitResult(rules, text, tuple(train), tuple(held), scores, sample_counts, class_fits, tuple(notes),
                     options, seconds, tuple(sorted(failed.items(), key=lambda kv: cap.frame_ids().index(kv[0]))))


def _parse(text: str, source: str, rules_id: str) -> RuleSet:
    import tomllib

    return parse_rules(tomllib.loads(text), source, default_id=rules_id)


def _fmt(v: float) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.4f}"


def score_lines(scores: Mapping[str, Confusion | None], rules: RuleSet) -> list[str]:
    """A small per-class table of train and held-out IoU, precision and recall, and pixel accuracy."""
    names = class_names(rules)[1:]
    lines = [f"{'class':<16} {'split':<9} {'IoU':>7} {'prec':>7} {'recall':>7}"]
    for i, name in enumerate(names, start=1):
        for split, conf in scores.items():
            if conf is None:
                continue
            lines.append(f"{name:<16} {split:<9} {_fmt(conf.iou(i)):>7} {_fmt(conf.precision(i)):>7} "
                         f"{_fmt(conf.recall(i)):>7}")
    for split, conf in scores.items():
        if conf is None:
            lines.append(f"pixel accuracy {split}: no frames")
        else:
            lines.append(f"pixel accuracy {split}: {_fmt(conf.pixel_accuracy)} over {conf.total} pixels")
    return lines


def _header(path: str | Path, prof: Profile, cap: Capture, train: Sequence[str], held: Sequence[str],
            options: Mapping[str, Any], samples: Mapping[str, Mapping[str, int]], grids: Sequence[Grid],
            scores: Mapping[str, Confusion | None], rules: RuleSet, notes: Sequence[str]) -> list[str]:
    now = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
    opts = ", ".join(f"{k}={v}" for k, v in options.items() if v is not None)
    snapped = [f"{g.ref} ({g.values.size} values)" for g in grids if g.exact]
    return [
        f"Fitted by gbuf fit (gbuftools {__version__}) on {now}.",
        f"capture: {path}",
        f"profile: {prof.id} (digest {prof.digest[:16]}, options "
        f"{', '.join(f'{k}={v}' for k, v in prof.selected.items()) or 'none'})",
        f"training frames ({len(train)}): {', '.join(train)}",
        f"held-out frames ({len(held)}): {', '.join(held) or 'none'}",
        f"options: {opts}",
        "samples (sampled / pixels in training frames): "
        + ", ".join(f"{k} {v['sampled']}/{v['pixels']}" for k, v in samples.items()),
        "bounds snapped to the stored codes' values: " + (", ".join(snapped) or "none"),
        *notes,
        "scores over every pixel of the frames, by the real classify path (gbuf evaluate):",
        *(f"  {line}" for line in score_lines(scores, rules)),
        "Edit freely: this is an ordinary rules file; rerun gbuf evaluate after editing.",
    ]


__all__ = ["FitResult", "confusion_scores", "fit_rules", "score_lines"]
