"""Contact sheets: per frame a row of base colour, chosen channels, the mask overlay and its error pixels."""

from __future__ import annotations

import fnmatch
import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gbuftools._defaults import DEFAULT_PER_SHEET, DEFAULT_TILE_WIDTH
from gbuftools._typing import AnyArray, IndexArray
from gbuftools.channels import get_channel
from gbuftools.classify import LabelMap, classify, ignore_in_eval
from gbuftools.errors import CaptureError, OutputError, OutputExistsError
from gbuftools.frame import Frame
from gbuftools.io import write_image
from gbuftools.io.capture import FrameFiles
from gbuftools.overlay import preview
from gbuftools.pipeline import (
    Capture,
    open_capture,
    rules_channels,
    score_frame,
    staged_output,
)
from gbuftools.pipeline import frame_truth as pipeline_truth
from gbuftools.profiles import OPS, Profile
from gbuftools.rules import RuleSet

log = logging.getLogger("gbuftools")

Color = tuple[int, int, int]

# Error codes of an error image, and the colours they are drawn in (sRGB bytes).
CORRECT, FALSE_POSITIVE, FALSE_NEGATIVE, WRONG_CLASS, IGNORED = range(5)
FP_COLOR = (255, 0, 255)       # magenta: a class was predicted where the truth is unlabelled
FN_COLOR = (0, 255, 255)       # cyan: the truth is a class, nothing was predicted
WRONG_COLOR = (255, 255, 0)    # yellow: one class predicted, another true (an FP of one, an FN of the other)
IGNORED_COLOR = (24, 24, 24)   # near-black: truth ignored (ignore_id, ignore_in_eval), not scored
NO_DATA_COLOR = (40, 40, 90)   # dark blue: a non-finite value (depth of the sky) in a channel tile
ERROR_LEGEND: tuple[tuple[str, Color], ...] = (
    ("false positive", FP_COLOR), ("false negative", FN_COLOR), ("wrong class", WRONG_COLOR),
    ("ignored", IGNORED_COLOR))

_TITLE_H, _CAPTION_H, _GAP, _LEGEND_LINE = 22, 14, 6, 18
_CHAR_W = 6.2  # average advance of DejaVu Sans at 8 pt, 100 dpi, to size the frame-id column


def class_index(label_map: LabelMap, rules: RuleSet) -> IndexArray:
    """Class indices (0 = unlabelled, k = the rules' k-th class) of a label map's class ids."""
    ids = np.array([0, *(c.id for c in rules.classes)], dtype=np.int64)
    order = np.argsort(ids)
    pos = np.searchsorted(ids[order], label_map.labels.astype(np.int64))
    return order[np.clip(pos, 0, ids.size - 1)].astype(np.int32)


def frame_truth(frame: Frame, rules: RuleSet, gt_dir: Path | None) -> IndexArray:
    """Truth class indices as the evaluation scores them: -1 where ignored, ``ignore_in_eval`` included."""
    return ignore_in_eval(pipeline_truth(frame, rules, gt_dir), rules)


def error_codes(pred: IndexArray, truth: IndexArray) -> AnyArray:
    """Per-pixel error code (CORRECT, FALSE_POSITIVE, …) of predicted against true class indices."""
    codes = np.full(pred.shape, CORRECT, dtype=np.uint8)
    wrong = pred != truth
    codes[wrong & (truth == 0)] = FALSE_POSITIVE
    codes[wrong & (pred == 0) & (truth > 0)] = FALSE_NEGATIVE
    codes[wrong & (pred > 0) & (truth > 0)] = WRONG_CLASS
    codes[truth < 0] = IGNORED
    return codes


def _srgb(linear: AnyArray) -> AnyArray:
    """Linear [0, 1] colours as sRGB bytes, through the same op the profiles decode with."""
    encoded = OPS["srgb_to_linear"].encode(np.clip(linear, 0, 1).astype(np.float32), {})
    return np.floor(np.clip(encoded, 0, 1) * 255 + 0.5).astype(np.uint8)


def _grey(unit: AnyArray) -> AnyArray:
    return np.repeat((np.floor(np.clip(unit, 0, 1) * 255 + 0.5).astype(np.uint8))[..., None], 3, axis=-1)


