"""``gbuf inspect``: frames, targets, channels, value ranges and NaN counts of a capture."""

from __future__ import annotations

from pathlib import Path

import click

from gbuftools.cli import _render
from gbuftools.cli._options import json_option, profile_option, resolve_profile, url_capture_argument


@click.command("inspect")
@url_capture_argument
@profile_option(required=False)
@click.option("--check", is_flag=True, help="Decode each frame and run the profile's checks.")
@json_option
def command(capture: Path | str, profile: str | None, options: tuple[str, ...], check: bool, as_json: bool) -> None:
    """Show what a capture folder (or fsspec URL) holds; the profile is matched when not given."""
    from gbuftools.pipeline import inspect_dir
    doc = inspect_dir(capture, profile=resolve_profile(profile, options) if profile else None, check=check)
    if as_json:
        _render.emit_json(doc)
    else:
        _render.inspect(doc)
