"""The evaluation report as one self-contained HTML file: tables, charts and the worst frames' errors."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools._version import __version__
from gbuftools.errors import CaptureError, OutputExistsError, RulesError
from gbuftools.export import _plots
from gbuftools.export.preview import (
    ERROR_LEGEND,
    FALSE_NEGATIVE,
    FALSE_POSITIVE,
    WRONG_CLASS,
    build_row,
    class_index,
    columns_for,
    error_codes,
    frame_truth,
    render_sheet,
    stride_for,
)
from gbuftools.io.remote import is_url, put_bytes
from gbuftools.pipeline import ground_truth_folder, open_capture, rules_channels, score_frame
from gbuftools.profiles import Profile
from gbuftools.report import Report
from gbuftools.rules import RuleSet

DEFAULT_WORST = 6
THUMBNAIL_WIDTH = 320
SECTIONS = ("summary", "classes", "frames", "confusion", "worst", "provenance")

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; padding-bottom: .2em; }
table { border-collapse: collapse; margin: .5em 0 1em; font-size: .9em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f2f2f2; text-align: left; }
img { max-width: 100%; height: auto; }
pre { background: #f7f7f7; padding: .8em; overflow-x: auto; font-size: .85em; }
.swatch { display: inline-block; width: .9em; height: .9em; vertical-align: middle; margin: 0 .3em 0 .8em;
          border: 1px solid #888; }
figure { margin: 1em 0; } figcaption { font-size: .85em; color: #555; }
.bad { color: #c0392b; }
"""


@dataclass(frozen=True, slots=True)
class Thumbnail:
    """A worst frame: its base colour, mask and error tiles as one PNG, and its error counts."""

    frame: str
    png: bytes
    pixel_accuracy: float
    false_positives: int
    false_negatives: int
    wrong_class: int


def worst_frames(report: Report, n: int = DEFAULT_WORST) -> list[str]:
    """The ``n`` frames of lowest pixel accuracy, worst first; frames with no scored pixel are left out."""
    scored = [(f.confusion.pixel_accuracy, i, f.frame) for i, f in enumerate(report.frames)
              if not math.isnan(f.confusion.pixel_accuracy)]
    return [name for _, _, name in sorted(scored)[:max(0, n)]]


