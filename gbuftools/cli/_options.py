"""Options shared by several gbuf commands, and their parsing into library arguments."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from gbuftools.profiles import Profile, load_profile

F = Callable[..., Any]


def _pairs(values: tuple[str, ...], flag: str) -> dict[str, str]:
    out = {}
    for item in values:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise click.BadParameter(f"expected KEY=VALUE, found {item!r}", param_hint=flag)
        out[key.strip()] = value.strip()
    return out


def camera_values(values: tuple[str, ...]) -> dict[str, float]:
    out = {}
    for key, value in _pairs(values, "--camera").items():
        try:
            number = float(value)
        except ValueError:
            raise click.BadParameter(f"{key}: expected a number, found {value!r}",
                                     param_hint="--camera") from None
        if not math.isfinite(number):
            raise click.BadParameter(f"{key}: expected a finite number, found {value!r}",
                                     param_hint="--camera")
        out[key] = number
    return out


def profile_option(required: bool = True) -> Callable[[F], F]:
    def deco(f: F) -> F:
        f = click.option("--option", "options", multiple=True, metavar="KEY=VALUE",
                         help="Set a profile option, e.g. gbufferc_alpha=ao (repeatable).")(f)
        return click.option("-p", "--profile", required=required, metavar="NAME|PATH",
                            help="Engine profile id (see `gbuf profiles`) or a profile TOML file.")(f)
    return deco


def resolve_profile(name: str, options: tuple[str, ...]) -> Profile:
    return load_profile(name, options=_pairs(options, "--option"))


camera_option = click.option("--camera", "camera", multiple=True, metavar="KEY=VALUE",
                             help="Camera parameter, e.g. near=10; overrides camera.json (repeatable).")
rules_option = click.option("-r", "--rules", "rules_path", required=True,
                            type=click.Path(dir_okay=False, path_type=Path),
                            help="Rules TOML file: classes as unions of boxes.")
capture_argument = click.argument("capture", type=click.Path(path_type=Path))
overwrite_option = click.option("--overwrite", is_flag=True, help="Replace existing output files.")
json_option = click.option("--json", "as_json", is_flag=True,
                           help="Print one JSON document on stdout instead of a table.")


def gate_values(values: tuple[str, ...], flag: str) -> list[tuple[Any, float]]:
    """``METRIC=VALUE`` gates; a malformed one is a usage error (exit 2)."""
    from gbuftools.errors import GateError
    from gbuftools.gates import parse_gate

    try:
        return [parse_gate(v, flag) for v in values]
    except GateError as err:
        raise click.BadParameter(str(err), param_hint=flag) from None


junit_option = click.option("--junit", type=click.Path(dir_okay=False, path_type=Path),
                            help="Write each gate (and each failed frame) as a JUnit XML test case.")

gt_dir_option = click.option("--gt-dir", type=click.Path(file_okay=False, path_type=Path),
                             help="Folder of label images <frame>.png holding class ids; overrides [ground_truth].")

def exit_for_failed_frames(ctx: click.Context, failed: list[tuple[str, str]], total: int, done: str) -> None:
    """Exit 5 (FRAMES_FAILED) naming how many frames were skipped, after the run wrote the rest."""
    if failed:
        import logging

        from gbuftools.cli import ExitCode

        logging.getLogger("gbuftools").error("%d of %d frame(s) failed (each named above); the others were %s",
                                             len(failed), total, done)
        ctx.exit(ExitCode.FRAMES_FAILED)


fail_fast_option = click.option("--fail-fast", is_flag=True,
                                help="Stop at the first frame that fails (exit 3) instead of reporting it "
                                     "and going on (exit 5 at the end).")

jobs_option = click.option("-j", "--jobs", type=click.IntRange(min=1), default=None,
                           help="Worker processes (default: one per core when the capture has at least 8 frames "
                                "per core, else this process with a kernel thread per core).")
