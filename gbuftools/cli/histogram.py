"""``gbuf histogram``: one PNG per channel with each truth class's distribution and the rules' intervals."""

from __future__ import annotations

from pathlib import Path

import click

from gbuftools.cli import _render
from gbuftools.cli._options import (
    LocalPath,
    camera_option,
    camera_values,
    capture_argument,
    gt_dir_option,
    json_option,
    overwrite_option,
    profile_option,
    resolve_profile,
    rules_option,
)


@click.command("histogram")
@capture_argument
@profile_option()
@rules_option
@camera_option
@gt_dir_option
@click.option("--channels", help="Channels to plot (default: those the rules bound), e.g. roughness,base_color.g.")
@click.option("--bins", type=click.IntRange(2, 4096), default=64, show_default=True, help="Bins per histogram.")
@click.option("--max-samples", type=click.IntRange(100), default=200_000, show_default=True,
              help="Pixels sampled in all, split over frames and classes.")
@click.option("-o", "--output", type=LocalPath("the histogram folder", file_okay=False), required=True,
              help="Folder for <channel>.png.")
@overwrite_option
@json_option
def command(capture: Path, profile: str, options: tuple[str, ...], rules_path: Path, camera: tuple[str, ...],
            gt_dir: Path | None, channels: str | None, bins: int, max_samples: int, output: Path,
            overwrite: bool, as_json: bool) -> None:
    """Write a PNG per channel: each ground-truth class's distribution with the rules' intervals over it."""
    from gbuftools.fit.histogram import histograms
    from gbuftools.rules import load_rules

    refs = [c.strip() for c in channels.split(",") if c.strip()] if channels else None
    doc = histograms(capture, output, profile=resolve_profile(profile, options), rules=load_rules(rules_path),
                     gt_dir=gt_dir, channels=refs, bins=bins, max_samples=max_samples, overwrite=overwrite,
                     camera=camera_values(camera))
    summary = {"files": doc["files"], "frames": doc["frames"],
               "channels": {ref: {"edges": d["edges"].tolist(),
                                  "counts": {k: v.tolist() for k, v in d["counts"].items()}}
                            for ref, d in doc["channels"].items()}}
    if as_json:
        _render.emit_json(summary)
        return
    for path, (ref, d) in zip(doc["files"], doc["channels"].items(), strict=True):
        sampled = ", ".join(f"{k} {int(v.sum())}" for k, v in d["counts"].items())
        click.echo(f"wrote {path} ({ref}; pixels sampled: {sampled})")