def worst_thumbnails(report: Report, capture: str | Path, *, profile: Profile, rules: RuleSet,
                     frames: Sequence[str], gt_dir: str | Path | None = None,
                     camera: Mapping[str, float] | None = None, tile_width: int = THUMBNAIL_WIDTH,
                     progress: Callable[[str], None] | None = None) -> list[Thumbnail]:
    """Re-read, re-classify and draw only the given frames, checking each still scores as reported.

    Only these frames' label maps are ever held, so the report of a long capture
    costs the memory of ``len(frames)`` small tiles.
    """
    if report.rules.get("digest") != rules.digest or report.profile.get("digest") != profile.digest:
        raise RulesError(f"{rules.path}: the rules or profile differ from those the report was made with "
                         f"(report: rules {report.rules.get('digest')}, profile {report.profile.get('digest')})")
    gt = ground_truth_folder(gt_dir)
    cap = open_capture(capture, profile, channels=[*rules_channels(rules, gt_dir=gt), *(
        ["base_color"] if "base_color" in profile.decodable else [])], camera=camera)
    by_id = {f.frame_id: f for f in cap.frames}
    results = {f.frame: f for f in report.frames}
    out = []
    for name in frames:
        if name not in by_id:
            raise CaptureError(f"{capture}: frame {name} of the report is no longer in the capture")
        decoded, label_map, result = score_frame(cap, by_id[name], rules, gt_dir=gt)
        if not np.array_equal(result.confusion.counts, results[name].confusion.counts):
            raise CaptureError(f"{capture}: frame {name} scores differently from the report; the capture "
                               "or the ground truth changed since the evaluation")
        truth = frame_truth(decoded, rules, gt)
        row = build_row(decoded, label_map, rules, (), truth=truth, stride=stride_for(decoded.size[1], tile_width))
        image, _ = render_sheet([row], columns_for((), with_errors=True))
        codes = np.bincount(error_codes(class_index(label_map, rules), truth).ravel(), minlength=5)
        out.append(Thumbnail(name, _plots.image_png(image), result.confusion.pixel_accuracy,
                             int(codes[FALSE_POSITIVE]), int(codes[FALSE_NEGATIVE]), int(codes[WRONG_CLASS])))
        if progress:
            progress(name)
    return out


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def _num(v: Any, pct: bool = False) -> str:
    """A table cell whose ``data-value`` carries the exact number, its text a rounded one."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return '<td class="num" data-value="null">n/a</td>'
    if isinstance(v, int):
        return f'<td class="num" data-value="{v}">{v}</td>'
    text = f"{100 * v:.2f} %" if pct else f"{v:.4f}"
    return f'<td class="num" data-value="{v!r}">{text}</td>'


def _summary(report: Report) -> str:
    s = report.summary()
    rows = [
        f"<tr><th>pixel accuracy</th>{_num(s['pixel_accuracy'], pct=True)}</tr>",
        f"<tr><th>mean IoU</th>{_num(s['mean_iou'])}</tr>",
        f"<tr><th>pixels scored</th>{_num(s['pixels'])}</tr>",
        f"<tr><th>pixels ignored</th>{_num(s['ignored_pixels'])}</tr>",
        f"<tr><th>frames</th>{_num(len(report.frames))}</tr>",
    ]
    # A report read back from before boundary scores existed has none: their cells are left out.
    boundary = "mean_boundary_f" in s
    if boundary:
        rows.append(f"<tr><th>mean boundary F ({s['boundary_tolerance']} px)</th>{_num(s['mean_boundary_f'])}</tr>")
    metrics = ("iou", "dice", "precision", "recall", *(("boundary_f",) if boundary else ()), "tp", "fp", "fn")
    heads = ("class", "id", "IoU", "Dice", "precision", "recall", *(("boundary F",) if boundary else ()),
             "tp", "fp", "fn")
    head = "".join(f"<th>{h}</th>" for h in heads)
    crows = []
    for k, (name, c) in enumerate(s["classes"].items(), start=1):
        note = "" if k in report.scored else " (not scored)"
        cells = "".join(_num(c[m]) for m in metrics)
        crows.append(f'<tr data-class="{html.escape(name)}"><th>{html.escape(name)}{note}</th>'
                     f'{_num(c["id"])}{cells}</tr>')
    return (f'<table id="totals">{"".join(rows)}</table>\n'
            f'<table id="per-class"><tr>{head}</tr>{"".join(crows)}</table>\n'
            "<p>Mean IoU averages the defined IoUs of the scored classes; n/a marks a score that is "
            "undefined (a class absent from both truth and prediction).</p>"
            + ("<p>Boundary F is 2PR/(P+R) over a class's boundary pixels (a pixel with a 4-neighbour of "
               "another class): P is the share of predicted ones within the tolerance (Euclidean, in pixels) "
               "of a true one, R the converse; pixels of ignored truth take no part.</p>" if boundary else ""))


def _frames_table(report: Report, worst: Sequence[str]) -> str:
    rows = []
    for f in report.frames:
        cls = ' class="bad"' if f.frame in worst else ""
        rows.append(f"<tr{cls}><th>{html.escape(f.frame)}</th>{_num(f.confusion.pixel_accuracy, pct=True)}"
                    f"{_num(f.confusion.mean_iou(report.scored))}{_num(f.confusion.total)}</tr>")
    return ('<table id="per-frame"><tr><th>frame</th><th>pixel accuracy</th><th>mean IoU</th>'
            f'<th>pixels</th></tr>{"".join(rows)}</table>')


def _legend() -> str:
    return "<p>Errors: " + "".join(
        f'<span class="swatch" style="background: rgb{color}"></span>{html.escape(text)}'
        for text, color in ERROR_LEGEND) + "; correct pixels are the base colour's grey, dimmed.</p>"


def _worst(thumbs: Sequence[Thumbnail], n: int) -> str:
    if n == 0:
        return "<p>No worst frames were asked for (--worst 0).</p>"
    if not thumbs:
        return "<p>No frame has scored pixels.</p>"
    figs = [f"<figure>{_img(t.png, f'frame {t.frame}: base colour, mask, errors')}<figcaption>"
            f"{html.escape(t.frame)}: pixel accuracy {100 * t.pixel_accuracy:.2f} %, {t.false_positives} false "
            f"positive, {t.false_negatives} false negative, {t.wrong_class} wrong-class pixels</figcaption></figure>"
            for t in thumbs]
    return (f"<p>The {len(thumbs)} frame(s) of lowest pixel accuracy (at most {n}), worst first, re-read "
            f"and re-classified after the evaluation.</p>{_legend()}{''.join(figs)}")


def _provenance(report: Report, rules: RuleSet) -> str:
    try:
        text = Path(rules.path).read_text(encoding="utf-8")
    except OSError as err:
        text = f"(the rules file cannot be read back: {err.strerror or err})"
    opts = "".join(f"<tr><th>option {html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                   for k, v in report.profile.get("options", {}).items())
    inputs = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                     for k, v in report.inputs.items())
    return (f'<h3>Profile</h3><table id="profile"><tr><th>id</th><td>{html.escape(str(report.profile.get("id")))}'
            f'</td></tr><tr><th>digest</th><td>{html.escape(str(report.profile.get("digest")))}</td></tr>{opts}'
            f"</table><h3>Inputs</h3><table>{inputs}<tr><th>writer</th><td>gbuftools {__version__}</td></tr></table>"
            f'<h3>Rules</h3><p>{html.escape(rules.id)}, digest {html.escape(rules.digest)}, from '
            f'{html.escape(rules.path)}</p><pre id="rules-toml">{html.escape(text)}</pre>')


def html_document(report: Report, *, rules: RuleSet, thumbnails: Sequence[Thumbnail],
                  worst: int = DEFAULT_WORST) -> str:
    """The report as HTML text; every image inline as a data: URI, nothing fetched from elsewhere."""
    names = [t.frame for t in thumbnails]
    title = f"gbuftools report: {report.inputs.get('capture')} ({report.profile.get('id')}, {rules.id})"
    body = {
        "summary": ("Summary", _summary(report)),
        "classes": ("Per-class scores", _img(_plots.iou_bars(report), "IoU and Dice per class")
                    + _img(_plots.precision_recall_bars(report), "precision and recall per class")),
        "frames": ("Per-frame scores", _img(_plots.frame_accuracy(report, names), "per-frame accuracy")
                   + _frames_table(report, names)),
        "confusion": ("Confusion matrix", _img(_plots.confusion_heatmap(report), "confusion matrix")
                      + "<p>Rows are the truth, columns the prediction; each row is normalised to 1 and "
                        "each cell also gives its pixel count.</p>"),
        "worst": ("Worst frames", _worst(thumbnails, worst)),
        "provenance": ("Rules and profile", _provenance(report, rules)),
    }
    sections = "\n".join(f'<section id="{key}"><h2>{html.escape(head)}</h2>\n{content}</section>'
                         for key, (head, content) in body.items())
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">\n<title>{html.escape(title)}</title>\n'
            f"<style>{_CSS}</style></head>\n<body><h1>{html.escape(title)}</h1>\n{sections}\n</body></html>\n")


def refuse_existing(path: Path, *, overwrite: bool) -> None:
    """Fail before any work when ``path`` exists and may not be replaced."""
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path}: exists already; pass --overwrite to replace it")


def write_html_report(report: Report, path: str | Path, *, capture: str | Path, profile: Profile, rules: RuleSet,
                      gt_dir: str | Path | None = None, camera: Mapping[str, float] | None = None,
                      worst: int = DEFAULT_WORST, overwrite: bool = False) -> str | Path:
    """Write the HTML report of an evaluation atomically; ``path`` may be an fsspec URL, where
    it is uploaded whole.

    The ``worst`` frames of lowest pixel accuracy are read and classified again
    (and must score as the report says) to draw their errors; nothing else is re-read.
    """
    if not is_url(path):
        refuse_existing(Path(path), overwrite=overwrite)
    thumbs = worst_thumbnails(report, capture, profile=profile, rules=rules, frames=worst_frames(report, worst),
                              gt_dir=gt_dir, camera=camera)
    doc = html_document(report, rules=rules, thumbnails=thumbs, worst=worst)
    put_bytes(path, doc.encode("utf-8"), what="HTML report", overwrite=overwrite)
    return path


__all__ = ["DEFAULT_WORST", "SECTIONS", "Thumbnail", "html_document", "refuse_existing", "worst_frames",
           "worst_thumbnails", "write_html_report"]
