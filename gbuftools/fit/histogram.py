"""Per-channel histograms of each ground-truth class with the rules' intervals drawn over them (PNG)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools.channels import split_component
from gbuftools.errors import FitError
from gbuftools.fit.grids import truth_of
from gbuftools.fit.sampling import DEFAULT_MAX_SAMPLES, planes, sample_frame
from gbuftools.pipeline import open_capture, rules_channels, staged_output
from gbuftools.profiles import Profile, load_profile
from gbuftools.rules import RuleSet

DEFAULT_BINS = 64


def _edges(ref: str, values: Sequence[Any], bins: int) -> Any:
    channel, _ = split_component(ref)
    if math.isfinite(channel.lo) and math.isfinite(channel.hi):
        return np.linspace(channel.lo, channel.hi, bins + 1)
    data = np.concatenate([v for v in values if v.size]) if any(v.size for v in values) else np.zeros(1)
    lo, hi = float(data.min()), float(data.max())
    return np.linspace(lo, hi if hi > lo else lo + 1.0, bins + 1)


def histograms(path: str | Path, out: str | Path, *, profile: Profile | str, rules: RuleSet,
               gt_dir: str | Path | None = None, channels: Sequence[str] | None = None, bins: int = DEFAULT_BINS,
               max_samples: int = DEFAULT_MAX_SAMPLES, seed: int = 0, overwrite: bool = False,
               camera: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Write ``<out>/<channel>.png`` per channel reference, and return the data behind each plot.

    Pixels are sampled per frame and truth class (at most ``max_samples`` in all,
    as ``gbuf fit`` samples); each class's histogram is drawn as a density so a
    small class stays visible, and each box bounding the channel as a shaded
    interval in its class's colour. The returned ``channels[ref]`` holds ``edges``,
    per-class ``counts`` (np.histogram of the sampled values) and the ``samples``.
    """
    prof = load_profile(profile) if isinstance(profile, str) else profile
    gt = Path(gt_dir) if gt_dir is not None else None
    if gt is None and rules.ground_truth is None:
        raise FitError(f"{rules.path}: histograms of classes need truth: a [ground_truth] table or --gt-dir")
    if bins < 2:
        raise FitError(f"--bins: expected at least 2, found {bins}")
    refs = tuple(channels) if channels else rules.refs
    for ref in refs:
        try:
            split_component(ref)
        except KeyError as err:
            raise FitError(f"--channels: {err.args[0]}") from None
    if not refs:
        raise FitError(f"{rules.path}: the rules bound no channel; pass --channels")
    wanted = [*rules_channels(rules, gt_dir=gt), *(split_component(r)[0].name for r in refs)]
    cap = open_capture(path, prof, channels=list(dict.fromkeys(wanted)), camera=camera)
    n = len(rules.classes)
    per_class = max(1, max_samples // (len(cap.frames) * (n + 1)))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x68697374]))
    vals, tru = [], []
    for ff in cap.frames:
        frame = cap.read(ff)
        truth = truth_of(frame, rules, gt)
        assert truth is not None
        v, t, _, _ = sample_frame(planes(frame, refs), frame.valid, truth, n_classes=n, per_class=per_class, rng=rng)
        vals.append(v)
        tru.append(t)
    values, truth_idx = np.concatenate(vals), np.concatenate(tru)
    names = ["other", *(c.name for c in rules.classes)]
    colors = [(0.45, 0.45, 0.45), *(tuple(v / 255 for v in c.color) for c in rules.classes)]
    data: dict[str, Any] = {}
    for c, ref in enumerate(refs):
        per = [values[truth_idx == k, c] for k in range(n + 1)]
        edges = _edges(ref, per, bins)
        data[ref] = {"edges": edges, "counts": {names[k]: np.histogram(per[k], edges)[0] for k in range(n + 1)},
                     "samples": {names[k]: per[k] for k in range(n + 1)},
                     "intervals": [(cl.name, lo, hi) for cl in rules.classes for b in cl.boxes
                                   for r, lo, hi in b.bounds if r == ref]}
    files = [f"{ref}.png" for ref in refs]
    with staged_output(Path(out), files, overwrite=overwrite) as staging:
        for ref, name in zip(refs, files, strict=True):
            _plot(staging / name, ref, data[ref], names, colors, rules)
    return {"files": [str(Path(out) / f) for f in files], "channels": data, "frames": cap.frame_ids()}


def _plot(target: Path, ref: str, d: Mapping[str, Any], names: Sequence[str], colors: Sequence[Any],
          rules: RuleSet) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edges = d["edges"]
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    try:
        widths = np.diff(edges)
        for name, color in zip(names, colors, strict=True):
            counts = d["counts"][name]
            total = counts.sum()
            if total == 0:
                continue
            ax.stairs(counts / (total * widths), edges, color=color, linewidth=1.6,
                      label=f"{name} ({int(total)} px sampled)")
        lo_x, hi_x = float(edges[0]), float(edges[-1])
        color_of = {c.name: colors[i + 1] for i, c in enumerate(rules.classes)}
        for cname, lo, hi in d["intervals"]:
            ax.axvspan(max(lo, lo_x), min(hi, hi_x), color=color_of[cname], alpha=0.12)
            for x in (lo, hi):
                if lo_x <= x <= hi_x:
                    ax.axvline(x, color=color_of[cname], linewidth=0.8, linestyle="--")
        ax.set_xlim(lo_x, hi_x)
        ax.set_xlabel(ref)
        ax.set_ylabel("density per class")
        ax.set_title(f"{ref}: truth classes and the intervals of {rules.id}")
        ax.legend(fontsize=8, loc="upper right")
        fig.tight_layout()
        fig.savefig(target, format="png")
    finally:
        plt.close(fig)
