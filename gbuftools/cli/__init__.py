"""The ``gbuf`` command group: logging to stderr, and every exception mapped to a documented exit code."""

from __future__ import annotations

import enum
import logging
import os
import sys
import traceback
import warnings
from typing import Any

import click

from gbuftools._version import __version__
from gbuftools.errors import GbufError


class ExitCode(enum.IntEnum):
    """Exit codes of every ``gbuf`` command (documented in the README)."""

    OK = 0
    GATE_FAILED = 1
    USAGE = 2
    BAD_INPUT = 3
    INTERNAL = 4
    FRAMES_FAILED = 5
    INTERRUPTED = 130  # SIGINT (Ctrl-C): 128 + the signal number, as shells report it
    TERMINATED = 143  # SIGTERM


class _Group(click.Group):
    """Turns gbuftools errors into exit code 3 and anything unexpected into 4, never a traceback."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except KeyboardInterrupt:
            # Outside a run's own handler (while a command loads, say): quiet, and the shell's
            # code for SIGINT rather than click's "Aborted!" with 1.
            from gbuftools.cli._options import quiet_teardown

            quiet_teardown()
            click.echo("gbuf: interrupted", err=True)
            ctx.exit(ExitCode.INTERRUPTED)
        except BrokenPipeError:
            # `gbuf inspect … | head`: the reader went away, which is not an error.
            # Point stdout at devnull so the interpreter's final flush stays quiet.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            ctx.exit(ExitCode.OK)
        except GbufError as err:
            click.echo(f"gbuf: error: {err}", err=True)
            ctx.exit(ExitCode.BAD_INPUT)
        except Exception as err:
            if ctx.obj and ctx.obj.get("debug"):
                traceback.print_exc()
            else:
                click.echo(f"gbuf: internal error: {type(err).__name__}: {err}\n"
                           "This is a bug in gbuftools; please report it with the command you ran "
                           "(rerun with --debug for the traceback).", err=True)
            ctx.exit(ExitCode.INTERNAL)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="gbuf")
@click.option("-v", "--verbose", count=True, help="More log output on stderr (repeatable).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors on stderr.")
@click.option("--debug", is_flag=True, help="Show tracebacks of internal errors.")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: bool, debug: bool) -> None:
    """Decode G-buffer captures, build masks from material intervals, and score them.

    Exit codes: 0 success, 1 a gate failed, 2 usage error, 3 bad input
    (capture, profile or rules), 4 internal error, 5 some frames failed (the
    others were processed; --fail-fast stops at the first instead), 130 / 143
    interrupted by SIGINT / SIGTERM (rerun with --resume).
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, format="gbuf: %(message)s", stream=sys.stderr, force=True)
    # Warnings (lossy captures, failed profile checks) are one log line on stderr each, not
    # Python's dump of the source file, line and code that warned.
    warnings.showwarning = _log_warning


def _log_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                 file: Any = None, line: str | None = None) -> None:
    logging.getLogger("gbuftools").warning("%s", message)


def _register() -> None:
    from gbuftools.cli import (
        bench,
        compare,
        decode,
        drift,
        evaluate,
        explain,
        export,
        fit,
        histogram,
        inspect,
        preview,
        profiles,
        segment,
        sensitivity,
    )

    for module in (profiles, inspect, decode, segment, evaluate, compare, preview, export, bench,
                   fit, explain, sensitivity, histogram, drift):
        cli.add_command(module.command)


_register()


def main() -> None:
    """Entry point of the ``gbuf`` console script."""
    # This process runs only gbuftools' kernels, which need no BLAS: numba need not import
    # SciPy to look for one (kernels/_config.py). Spawned workers inherit the setting.
    os.environ.setdefault("GBUFTOOLS_NUMBA_BLAS", "0")
    cli(prog_name="gbuf")


__all__ = ["ExitCode", "cli", "main"]
