"""``gbuf explain``: one pixel's canonical values, every box's bounds passed or failed, and its label."""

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
    rules_option,
)


def _pixel(ctx: click.Context, param: click.Parameter, value: str) -> tuple[int, int]:
    x, comma, y = value.partition(",")
    try:
        if not comma:
            raise ValueError
        return int(x), int(y)
    except ValueError:
        raise click.BadParameter(f"expected X,Y (column,row from the top left), found {value!r}") from None


@click.command("explain")
@capture_argument
@profile_option()
@rules_option
@camera_option
@click.option("--frame", "frame_id", required=True, help="Frame id (as gbuf evaluate lists them).")
@click.option("--pixel", required=True, callback=_pixel, metavar="X,Y", help="Column,row from the top left.")
@click.option("--gt-dir", type=LocalPath("the ground-truth folder", file_okay=False),
              help="Folder of label images <frame>.png, for the pixel's truth.")
@json_option
def command(capture: Path, profile: str, options: tuple[str, ...], rules_path: Path, camera: tuple[str, ...],
            frame_id: str, pixel: tuple[int, int], gt_dir: Path | None, as_json: bool) -> None:
    """Why a pixel gets its label: its values, each box's bounds passed or failed, the first match."""
    from gbuftools.fit.explain import explain_pixel
    from gbuftools.rules import load_rules

    doc = explain_pixel(capture, profile=resolve_profile(profile, options), rules=load_rules(rules_path),
                        frame=frame_id, x=pixel[0], y=pixel[1], gt_dir=gt_dir, camera=camera_values(camera))
    if as_json:
        _render.emit_json(doc)
        return
    click.echo(f"frame {doc['frame']} pixel ({pixel[0]}, {pixel[1]}) of {doc['size']['width']}x"
               f"{doc['size']['height']}: {'valid' if doc['valid'] else 'NOT valid (no material data)'}")
    click.echo("values: " + ", ".join(f"{k} = {v:.6g}" for k, v in doc["values"].items()))
    if doc["truth"] is not None:
        click.echo("truth: " + ", ".join(f"{k} {v}" for k, v in doc["truth"].items()))
    for c in doc["classes"]:
        click.echo(f"class {c['name']} (id {c['id']}): {'MATCH' if c['matched'] else 'no match'}")
        for b in c["boxes"]:
            parts = [f"{bd['channel']} {bd['value']:.6g} in [{bd['lo']:g}, {bd['hi']:g}] "
                     f"{'pass' if bd['passed'] else 'FAIL'}" for bd in b["bounds"]]
            click.echo(f"  box {b['box']}: {'match' if b['matched'] else 'no'}: " + "; ".join(parts))
    click.echo(f"first match: {doc['first_match']}; label written: {doc['label']['id']} ({doc['label']['class']})")
