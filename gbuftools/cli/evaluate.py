"""``gbuf evaluate``: score every frame against ground truth and print or write the report."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from gbuftools._defaults import DEFAULT_BOUNDARY_TOLERANCE
from gbuftools.cli import ExitCode, _render
from gbuftools.cli._options import (
    PathOrUrl,
    camera_option,
    camera_values,
    check_resume,
    exit_for_failed_frames,
    exit_on_signal,
    fail_fast_option,
    gate_values,
    jobs_option,
    json_option,
    junit_option,
    overwrite_option,
    profile_option,
    refuse_jobs_with_scheduler,
    resolve_profile,
    resume_option,
    rules_option,
    scheduler_option,
    url_capture_argument,
    url_gt_dir_option,
)
from gbuftools.cli._progress import frame_bar, frames_in

log = logging.getLogger("gbuftools")


@click.command("evaluate")
@url_capture_argument
@profile_option()
@rules_option
@camera_option
@url_gt_dir_option
@json_option
@click.option("-o", "--output", type=PathOrUrl(dir_okay=False),
              help="Also write the JSON report to this file (or fsspec URL), and record each frame's result in "
                   "<stem>.gbuf-manifest.json beside it, so that --resume can finish a killed run.")
@click.option("--html", "html_path", type=PathOrUrl(dir_okay=False), metavar="PATH_OR_URL",
              help="Also write a self-contained HTML report (tables, charts, worst frames) to this file "
                   "(or fsspec URL).")
@click.option("--worst", type=click.IntRange(min=0), default=6, show_default=True,
              help="How many frames of lowest pixel accuracy the HTML report shows with their errors.")
@click.option("--fail-under", "fail_under_", multiple=True, metavar="METRIC=VALUE",
              help="Exit 1 when METRIC is below VALUE: mean_iou=0.8, pixel_accuracy=0.98, "
                   "class:foliage.iou=0.9, mean_boundary_f=0.9, class:foliage.boundary_f=0.9 (repeatable).")
@click.option("--boundary-tolerance", type=click.IntRange(min=0), default=DEFAULT_BOUNDARY_TOLERANCE,
              show_default=True, metavar="PX",
              help="Boundary F: a boundary pixel matches one of the other map within PX pixels (Euclidean), "
                   "whatever the image size.")
@junit_option
@fail_fast_option
@jobs_option
@scheduler_option
@overwrite_option
@resume_option
@click.pass_context
def command(ctx: click.Context, capture: Path | str, profile: str, options: tuple[str, ...], rules_path: Path,
            camera: tuple[str, ...], gt_dir: Path | str | None, as_json: bool, output: Path | str | None,
            html_path: Path | str | None, worst: int, fail_under_: tuple[str, ...], boundary_tolerance: int,
            junit: Path | str | None, fail_fast: bool, jobs: int | None, scheduler: str | None, overwrite: bool,
            resume: bool) -> None:
    """Pixel accuracy, IoU, Dice, precision, recall and boundary F per frame and in total.

    With --fail-under, exit code 1 when a gate fails (after writing every output). With
    --output, --resume finishes a killed run: frames done and unchanged are taken from the
    report's manifest, and the report equals an uninterrupted run's except its timing fields."""
    import time

    from gbuftools.export.html import refuse_existing, write_html_report
    from gbuftools.gates import fail_under, write_junit
    from gbuftools.pipeline import evaluate_dir, refuse_existing_url, report_manifest, rules_channels, write_report
    from gbuftools.rules import load_rules

    check_resume(resume, overwrite)
    refuse_jobs_with_scheduler(jobs, scheduler)
    if resume and output is None:
        raise click.UsageError("--resume needs --output REPORT.json: the run's manifest is kept beside the report")
    replace = overwrite or resume
    floors = gate_values(fail_under_, "--fail-under")
    prof, rules, cam = resolve_profile(profile, options), load_rules(rules_path), camera_values(camera)
    for path in (p for p in (output, html_path, junit) if p is not None):
        if isinstance(path, Path):
            refuse_existing(path, overwrite=replace)
        else:
            refuse_existing_url(path, overwrite=replace)
    with exit_on_signal(ctx), \
            frame_bar("scored", frames_in(capture, prof, channels=rules_channels(rules, gt_dir=gt_dir))) as progress:
        report = evaluate_dir(capture, profile=prof, rules=rules, gt_dir=gt_dir, camera=cam, progress=progress,
                              boundary_tolerance=boundary_tolerance, fail_fast=fail_fast, jobs=jobs,
                              manifest=report_manifest(output) if output is not None else None,
                              resume=resume, overwrite=overwrite, scheduler=scheduler)
    t0 = time.perf_counter()
    if output is not None:
        write_report(report, output, overwrite=replace)
    if html_path is not None:
        write_html_report(report, html_path, capture=capture, profile=prof, rules=rules, gt_dir=gt_dir,
                          camera=cam, worst=worst, overwrite=replace)
        log.info("wrote the HTML report to %s", html_path)
    results = fail_under(report, floors)
    if junit is not None:
        write_junit(junit, f"evaluate {capture}", results, dict(report.failed), overwrite=replace)
    if output or html_path or junit:
        log.info("wrote the report file(s) in %.3f s", time.perf_counter() - t0)
    if as_json:
        doc = report.to_dict()
        _render.emit_json({**doc, "gates": [g.to_dict() for g in results]} if floors else doc)
    else:
        _render.report(report)
        if results:
            click.echo("")
            _render.gates(results)
    exit_for_failed_frames(ctx, list(report.failed), len(report.failed) + len(report.frames),
                           "scored (the report lists them in failed_frames)")
    if not all(g.passed for g in results):
        ctx.exit(ExitCode.GATE_FAILED)
