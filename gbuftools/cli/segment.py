"""``gbuf segment``: write 16-bit label maps, previews and classes.json for a capture."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from gbuftools.cli._options import (
    PathOrUrl,
    camera_option,
    camera_values,
    check_resume,
    exit_for_failed_frames,
    exit_on_signal,
    fail_fast_option,
    jobs_option,
    overwrite_option,
    profile_option,
    refuse_jobs_with_scheduler,
    resolve_profile,
    resume_option,
    rules_option,
    scheduler_option,
    url_capture_argument,
)
from gbuftools.cli._progress import frame_bar, frames_in

log = logging.getLogger("gbuftools")


@click.command("segment")
@url_capture_argument
@profile_option()
@rules_option
@camera_option
@click.option("-o", "--output", required=True, type=PathOrUrl(file_okay=False),
              help="Folder for <frame>.png, <frame>_preview.png and classes.json, or an fsspec URL of one "
                   "(s3://bucket/out; each file is uploaded whole).")
@fail_fast_option
@jobs_option
@scheduler_option
@overwrite_option
@resume_option
@click.pass_context
def command(ctx: click.Context, capture: Path | str, profile: str, options: tuple[str, ...], rules_path: Path,
            camera: tuple[str, ...], output: Path | str, fail_fast: bool, jobs: int | None, scheduler: str | None,
            overwrite: bool, resume: bool) -> None:
    """Label every frame by the rules' boxes. A frame that cannot be read is skipped and
    named, and the command exits 5 after writing the others (--fail-fast: exit 3 at the first;
    the frames before it stay). Each frame is recorded in OUTPUT/gbuf-manifest.json as it is
    written; --resume finishes a killed run."""
    from gbuftools.pipeline import segment_dir
    from gbuftools.rules import load_rules
    check_resume(resume, overwrite)
    refuse_jobs_with_scheduler(jobs, scheduler)
    prof, rules = resolve_profile(profile, options), load_rules(rules_path)
    with exit_on_signal(ctx), frame_bar("segmented", frames_in(capture, prof, channels=rules.channels)) as progress:
        written = segment_dir(capture, output, profile=prof, rules=rules, camera=camera_values(camera),
                              overwrite=overwrite, progress=progress, fail_fast=fail_fast, jobs=jobs, resume=resume,
                              scheduler=scheduler)
    log.info("wrote %d file(s) to %s (%d frame(s) kept from the earlier run, %d done now)", len(written), output,
             len(written.kept), len(written.redone))
    exit_for_failed_frames(ctx, written.failed, written.frames, "segmented")
