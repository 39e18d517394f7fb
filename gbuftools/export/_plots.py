"""The HTML report's charts as PNG bytes, drawn by matplotlib's Agg canvas without pyplot's global state."""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from gbuftools._typing import AnyArray
from gbuftools.report import Report


def _figure(width: float, height: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    return buf.getvalue()


def image_png(rgb: AnyArray) -> bytes:
    """An RGB uint8 array as PNG bytes, pixel for pixel."""
    h, w = rgb.shape[:2]
    fig = _figure(w / 100, h / 100)
    fig.set_layout_engine("none")
    fig.figimage(rgb, xo=0, yo=0, origin="upper")
    return png_bytes(fig)


def _classes(report: Report) -> list[tuple[int, str]]:
    return list(enumerate(report.class_names))[1:]


def _bar_labels(ax: Any, bars: Any, values: Sequence[float]) -> None:
    for bar, v in zip(bars, values, strict=True):
        text = "n/a" if math.isnan(v) else f"{v:.3f}"
        ax.annotate(text, (bar.get_x() + bar.get_width() / 2, 0 if math.isnan(v) else v),
                    xytext=(0, 2), textcoords="offset points", ha="center", va="bottom", fontsize=7)


def _pair_bars(report: Report, pair: tuple[tuple[str, str, str], tuple[str, str, str]], title: str,
               mark_unscored: bool, ylabel: str | None = None) -> bytes:
    """Two per-class scores side by side: ``pair`` is (Confusion method, label, colour) twice."""
    total = report.total
    classes = _classes(report)
    fig = _figure(max(4.0, 0.9 * len(classes) + 1.5), 3.0)
    ax = fig.add_subplot()
    x = np.arange(len(classes))
    for offset, (method, label, color) in zip((-0.2, 0.2), pair, strict=True):
        values = [getattr(total, method)(k) for k, _ in classes]
        _bar_labels(ax, ax.bar(x + offset, np.nan_to_num(values), 0.4, label=label, color=color), values)
    ticks = [n if not mark_unscored or k in report.scored else f"{n}\n(not scored)" for k, n in classes]
    ax.set_xticks(x, ticks, fontsize=8)
    ax.set_ylim(0, 1.12)
    if ylabel:
        ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    return png_bytes(fig)


def iou_bars(report: Report) -> bytes:
    """IoU and Dice per class; undefined scores are drawn as 'n/a', classes not scored are marked."""
    return _pair_bars(report, (("iou", "IoU", "#3b6fb6"), ("dice", "Dice", "#9cc3e6")), "IoU and Dice per class",
                      mark_unscored=True, ylabel="score")


def precision_recall_bars(report: Report) -> bytes:
    return _pair_bars(report, (("precision", "precision", "#d0743c"), ("recall", "recall", "#6b8e23")),
                      "precision and recall per class", mark_unscored=False)


def frame_accuracy(report: Report, worst: Sequence[str]) -> bytes:
    """Pixel accuracy and mean IoU over the frame index; the worst frames in red, named."""
    ids = [f.frame for f in report.frames]
    acc = np.array([f.confusion.pixel_accuracy for f in report.frames], dtype=float)
    miou = np.array([f.confusion.mean_iou(report.scored) for f in report.frames], dtype=float)
    fig = _figure(8.0, 3.0)
    ax = fig.add_subplot()
    x = np.arange(len(ids))
    ax.plot(x, acc, marker="o", markersize=3, label="pixel accuracy", color="#3b6fb6")
    ax.plot(x, miou, marker="s", markersize=3, label="mean IoU", color="#9a9a9a", linewidth=1)
    for name in worst:
        i = ids.index(name)
        ax.plot([i], [acc[i]], marker="o", color="#c0392b", markersize=6, linestyle="none")
        ax.annotate(name, (i, acc[i]), xytext=(3, -10), textcoords="offset points", fontsize=7, color="#c0392b")
    if len(ids) <= 24:
        ax.set_xticks(x, ids, rotation=45, ha="right", fontsize=7)
    ax.set_xlabel("frame index")
    ax.set_ylabel("score")
    ax.set_title("per-frame scores (worst frames in red)", fontsize=10)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    return png_bytes(fig)


def row_normalised(counts: AnyArray) -> AnyArray:
    """Each row over its sum (rows = truth), NaN for a class absent from the truth."""
    sums = counts.sum(axis=1, keepdims=True).astype(float)
    out = np.full(counts.shape, np.nan)
    np.divide(counts, sums, out=out, where=sums > 0)
    return out


def confusion_heatmap(report: Report) -> bytes:
    """The total confusion, rows = truth normalised to 1, each cell annotated with its count."""
    from matplotlib import colormaps

    counts = report.total.counts
    frac = row_normalised(counts)
    names = list(report.class_names)
    k = len(names)
    fig = _figure(max(4.0, 0.65 * k + 2.2), max(3.0, 0.55 * k + 1.6))
    ax = fig.add_subplot()
    cmap = colormaps["Blues"].with_extremes(bad="#dddddd")
    im = ax.imshow(np.ma.masked_invalid(frac), cmap=cmap, vmin=0, vmax=1)
    if k <= 16:
        for i in range(k):
            for j in range(k):
                share = "" if math.isnan(frac[i, j]) else f"\n{100 * frac[i, j]:.1f}%"
                dark = not math.isnan(frac[i, j]) and frac[i, j] > 0.6
                ax.text(j, i, f"{counts[i, j]}{share}", ha="center", va="center", fontsize=7,
                        color="white" if dark else "black")
    ax.set_xticks(range(k), names, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(k), names, fontsize=8)
    ax.set_xlabel("prediction")
    ax.set_ylabel("truth")
    ax.set_title("confusion: share of each truth row", fontsize=9)
    fig.colorbar(im, ax=ax, shrink=0.8)
    return png_bytes(fig)
