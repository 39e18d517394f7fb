"""``gbuf sensitivity``: each bound's class IoU as the bound moves by ±k codes, cliffs flagged."""

from __future__ import annotations

from pathlib import Path

import click

from gbuftools.cli import _render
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


def _steps(ctx: click.Context, param: click.Parameter, value: str) -> tuple[int, ...]:
    try:
        steps = tuple(int(s) for s in value.split(",") if s.strip())
    except ValueError:
        raise click.BadParameter(f"expected positive integers such as 1,2,4,8, found {value!r}") from None
    if not steps or any(s <= 0 for s in steps):
        raise click.BadParameter(f"expected positive integers such as 1,2,4,8, found {value!r}")
    return steps


@click.command("sensitivity")
@capture_argument
@profile_option()
@rules_option
@camera_option
@gt_dir_option
@click.option("--steps", default="1,2,4,8", show_default=True, callback=_steps,
              help="Moves in codes, each tried down and up.")
@click.option("--cliff", type=click.FloatRange(0, 1), default=0.01, show_default=True,
              help="Flag a bound when one code either way changes its class IoU by more than this.")
@json_option
def command(capture: Path, profile: str, options: tuple[str, ...], rules_path: Path, camera: tuple[str, ...],
            gt_dir: Path | None, steps: tuple[int, ...], cliff: float, as_json: bool) -> None:
    """How each bound's class IoU changes as the bound moves by ±k codes; bounds on a cliff are flagged."""
    from gbuftools.fit.sensitivity import sensitivity
    from gbuftools.rules import load_rules

    doc = sensitivity(capture, profile=resolve_profile(profile, options), rules=load_rules(rules_path),
                      gt_dir=gt_dir, steps=steps, cliff=cliff, camera=camera_values(camera))
    if as_json:
        _render.emit_json(doc)
        return
    moves = [str(m) for m in doc["steps"]]
    header = f"{'class':<12} {'box':>3} {'bound':<22} " + " ".join(f"{m:>7}" for m in moves) + "  IoU now"
    click.echo(header)
    for r in doc["bounds"]:
        bound = f"{r['channel']}.{r['side']}={r['value']:.4g}"
        cells = " ".join(f"{r['iou'][m]:7.4f}" for m in moves)
        flag = "  CLIFF" if r["cliff"] else ""
        click.echo(f"{r['class']:<12} {r['box']:>3} {bound:<22} {cells}  {r['baseline_iou']:.4f}{flag}")
    cliffs = sum(bool(r["cliff"]) for r in doc["bounds"])
    click.echo(f"{len(doc['bounds'])} bound(s) over {len(doc['frames'])} frame(s); {cliffs} on a cliff "
               f"(one code changes IoU by more than {doc['cliff_threshold']}); columns are moves in codes")