def base_tile(frame: Frame) -> AnyArray:
    """The frame's base colour for display (sRGB), mid-grey where the profile has none."""
    if "base_color" not in frame.channels:
        return np.full((*frame.size, 3), 128, np.uint8)
    return _srgb(frame.channels["base_color"])


def error_tile(frame: Frame, codes: AnyArray) -> AnyArray:
    """Error pixels in their colours over the base colour's luminance, dimmed to [64, 191]."""
    base = base_tile(frame).astype(np.float32)
    luma = 0.2126 * base[..., 0] + 0.7152 * base[..., 1] + 0.0722 * base[..., 2]
    dim = np.floor(64 + 0.5 * luma + 0.5).astype(np.uint8)
    img = np.repeat(dim[..., None], 3, axis=-1)
    for code, color in ((FALSE_POSITIVE, FP_COLOR), (FALSE_NEGATIVE, FN_COLOR), (WRONG_CLASS, WRONG_COLOR),
                        (IGNORED, IGNORED_COLOR)):
        img[codes == code] = color
    return img


def _id_colors(values: AnyArray) -> AnyArray:
    """A fixed colour per integer id (0 black), so equal ids look equal across frames and tiles."""
    v = values.astype(np.uint64)
    h = (v * np.uint64(2654435761)) & np.uint64(0xFFFFFFFF)
    rgb = np.stack([(h >> np.uint64(s)) & np.uint64(0xFF) for s in (0, 8, 16)], axis=-1).astype(np.uint8)
    rgb = rgb // 2 + 96
    rgb[values == 0] = 0
    return rgb


def channel_tile(frame: Frame, ref: str) -> tuple[AnyArray, str]:
    """A channel (or ``name.component``) for display, and a caption saying how values map to grey.

    A bounded channel is drawn over its canonical range, depth as nearest depth /
    depth, another channel unbounded on a side (emissive, velocity) over the range
    of its finite values on valid pixels of this frame, which the caption gives.
    Colour channels are shown as sRGB, other vectors component by component as red,
    green, blue; integer ids get a fixed colour per id; non-finite values are dark blue.
    """
    name, _, comp = ref.partition(".")
    spec = get_channel(name)
    frame.require(name)
    data = frame.channels[name]
    if comp:
        data = data[..., spec.component_names.index(comp)]
    if spec.is_integer:
        return _id_colors(data), f"ids ({np.unique(data).size} distinct)"
    values = data.astype(np.float32)
    finite = np.isfinite(values)
    if values.ndim == 3 and "color" in name and math.isfinite(spec.hi):
        img, caption = _srgb(values), "sRGB"
    elif name == "depth":
        # Depth spans orders of magnitude (a sky, a far ground): linear grey would be
        # black but for the horizon, so it is drawn as nearest depth / depth.
        sel = values[finite & frame.valid & (values > 0)]
        near = float(sel.min()) if sel.size else 1.0
        img = _grey(np.where(finite & (values > 0), near / np.where(values > 0, values, 1.0), 0.0))
        caption = f"nearest/depth, nearest {near:.4g}"
    else:
        lo, hi = spec.lo, spec.hi
        if not (math.isfinite(lo) and math.isfinite(hi)):
            sel = values[finite & (frame.valid if values.ndim == 2 else frame.valid[..., None])]
            lo = lo if math.isfinite(lo) else float(sel.min()) if sel.size else 0.0
            hi = hi if math.isfinite(hi) else float(sel.max()) if sel.size else 1.0
            caption = f"[{lo:.4g}, {hi:.4g}] frame range"
        else:
            caption = f"[{lo:g}, {hi:g}]"
        unit = np.where(finite, (values - lo) / (hi - lo if hi > lo else 1.0), 0.0)
        if unit.ndim == 2:
            img = _grey(unit)
        else:
            planes = np.zeros((*frame.size, 3), np.float32)
            planes[..., :unit.shape[-1]] = unit[..., :3]
            img = np.floor(np.clip(planes, 0, 1) * 255 + 0.5).astype(np.uint8)
            caption += " as " + "rgb"[: unit.shape[-1]]
    bad = ~finite if finite.ndim == 2 else ~finite.all(axis=-1)
    img[bad] = NO_DATA_COLOR
    return img, caption


