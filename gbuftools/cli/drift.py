"""``gbuf drift``: the share of each class's pixels near or outside the rules' bounds, as a CI gate."""

from __future__ import annotations

from pathlib import Path

import click

from gbuftools.cli import ExitCode, _render
from gbuftools.cli._options import (
    camera_option,
    camera_values,
    capture_argument,
    gt_dir_option,
    json_option,
    profile_option,
    resolve_profile,
    rules_option,
)


@click.command("drift")
@capture_argument
@profile_option()
@rules_option
@camera_option
@gt_dir_option
@click.option("--margin", type=click.IntRange(0), default=2, show_default=True,
              help="Codes from a bound within which a pixel counts as near it.")
@click.option("--by", type=click.Choice(["auto", "truth", "prediction"]), default="auto", show_default=True,
              help="Whose pixels a class has: its truth (auto when available) or the rules' labels.")
@click.option("--max-outside", type=click.FloatRange(0, 1), help="Gate: fail (exit 1) when a class's share "
              "of pixels outside all its boxes exceeds this.")
@click.option("--max-near", type=click.FloatRange(0, 1), help="Gate: fail (exit 1) when a class's share "
              "of pixels near a bound exceeds this.")
@json_option
@click.pass_context
def command(ctx: click.Context, capture: Path, profile: str, options: tuple[str, ...], rules_path: Path,
            camera: tuple[str, ...], gt_dir: Path | None, margin: int, by: str, max_outside: float | None,
            max_near: float | None, as_json: bool) -> None:
    """Share of each class's pixels near or outside its boxes' bounds; exit 1 when a gate fails."""
    from gbuftools.fit.drift import drift
    from gbuftools.rules import load_rules

    doc = drift(capture, profile=resolve_profile(profile, options), rules=load_rules(rules_path), margin=margin,
                by=by, gt_dir=gt_dir, max_outside=max_outside, max_near=max_near, camera=camera_values(camera))
    if as_json:
        _render.emit_json(doc)
    else:
        click.echo(f"{doc['capture']}: {len(doc['frames'])} frame(s), class pixels by {doc['by']}, margin "
                   f"{doc['margin_codes']} code(s)")
        click.echo(f"{'class':<16} {'pixels':>9} {'outside':>9} {'near':>9}")
        for name, c in doc["classes"].items():
            out = "-" if c["pixels"] == 0 else f"{100 * c['outside_share']:.2f}%"
            near = "-" if c["pixels"] == 0 else f"{100 * c['near_share']:.2f}%"
            click.echo(f"{name:<16} {c['pixels']:>9} {out:>9} {near:>9}")
        for g in doc["gates"]:
            click.echo(f"gate {g['class']}.{g['metric']} {g['operator']} {g['threshold']}: "
                       f"{g['value']:.4f} {'passed' if g['passed'] else 'FAILED'}")
    if not doc["passed"]:
        ctx.exit(ExitCode.GATE_FAILED)
