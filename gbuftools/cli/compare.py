"""``gbuf compare``: gate a candidate evaluation report on how far it fell below a baseline."""

from __future__ import annotations

from pathlib import Path

import click

from gbuftools.cli import ExitCode, _render
from gbuftools.cli._options import PathOrUrl, gate_values, json_option, junit_option, overwrite_option


def _name(report: Path | str) -> str:
    return Path(report).name if isinstance(report, Path) else report.rstrip("/").rpartition("/")[2]


@click.command("compare")
@click.argument("baseline", type=PathOrUrl(dir_okay=False))
@click.argument("candidate", type=PathOrUrl(dir_okay=False))
@click.option("--max-drop", "max_drop", multiple=True, metavar="METRIC=VALUE",
              help="Fail when METRIC fell by more than VALUE, e.g. mean_iou=0.01 or "
                   "class:foliage.iou=0.02 (repeatable).")
@click.option("--fail-under", "fail_under_", multiple=True, metavar="METRIC=VALUE",
              help="Also fail when the candidate's METRIC is below VALUE (repeatable).")
@click.option("--frames", "n_frames", type=click.IntRange(min=0), default=10, show_default=True,
              help="How many of the frames that got worse to list.")
@json_option
@junit_option
@overwrite_option
@click.pass_context
def command(ctx: click.Context, baseline: Path | str, candidate: Path | str, max_drop: tuple[str, ...],
            fail_under_: tuple[str, ...], n_frames: int, as_json: bool, junit: Path | None,
            overwrite: bool) -> None:
    """Per class and per frame, what got worse from BASELINE to CANDIDATE (reports of
    `gbuf evaluate --output`). Exit code 1 when a gate fails."""
    from gbuftools.gates import compare, fail_under, load_report, write_junit
    drops = gate_values(max_drop, "--max-drop")
    floors = gate_values(fail_under_, "--fail-under")
    base, cand = load_report(baseline), load_report(candidate)
    result = compare(base, cand, drops)
    results = [*result.gates, *fail_under(cand, floors)]
    if junit is not None:
        write_junit(junit, f"compare {_name(candidate)} against {_name(baseline)}", results, overwrite=overwrite)
    if as_json:
        _render.emit_json({**result.to_dict(), "gates": [g.to_dict() for g in results],
                           "passed": all(g.passed for g in results)})
    else:
        _render.comparison(result, n_frames)
        _render.gates(results[len(result.gates):])
    if not all(g.passed for g in results):
        ctx.exit(ExitCode.GATE_FAILED)