@dataclass(frozen=True, slots=True)
class SheetRow:
    """One frame's tiles (already reduced to the sheet's resolution) and their captions."""

    frame_id: str
    tiles: tuple[AnyArray, ...]
    captions: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class SheetLayout:
    """Where every tile of a rendered sheet is, so a reader can find a tile's pixels."""

    width: int
    height: int
    columns: tuple[str, ...]
    frames: tuple[str, ...]
    boxes: tuple[tuple[tuple[int, int, int, int], ...], ...]  # per row, per column: y0, x0, y1, x1

    def tile(self, image: AnyArray, frame: str, column: str) -> AnyArray:
        y0, x0, y1, x1 = self.boxes[self.frames.index(frame)][self.columns.index(column)]
        return image[y0:y1, x0:x1]


def stride_for(width: int, tile_width: int) -> int:
    """The integer step that brings a frame to at most ``tile_width`` pixels across (nearest sampling)."""
    return max(1, math.ceil(width / max(1, tile_width)))


def columns_for(channels: Sequence[str], *, with_errors: bool) -> tuple[str, ...]:
    return ("base colour", *channels, "mask", *(("errors",) if with_errors else ()))


def build_row(frame: Frame, label_map: LabelMap, rules: RuleSet, channels: Sequence[str], *,
              truth: IndexArray | None, stride: int) -> SheetRow:
    """The tiles of one frame: base colour, each channel, the mask overlay, and errors when truth is given.

    Tiles are subsampled by taking every ``stride``-th pixel, never filtered, so
    an error pixel in a tile is an error pixel of the frame.
    """
    tiles = [base_tile(frame)]
    captions = ["sRGB"]
    for ref in channels:
        img, caption = channel_tile(frame, ref)
        tiles.append(img)
        captions.append(caption)
    tiles.append(preview(frame, label_map, rules))
    captions.append("class colours")
    if truth is not None:
        codes = error_codes(class_index(label_map, rules), truth)
        tiles.append(error_tile(frame, codes))
        counts = np.bincount(codes.ravel(), minlength=5)
        captions.append(f"FP {counts[FALSE_POSITIVE]}  FN {counts[FALSE_NEGATIVE]}  wrong {counts[WRONG_CLASS]}")
    return SheetRow(frame.id, tuple(np.ascontiguousarray(t[::stride, ::stride]) for t in tiles), tuple(captions))


def _legend_items(rules: RuleSet, with_errors: bool) -> list[tuple[str, Color]]:
    classes: list[tuple[str, Color]] = [(c.name, (c.color[0], c.color[1], c.color[2])) for c in rules.classes]
    return [*(ERROR_LEGEND if with_errors else ()), *classes]


