"""The HTML report: self-contained, every section present, numbers equal to the Report's, rendered by Chromium."""

from __future__ import annotations

import base64
import io
import json
import math
import os
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gbuftools.cli import cli
from gbuftools.errors import CaptureError, RulesError
from gbuftools.export.html import SECTIONS, worst_frames, worst_thumbnails
from gbuftools.io import read_raw
from gbuftools.metrics import Confusion
from gbuftools.pipeline import evaluate_dir
from gbuftools.profiles import load_profile
from gbuftools.report import Report
from gbuftools.rules import RuleSet, load_rules

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class Page(HTMLParser):
    """Every tag with its attributes, the section ids, and the data-value cells of each table."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.sections: list[str] = []
        self.cells: dict[str, list[list[str | None]]] = {}
        self.pre: list[str] = []
        self._table: str | None = None
        self._in_pre = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "section":
            self.sections.append(a["id"] or "")
        elif tag == "table":
            self._table = a.get("id") or f"table{len(self.cells)}"
            self.cells[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.cells[self._table].append([])
        elif tag == "td" and self._table is not None and "data-value" in a:
            self.cells[self._table][-1].append(a["data-value"])
        elif tag == "pre":
            self._in_pre = True

    def handle_endtag(self, tag: str) -> None:
        if tag == "table":
            self._table = None
        elif tag == "pre":
            self._in_pre = False

    def handle_data(self, data: str) -> None:
        if self._in_pre:
            self.pre.append(data)


@pytest.fixture(scope="module")
def report_html(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("html") / "report.html"
    result = CliRunner().invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                                      "--json", "--html", str(out), "--worst", "2"])
    assert result.exit_code == 0, result.stderr
    return out, result.stdout


def parsed(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def value(cell: str | None) -> float | None:
    return None if cell == "null" else float(cell)  # type: ignore[arg-type]


def same(a: float | None, b: float | None) -> bool:
    if a is None or b is None or (isinstance(b, float) and math.isnan(b)):
        return a is None and (b is None or math.isnan(b))
    return a == b


def test_the_report_is_self_contained_and_has_every_section(report_html: tuple[Path, str]) -> None:
    path, _ = report_html
    page = parsed(path)
    assert page.sections == list(SECTIONS)
    text = path.read_text(encoding="utf-8")
    assert "http://" not in text and "https://" not in text and "url(" not in text
    assert not [t for t, _ in page.tags if t in ("script", "link", "iframe", "object")]
    images = [a for t, a in page.tags if t == "img"]
    # Two bar charts, the per-frame plot, the heat map and the two worst frames.
    assert len(images) == 6
    import matplotlib.image as mpimg

    for attrs in images:
        src = attrs["src"] or ""
        assert src.startswith("data:image/png;base64,")
        png = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert png.startswith(PNG_SIGNATURE)
        pixels = mpimg.imread(io.BytesIO(png), format="png")
        assert pixels.ndim == 3 and pixels.shape[0] > 50 and pixels.shape[1] > 50
        assert np.ptp(pixels[..., :3]) > 0.5  # a drawing, not a blank image
    hrefs = [a.get("href") for _, a in page.tags if a.get("href")]
    assert hrefs == []


def test_summary_numbers_are_the_reports(report_html: tuple[Path, str]) -> None:
    path, stdout = report_html
    page = parsed(path)
    report = Report.from_dict(json.loads(stdout))
    s = report.summary()
    totals = [value(row[0]) for row in page.cells["totals"]]
    assert same(totals[0], s["pixel_accuracy"]) and same(totals[1], s["mean_iou"])
    assert totals[2:5] == [s["pixels"], s["ignored_pixels"], len(report.frames)]
    assert same(totals[5], s["mean_boundary_f"]) and len(totals) == 6
    rows = [r for r in page.cells["per-class"] if r]
    assert len(rows) == len(s["classes"])
    for row, c in zip(rows, s["classes"].values(), strict=True):
        expected = [c["id"], c["iou"], c["dice"], c["precision"], c["recall"], c["boundary_f"], c["tp"], c["fp"],
                    c["fn"]]
        assert all(same(value(got), want) for got, want in zip(row, expected, strict=True)), (row, expected)
    frames = [r for r in page.cells["per-frame"] if r]
    for row, f in zip(frames, report.frames, strict=True):
        assert same(value(row[0]), f.confusion.pixel_accuracy)
        assert same(value(row[1]), f.confusion.mean_iou(report.scored))
    assert "".join(page.pre) == RULES.read_text()


def test_worst_frames_are_the_lowest_accuracies_and_thumbnails_show_their_errors() -> None:
    profile, rules = load_profile("unreal-gbuffer"), load_rules(RULES)
    report = evaluate_dir(GBUFFER, profile=profile, rules=rules)
    accuracy = {f.frame: f.confusion.pixel_accuracy for f in report.frames}
    worst = worst_frames(report, 2)
    assert worst == sorted(accuracy, key=accuracy.get)[:2]  # type: ignore[arg-type]
    assert worst_frames(report, 10) == sorted(accuracy, key=accuracy.get)  # type: ignore[arg-type]
    (thumb,) = worst_thumbnails(report, GBUFFER, profile=profile, rules=rules, frames=worst[:1])
    conf = next(f.confusion for f in report.frames if f.frame == worst[0])
    assert thumb.false_positives == int(conf.counts[0, 1:].sum())
    assert thumb.false_negatives == int(conf.counts[1:, 0].sum())
    assert thumb.wrong_class == int(conf.counts[1:, 1:].sum() - np.trace(conf.counts[1:, 1:]))
    assert thumb.png.startswith(PNG_SIGNATURE)


def test_a_report_that_does_not_match_the_capture_is_refused() -> None:
    profile, rules = load_profile("unreal-gbuffer"), load_rules(RULES)
    report = evaluate_dir(GBUFFER, profile=profile, rules=rules)
    first = report.frames[0]
    bumped = Confusion(first.confusion.counts + np.eye(4, dtype=np.int64), first.confusion.names)
    changed = replace(report, frames=(replace(first, confusion=bumped), *report.frames[1:]))
    with pytest.raises(CaptureError, match=f"frame {first.frame} scores differently"):
        worst_thumbnails(changed, GBUFFER, profile=profile, rules=rules, frames=[first.frame])
    other = load_rules(ROOT / "examples" / "rules" / "cross_engine.toml")
    with pytest.raises(RulesError, match="differ from those the report was made with"):
        worst_thumbnails(report, GBUFFER, profile=profile, rules=other, frames=[first.frame])


def _error_blocks(conf: Confusion) -> tuple[int, int, int]:
    c = conf.counts
    return int(c[0, 1:].sum()), int(c[1:, 0].sum()), int(c[1:, 1:].sum() - np.trace(c[1:, 1:]))


def test_undefined_scores_read_n_a_and_unscored_classes_are_ignored_pixels(tmp_path: Path) -> None:
    rules_path = tmp_path / "r.toml"
    crate = 'name = "crate"\nid = 3'
    water = '\n[[classes]]\nname = "water"\nid = 9\nboxes = [{ metallic = [0.2, 0.3], roughness = [0.0, 0.01] }]\n'
    rules_path.write_text(RULES.read_text().replace(crate, crate + "\nignore_in_eval = true") + water)
    out = tmp_path / "r.html"
    result = CliRunner().invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(rules_path),
                                      "--html", str(out), "--worst", "1"])
    assert result.exit_code == 0, result.stderr
    page = parsed(out)
    rows = {name: row for name, row in zip(("foliage", "metal", "crate", "water"),
                                           [r for r in page.cells["per-class"] if r], strict=True)}
    assert rows["water"][1:5] == ["null", "null", "null", "null"]
    assert "crate (not scored)" in out.read_text()
    profile, rules = load_profile("unreal-gbuffer"), load_rules(rules_path)
    report = evaluate_dir(GBUFFER, profile=profile, rules=rules)
    (name,) = worst_frames(report, 1)
    (thumb,) = worst_thumbnails(report, GBUFFER, profile=profile, rules=rules, frames=[name])
    conf = next(f.confusion for f in report.frames if f.frame == name)
    assert conf.ignored > 0
    assert (thumb.false_positives, thumb.false_negatives, thumb.wrong_class) == _error_blocks(conf)


def test_a_report_scored_against_label_images_draws_their_errors(
        tmp_path: Path, stencil_labels: Callable[[RuleSet, int | None], Path]) -> None:
    rules_path = tmp_path / "r.toml"
    rules_path.write_text(RULES.read_text().replace('id = "sample-scene"', 'id = "ignoring"\nignore_id = 999'))
    rules = load_rules(rules_path)
    gt = stencil_labels(rules, 999)
    out = tmp_path / "r.html"
    result = CliRunner().invoke(cli, ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(rules_path),
                                      "--gt-dir", str(gt), "--html", str(out)])
    assert result.exit_code == 0, result.stderr
    assert parsed(out).sections == list(SECTIONS)
    profile = load_profile("unreal-gbuffer")
    report = evaluate_dir(GBUFFER, profile=profile, rules=rules, gt_dir=gt)
    thumbs = worst_thumbnails(report, GBUFFER, profile=profile, rules=rules, gt_dir=gt,
                              frames=worst_frames(report, 3))
    for thumb, f in zip(thumbs, sorted(report.frames, key=lambda f: f.confusion.pixel_accuracy), strict=True):
        assert thumb.frame == f.frame
        assert (thumb.false_positives, thumb.false_negatives, thumb.wrong_class) == _error_blocks(f.confusion)


def test_an_existing_report_is_kept_and_refused_before_any_work(tmp_path: Path) -> None:
    out = tmp_path / "report.html"
    out.write_text("keep me")
    base = ["evaluate", str(tmp_path / "no-such-capture"), "-p", "unreal-gbuffer", "-r", str(RULES),
            "--html", str(out)]
    result = CliRunner().invoke(cli, base)
    # The missing capture would be exit 3 too; the message shows the refusal came first.
    assert result.exit_code == 3 and "--overwrite" in result.stderr and out.read_text() == "keep me"


def _chromium() -> str | None:
    return next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")) if p),
                None)


def test_chromium_renders_the_report(report_html: tuple[Path, str], tmp_path: Path) -> None:
    binary = _chromium()
    if binary is None:
        pytest.skip("no chromium binary on PATH (Debian: apt-get install chromium); the HTML checks above still ran")
    path, _ = report_html
    shot = tmp_path / "shot.png"
    cmd = [binary, "--headless", "--disable-gpu", "--no-sandbox", "--hide-scrollbars",
           f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1200,2400",
           path.as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False,
                          env={**os.environ, "HOME": str(tmp_path)})
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-2000:]
    data, _ = read_raw(shot)
    rgb = np.stack([data[c] for c in ("R", "G", "B")], axis=-1)
    assert rgb.shape[:2] == (2400, 1200)
    colours = np.unique(rgb.reshape(-1, 3), axis=0)
    assert len(colours) > 200, f"the screenshot has only {len(colours)} colours"
    # The page is drawn: the first 2400 px hold text and charts, not a blank page.
    assert (rgb.min(axis=-1) < 128).mean() > 0.01
