"""``gbuf decode``: write each frame's canonical channels to one EXR file."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from gbuftools.cli._options import (
    camera_option,
    camera_values,
    capture_argument,
    exit_for_failed_frames,
    fail_fast_option,
    jobs_option,
    overwrite_option,
    profile_option,
    resolve_profile,
)
from gbuftools.cli._progress import frame_bar, frames_in
from gbuftools.pipeline import decode_dir

log = logging.getLogger("gbuftools")


@click.command("decode")
@capture_argument
@profile_option()
@camera_option
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for <frame>.exr files.")
@fail_fast_option
@jobs_option
@overwrite_option
@click.pass_context
def command(ctx: click.Context, capture: Path, profile: str, options: tuple[str, ...], camera: tuple[str, ...],
            output: Path, fail_fast: bool, jobs: int | None, overwrite: bool) -> None:
    """Decode every frame into canonical channels, OUTPUT/<frame>.exr. A frame that cannot be
    read is skipped and named, and the command exits 5 after writing the others (--fail-fast:
    exit 3, nothing written)."""
    prof = resolve_profile(profile, options)
    with frame_bar("decoded", frames_in(capture, prof)) as progress:
        written = decode_dir(capture, output, profile=prof, camera=camera_values(camera), overwrite=overwrite,
                             progress=progress, fail_fast=fail_fast, jobs=jobs)
    log.info("wrote %d file(s) to %s", len(written), output)
    exit_for_failed_frames(ctx, written.failed, written.frames, "decoded")
