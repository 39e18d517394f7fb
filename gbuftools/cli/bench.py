"""``gbuf bench``: time each stage on the user's own captures and machine."""

from __future__ import annotations

from pathlib import Path

import click

from gbuftools.cli import _render
from gbuftools.cli._options import (
    LocalPath,
    camera_option,
    camera_values,
    capture_argument,
    json_option,
    profile_option,
    resolve_profile,
)


@click.command("bench")
@capture_argument
@profile_option()
@click.option("-r", "--rules", "rules_path", type=LocalPath("the rules file", dir_okay=False),
              help="Rules TOML file; without it only reading and decoding are timed.")
@camera_option
@click.option("--repeat", type=click.IntRange(1, 100), default=3, show_default=True,
              help="Passes over the frames; the median pass is reported.")
@click.option("--max-frames", type=click.IntRange(1), default=None, help="Time only the first N frames.")
@json_option
def command(capture: Path, profile: str, options: tuple[str, ...], rules_path: Path | None,
            camera: tuple[str, ...], repeat: int, max_frames: int | None, as_json: bool) -> None:
    """Seconds per frame of read, decode, classify+score and write, and ratios to the bare read."""
    from gbuftools.pipeline import bench_dir
    from gbuftools.rules import load_rules
    doc = bench_dir(capture, profile=resolve_profile(profile, options),
                    rules=load_rules(rules_path) if rules_path else None, camera=camera_values(camera),
                    repeat=repeat, max_frames=max_frames)
    if as_json:
        _render.emit_json(doc)
    else:
        _render.bench(doc)
