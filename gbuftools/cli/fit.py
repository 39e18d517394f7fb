"""``gbuf fit``: learn rule boxes from labelled frames and write a rules file with train and held-out scores."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from gbuftools.cli import _render
from gbuftools.cli._options import (
    LocalPath,
    camera_option,
    camera_values,
    capture_argument,
    exit_for_failed_frames,
    jobs_option,
    json_option,
    overwrite_option,
    profile_option,
    refuse_jobs_with_scheduler,
    resolve_profile,
    scheduler_option,
)
from gbuftools.errors import FitError, OutputExistsError

log = logging.getLogger("gbuftools")


def _parse(spec_classes: tuple[str, ...], channels: str, gt: str | None, profile: object) -> tuple[list, tuple]:
    from gbuftools.fit.sampling import check_channels, check_classes, parse_class

    try:
        classes = [parse_class(s) for s in spec_classes]
        check_classes(classes, gt=gt)
    except FitError as err:
        raise click.BadParameter(str(err), param_hint="--class") from None
    try:
        refs = check_channels(profile, [c.strip() for c in channels.split(",") if c.strip()])  # type: ignore[arg-type]
    except FitError as err:
        raise click.BadParameter(str(err), param_hint="--channels") from None
    return classes, refs


@click.command("fit")
@capture_argument
@profile_option()
@camera_option
@click.option("--gt", type=click.Choice(["stencil", "object_id", "material_id"]),
              help="Integer channel of the capture holding the truth.")
@click.option("--gt-dir", type=LocalPath("the ground-truth folder", file_okay=False),
              help="Folder of label images <frame>.png holding class ids (instead of --gt).")
@click.option("--class", "spec_classes", multiple=True, required=True, metavar="NAME=VALUES",
              help="A class and its truth values, e.g. foliage=1,2 or crate=4-6 (repeatable; order = priority).")
@click.option("--channels", default="roughness,metallic,specular", show_default=True,
              help="Channels the boxes may bound: scalars or components (base_color.g, normal.z, depth).")
@click.option("--max-boxes", type=click.IntRange(1, 64), default=4, show_default=True,
              help="At most this many boxes per class.")
@click.option("--min-precision", type=click.FloatRange(0, 1, min_open=True), default=0.95, show_default=True,
              help="Each box (and the union) must be at least this precise on the training pixels.")
@click.option("--holdout", type=click.FloatRange(0, 1, max_open=True), default=0.25, show_default=True,
              help="Fraction of whole frames held out for validation (at least one when there are two or more).")
@click.option("--holdout-frames", metavar="PATTERN", help="Hold out the frames whose id matches (fnmatch).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of holdout choice, sampling and trees.")
@click.option("--max-samples", type=click.IntRange(100), default=200_000, show_default=True,
              help="Pixels sampled in all, split over training frames and classes.")
@click.option("--single-box", is_flag=True, help="Fit the best single box per class instead (a baseline).")
@click.option("-o", "--output", type=LocalPath("the rules file", dir_okay=False), required=True,
              help="Rules TOML file to write.")
@overwrite_option
@json_option
@click.option("--fail-fast", is_flag=True,
              help="Stop at the first frame that cannot be read (exit 3) instead of leaving it out of the fit "
                   "and the scores, naming it, and exiting 5 once the rules are written.")
@jobs_option
@scheduler_option
@click.pass_context
def command(ctx: click.Context, capture: Path, profile: str, options: tuple[str, ...], camera: tuple[str, ...],
            gt: str | None, gt_dir: Path | None, spec_classes: tuple[str, ...], channels: str, max_boxes: int,
            min_precision: float, holdout: float, holdout_frames: str | None, seed: int, max_samples: int,
            single_box: bool, output: Path, overwrite: bool, as_json: bool, fail_fast: bool, jobs: int | None,
            scheduler: str | None) -> None:
    """Learn each class as a union of boxes from labelled frames; print train and held-out scores."""
    from gbuftools.fit import fit_rules, score_lines, write_rules

    if (gt is None) == (gt_dir is None):
        raise click.UsageError("give the truth as --gt CHANNEL or --gt-dir DIR (exactly one)")
    refuse_jobs_with_scheduler(jobs, scheduler)
    if output.exists() and not overwrite:
        # Checked before the fit too, so a refused run costs nothing.
        raise OutputExistsError(f"{output}: exists already; pass --overwrite to replace it")
    prof = resolve_profile(profile, options)
    classes, refs = _parse(spec_classes, channels, gt, prof)
    result = fit_rules(capture, profile=prof, classes=classes, gt=gt, gt_dir=gt_dir, channels=refs,
                       max_boxes=max_boxes, min_precision=min_precision, holdout=holdout,
                       holdout_frames=holdout_frames, seed=seed, max_samples=max_samples,
                       method="single-box" if single_box else "tree", camera=camera_values(camera),
                       rules_id=output.stem, rules_path=str(output), progress=log.info, jobs=jobs,
                       scheduler=scheduler, fail_fast=fail_fast)
    write_rules(output, result.text, overwrite=overwrite)
    total = len(result.train_frames) + len(result.held_out_frames) + len(result.failed)
    if as_json:
        _render.emit_json({"output": str(output), **result.summary()})
        exit_for_failed_frames(ctx, list(result.failed), total, "fitted and scored")
        return
    click.echo(f"training frames ({len(result.train_frames)}): {', '.join(result.train_frames)}")
    click.echo(f"held-out frames ({len(result.held_out_frames)}): {', '.join(result.held_out_frames) or 'none'}")
    for line in score_lines(result.scores, result.rules):
        click.echo(line)
    for note in result.notes:
        click.echo(f"note: {note}")
    boxes = ", ".join(f"{name} {len(cf.boxes)}" for name, cf in result.class_fits.items())
    click.echo(f"wrote {output} (boxes: {boxes}; {result.seconds['total']:.2f} s)")
    exit_for_failed_frames(ctx, list(result.failed), total, "fitted and scored")
