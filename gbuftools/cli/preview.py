"""``gbuf preview``: contact sheets of base colour, channels, mask overlay and error pixels per frame."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from gbuftools._defaults import DEFAULT_PER_SHEET, DEFAULT_TILE_WIDTH
from gbuftools.cli._options import (
    LocalPath,
    camera_option,
    camera_values,
    capture_argument,
    gt_dir_option,
    overwrite_option,
    profile_option,
    resolve_profile,
    rules_option,
)
from gbuftools.cli._progress import frame_bar

log = logging.getLogger("gbuftools")


def _frames(_ctx: click.Context, _param: click.Parameter, value: str | None) -> int | str | None:
    if value is None or not value.strip().lstrip("-").isdigit():
        return value
    if int(value) < 1:
        raise click.BadParameter(f"expected a number of frames >= 1 or id patterns, found {value!r}")
    return int(value)


def _channels(_ctx: click.Context, _param: click.Parameter, value: str | None) -> tuple[str, ...] | None:
    from gbuftools.channels import get_channel, split_component
    if value is None:
        return None
    refs = tuple(v.strip() for v in value.split(",") if v.strip())
    for ref in refs:
        try:
            split_component(ref) if "." in ref else get_channel(ref)
        except KeyError as err:
            raise click.BadParameter(str(err.args[0])) from None
    return refs


@click.command("preview")
@capture_argument
@profile_option()
@rules_option
@camera_option
@gt_dir_option
@click.option("--frames", callback=_frames, metavar="N|PATTERN[,PATTERN]",
              help="The first N frames, or frame ids matching fnmatch patterns (default: every frame).")
@click.option("--channels", callback=_channels, metavar="NAME[,NAME]",
              help="Channels to show, e.g. roughness,metallic,depth,normal (default: those the rules read).")
@click.option("--per-sheet", type=click.IntRange(min=1), default=None,
              help=f"Frames per sheet when OUTPUT is a folder [default: {DEFAULT_PER_SHEET}].")
@click.option("--tile-width", type=click.IntRange(min=16), default=DEFAULT_TILE_WIDTH, show_default=True,
              help="Widest tile in pixels; larger frames are subsampled by an integer step.")
@click.option("-o", "--output", required=True, type=LocalPath("the contact sheet"),
              help="SHEET.png for one sheet, or a folder for sheet-0001.png, sheet-0002.png, …")
@overwrite_option
def command(capture: Path, profile: str, options: tuple[str, ...], rules_path: Path, camera: tuple[str, ...],
            gt_dir: Path | None, frames: int | str | None, channels: tuple[str, ...] | None,
            per_sheet: int | None, tile_width: int, output: Path, overwrite: bool) -> None:
    """Contact sheets: per frame base colour, channels, mask overlay and errors against the truth."""
    from gbuftools.export.preview import open_preview, select_frames, write_sheets
    from gbuftools.rules import load_rules
    if per_sheet is not None and output.suffix.lower() == ".png":
        raise click.UsageError("--per-sheet needs a folder as --output; a .png output is one sheet of every frame")
    job = open_preview(capture, profile=resolve_profile(profile, options), rules=load_rules(rules_path),
                       gt_dir=gt_dir, channels=channels, tile_width=tile_width, camera=camera_values(camera))
    chosen = select_frames(job.capture.frames, frames)
    with frame_bar("drew", len(chosen)) as progress:
        written = write_sheets(job, chosen, output, per_sheet=per_sheet, overwrite=overwrite, progress=progress)
    log.info("wrote %d sheet(s) of %d frame(s) to %s", len(written), len(chosen), output)
