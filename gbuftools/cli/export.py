"""``gbuf export``: write a capture's labels as training datasets (ids, voc, cityscapes, coco, yolo-seg …)."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from gbuftools._defaults import DEFAULT_POLYGON_TOLERANCE as DEFAULT_TOLERANCE
from gbuftools._defaults import FORMAT_NAMES, INSTANCE_MODES
from gbuftools.cli._options import (
    PathOrUrl,
    camera_option,
    camera_values,
    exit_for_failed_frames,
    exit_on_signal,
    jobs_option,
    overwrite_option,
    profile_option,
    refuse_jobs_with_scheduler,
    resolve_profile,
    rules_option,
    scheduler_option,
    url_capture_argument,
)

log = logging.getLogger("gbuftools")


def _formats(ctx: click.Context, param: click.Parameter, value: str) -> tuple[str, ...]:
    names = [n.strip() for n in value.split(",") if n.strip()]
    unknown = [n for n in names if n not in FORMAT_NAMES]
    if unknown or not names:
        problem = f"unknown format {unknown[0]!r}" if unknown else "no format given"
        raise click.BadParameter(f"{problem}; formats: {', '.join(FORMAT_NAMES)}")
    return tuple(names)


@click.command("export")
@url_capture_argument
@profile_option()
@rules_option
@camera_option
@click.option("-f", "--format", "formats", required=True, callback=_formats, metavar="FORMAT[,FORMAT...]",
              help=f"Formats to write: {', '.join(FORMAT_NAMES)}.")
@click.option("-o", "--output", required=True, type=PathOrUrl(file_okay=False),
              help="Export folder or fsspec URL (images/, one folder or file per format, classes.json, "
                   "export.json). An export to a URL is staged whole on local disk (TMPDIR must hold it) "
                   "and uploaded when the run ends, export.json last; not with --scheduler.")
@overwrite_option
@click.option("--resume", is_flag=True,
              help="Keep frames an earlier export of the same settings finished; redo the rest.")
@click.option("--instances", type=click.Choice(INSTANCE_MODES), default="auto", show_default=True,
              help="Where instances come from: an id channel, or connected components.")
@click.option("--stuff", default="", metavar="CLASS[,CLASS...]",
              help="Classes exported as regions, without instances (default: every class is a thing).")
@click.option("--polygon-tolerance", type=click.FloatRange(min=0), default=DEFAULT_TOLERANCE, show_default=True,
              help="yolo-seg polygon simplification tolerance in pixels.")
@click.option("--fail-fast", is_flag=True,
              help="Stop at the first frame that fails (exit 3), leaving the export folder as it was, instead "
                   "of exporting the other frames and exiting 5 (--resume then tries the failed ones again).")
@jobs_option
@scheduler_option
@click.pass_context
def command(ctx: click.Context, capture: Path | str, profile: str, options: tuple[str, ...], rules_path: Path,
            camera: tuple[str, ...], formats: tuple[str, ...], output: Path | str, overwrite: bool, resume: bool,
            instances: str, stuff: str, polygon_tolerance: float, fail_fast: bool, jobs: int | None,
            scheduler: str | None) -> None:
    """Label every frame and write it in training-dataset formats, each read back in the tests."""
    from gbuftools.export import export_dir
    from gbuftools.rules import load_rules
    if overwrite and resume:
        raise click.UsageError("--overwrite and --resume exclude each other")
    refuse_jobs_with_scheduler(jobs, scheduler)
    with exit_on_signal(ctx, then="nothing of this run was published: the output is as it was"):
        result = export_dir(capture, output, profile=resolve_profile(profile, options), rules=load_rules(rules_path),
                            formats=formats, camera=camera_values(camera), overwrite=overwrite, resume=resume,
                            instances=instances, stuff=[s.strip() for s in stuff.split(",") if s.strip()],
                            tolerance=polygon_tolerance, progress=lambda f: log.info("exported frame %s", f), jobs=jobs,
                            scheduler=scheduler, fail_fast=fail_fast)
    log.info("exported %d frame(s) (%d kept), %d instance(s) from %s; %d file(s) in %s",
             len(result.redone) + len(result.kept), len(result.kept), result.instances, result.instance_source,
             len(result.files), output)
    exit_for_failed_frames(ctx, list(result.failed), len(result.redone) + len(result.kept) + len(result.failed),
                           "exported")