def render_sheet(rows: Sequence[SheetRow], columns: Sequence[str], *,
                 legend: Sequence[tuple[str, Color]] = ()) -> tuple[AnyArray, SheetLayout]:
    """Compose rows into one RGB image with column titles, frame ids, captions and a colour legend.

    Tiles are pasted pixel for pixel; matplotlib (Agg) only draws the text in the
    margins, so the tiles in the image are exactly the tiles given.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cell_h = max(t.shape[0] for r in rows for t in r.tiles)
    cell_w = max(t.shape[1] for r in rows for t in r.tiles)
    label_w = int(min(220, max(80, _CHAR_W * max(len(r.frame_id) for r in rows) + 16)))
    width = label_w + len(columns) * (cell_w + _GAP) + _GAP
    row_h = cell_h + _CAPTION_H + _GAP
    legend_lines = _legend_layout(legend, width)
    height = _TITLE_H + len(rows) * row_h + len(legend_lines) * _LEGEND_LINE + _GAP
    canvas = np.full((height, width, 3), 255, np.uint8)
    texts: list[tuple[float, float, str, dict[str, object]]] = []
    for c, title in enumerate(columns):
        texts.append((label_w + c * (cell_w + _GAP) + cell_w / 2, _TITLE_H / 2, title,
                      {"ha": "center", "fontsize": 9, "weight": "bold"}))
    boxes = []
    for r, row in enumerate(rows):
        y0 = _TITLE_H + r * row_h
        texts.append((6, y0 + cell_h / 2, row.frame_id, {"ha": "left", "fontsize": 8}))
        row_boxes = []
        for c, (tile, caption) in enumerate(zip(row.tiles, row.captions, strict=True)):
            x0 = label_w + c * (cell_w + _GAP)
            h, w = tile.shape[:2]
            canvas[y0:y0 + h, x0:x0 + w] = tile
            row_boxes.append((y0, x0, y0 + h, x0 + w))
            texts.append((x0 + w / 2, y0 + h + _CAPTION_H / 2, caption, {"ha": "center", "fontsize": 7}))
        boxes.append(tuple(row_boxes))
    y = _TITLE_H + len(rows) * row_h
    for line in legend_lines:
        for x, text, color in line:
            canvas[y + 3:y + _LEGEND_LINE - 3, x:x + 12] = color
            texts.append((x + 16, y + _LEGEND_LINE / 2, text, {"ha": "left", "fontsize": 8}))
        y += _LEGEND_LINE
    fig = Figure(figsize=(width / 100, height / 100), dpi=100, facecolor="white")
    FigureCanvasAgg(fig)
    fig.figimage(canvas, xo=0, yo=0, origin="upper")
    for x, ty, text, style in texts:
        fig.text(x / width, 1 - ty / height, text, va="center", **style)  # type: ignore[arg-type]
    fig.canvas.draw()
    image = np.array(np.asarray(fig.canvas.buffer_rgba())[..., :3])  # type: ignore[attr-defined]
    layout = SheetLayout(width, height, tuple(columns), tuple(r.frame_id for r in rows), tuple(boxes))
    return image, layout


def _legend_layout(items: Sequence[tuple[str, Color]], width: int) -> list[list[tuple[int, str, Color]]]:
    lines: list[list[tuple[int, str, Color]]] = []
    x = width
    for text, color in items:
        advance = int(16 + _CHAR_W * len(text) + 18)
        if x + advance > width - _GAP or not lines:
            lines.append([])
            x = _GAP + 6
        lines[-1].append((x, text, color))
        x += advance
    return lines


def select_frames(frames: Sequence[FrameFiles], spec: int | str | None) -> list[FrameFiles]:
    """The first ``spec`` frames (an int), or those whose ids match comma-separated fnmatch patterns."""
    if spec is None:
        return list(frames)
    if isinstance(spec, int):
        if spec < 1:
            raise ValueError(f"--frames: expected a number of frames >= 1, found {spec}")
        return list(frames[:spec])
    patterns = [p.strip() for p in spec.split(",") if p.strip()]
    unmatched = [p for p in patterns if not any(fnmatch.fnmatchcase(f.frame_id, p) for f in frames)]
    if unmatched or not patterns:
        ids = ", ".join(f.frame_id for f in frames[:8]) + (" …" if len(frames) > 8 else "")
        raise CaptureError(f"--frames {spec!r}: pattern(s) {', '.join(map(repr, unmatched)) or '(none)'} "
                           f"match no frame id; frames are: {ids}")
    return [f for f in frames if any(fnmatch.fnmatchcase(f.frame_id, p) for p in patterns)]


@dataclass(frozen=True, slots=True)
class PreviewJob:
    """An opened capture and what to draw of it: channels, truth source, tile resolution."""

    capture: Capture
    rules: RuleSet
    channels: tuple[str, ...]
    gt_dir: Path | None
    with_truth: bool
    tile_width: int

    def row(self, frame: FrameFiles) -> SheetRow:
        if self.with_truth:
            decoded, label_map, _ = score_frame(self.capture, frame, self.rules, gt_dir=self.gt_dir)
            truth = frame_truth(decoded, self.rules, self.gt_dir)
        else:
            decoded = self.capture.read(frame)
            label_map, _ = classify(decoded, self.rules)
            truth = None
        return build_row(decoded, label_map, self.rules, self.channels, truth=truth,
                         stride=stride_for(decoded.size[1], self.tile_width))

    @property
    def columns(self) -> tuple[str, ...]:
        return columns_for(self.channels, with_errors=self.with_truth)

    def sheet(self, frames: Iterable[FrameFiles], progress: Callable[[str], None] | None = None,
              *, legend: bool = True) -> tuple[AnyArray, SheetLayout]:
        rows = []
        for frame in frames:
            rows.append(self.row(frame))
            if progress:
                progress(frame.frame_id)
        return render_sheet(rows, self.columns,
                            legend=_legend_items(self.rules, self.with_truth) if legend else ())


def open_preview(path: str | Path, *, profile: Profile, rules: RuleSet, gt_dir: str | Path | None = None,
                 channels: Sequence[str] | None = None, tile_width: int = DEFAULT_TILE_WIDTH,
                 camera: dict[str, float] | None = None) -> PreviewJob:
    """Open a capture for contact sheets; truth is used when ``gt_dir`` is given or the rules' truth
    channel is one the profile decodes."""
    gt = Path(gt_dir) if gt_dir is not None else None
    if gt is not None and not gt.is_dir():
        raise CaptureError(f"{gt}: ground-truth folder not found")
    refs = tuple(channels) if channels is not None else rules.channels
    for ref in refs:
        name, _, comp = ref.partition(".")
        spec = get_channel(name)
        if comp and comp not in spec.component_names:
            raise KeyError(f"{ref!r}: channel {name!r} has components {', '.join(spec.component_names) or 'none'}")
    with_truth = gt is not None or (rules.ground_truth is not None
                                    and rules.ground_truth.channel in profile.decodable)
    if gt is None and rules.ground_truth is not None and not with_truth:
        log.info("profile %s does not decode the truth channel %s: no error column",
                 profile.id, rules.ground_truth.channel)
    wanted = [*(r.partition(".")[0] for r in refs),
              *(rules_channels(rules, gt_dir=gt) if with_truth else rules.channels)]
    if "base_color" in profile.decodable:
        wanted.append("base_color")
    cap = open_capture(path, profile, channels=list(dict.fromkeys(wanted)), camera=camera)
    return PreviewJob(cap, rules, refs, gt, with_truth, tile_width)


def write_sheets(job: PreviewJob, frames: Sequence[FrameFiles], out: str | Path, *, per_sheet: int | None = None,
                 overwrite: bool = False, progress: Callable[[str], None] | None = None) -> list[Path]:
    """Draw ``frames`` of an opened job into ``out``: one ``.png`` sheet, or a folder of sheets.

    A folder gets ``sheet-0001.png``, ``sheet-0002.png`` … of ``per_sheet`` frames
    each (default 8), moved into place together once all are drawn; a single sheet
    is written to a temporary file and renamed. Neither replaces a file without ``overwrite``.
    """
    out = Path(out)
    if out.suffix.lower() == ".png":
        if per_sheet is not None:
            raise ValueError(f"{out}: one sheet is written to a .png path; per_sheet needs an output folder")
        if out.exists() and not overwrite:
            raise OutputExistsError(f"{out}: exists already; pass --overwrite to replace it")
        image, _ = job.sheet(frames, progress)
        try:
            write_image(out, image)
        except OSError as err:
            raise OutputError(f"{out}: cannot write the contact sheet: {err}") from err
        return [out]
    n = per_sheet or DEFAULT_PER_SHEET
    if n < 1:
        raise ValueError(f"per_sheet: expected at least 1 frame per sheet, found {n}")
    chunks = [frames[i:i + n] for i in range(0, len(frames), n)]
    names = [f"sheet-{i + 1:04d}.png" for i in range(len(chunks))]
    with staged_output(out, names, overwrite=overwrite) as staging:
        for name, chunk in zip(names, chunks, strict=True):
            image, _ = job.sheet(chunk, progress)
            write_image(staging / name, image)
    return [out / name for name in names]


def preview_dir(path: str | Path, out: str | Path, *, profile: Profile, rules: RuleSet,
                gt_dir: str | Path | None = None, frames: int | str | None = None,
                channels: Sequence[str] | None = None, per_sheet: int | None = None,
                tile_width: int = DEFAULT_TILE_WIDTH, camera: dict[str, float] | None = None,
                overwrite: bool = False, progress: Callable[[str], None] | None = None) -> list[Path]:
    """Write contact sheets of a capture's frames (``frames``: the first N, or id patterns; see
    :func:`select_frames`) to ``out`` (see :func:`write_sheets`)."""
    job = open_preview(path, profile=profile, rules=rules, gt_dir=gt_dir, channels=channels,
                       tile_width=tile_width, camera=camera)
    return write_sheets(job, select_frames(job.capture.frames, frames), out, per_sheet=per_sheet,
                        overwrite=overwrite, progress=progress)


__all__ = [
    "ERROR_LEGEND", "FN_COLOR", "FP_COLOR", "IGNORED_COLOR", "WRONG_COLOR", "PreviewJob", "SheetLayout",
    "SheetRow", "build_row", "channel_tile", "class_index", "error_codes", "error_tile", "frame_truth",
    "open_preview", "preview_dir", "render_sheet", "select_frames", "write_sheets",
]
