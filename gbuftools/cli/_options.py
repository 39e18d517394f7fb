"""Options shared by several gbuf commands, and their parsing into library arguments."""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:
    from gbuftools.profiles import Profile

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
    from gbuftools.profiles import load_profile
    return load_profile(name, options=_pairs(options, "--option"))


camera_option = click.option("--camera", "camera", multiple=True, metavar="KEY=VALUE",
                             help="Camera parameter, e.g. near=10; overrides camera.json (repeatable).")


class PathOrUrl(click.ParamType):
    """A local path (as click.Path gives it) or an fsspec URL (``s3://b/cap``), kept as the string
    given: click.Path would fold its ``//`` into ``/``."""

    name = "path_or_url"

    def __init__(self, **path_kwargs: Any) -> None:
        self._path = click.Path(path_type=Path, **path_kwargs)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Path | str:
        # Imported here: `gbuf --help` imports no I/O module.
        from gbuftools.io.remote import is_url

        if isinstance(value, str) and is_url(value):
            if not self._path.dir_okay and value.endswith("/"):
                self.fail(f"{value}: expected the URL of a file, found one of a folder (it ends in '/')", param, ctx)
            return value
        return self._path.convert(value, param, ctx)  # type: ignore[no-any-return]


class LocalPath(PathOrUrl):
    """A local path, also given as a ``file://`` URL; any other URL is a usage error (exit 2) rather
    than a folder named ``s3:`` (what click.Path would make of ``s3://b/x``)."""

    name = "path"

    def __init__(self, what: str, **path_kwargs: Any) -> None:
        super().__init__(**path_kwargs)
        self._what = what

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Path | str:
        got = super().convert(value, param, ctx)
        if isinstance(got, Path):
            return got
        from gbuftools.io.remote import local_path

        try:
            folder = local_path(got)
        except Exception:  # an unknown protocol or a missing fsspec: refused below all the same
            folder = None
        if folder is None:
            self.fail(f"{got}: {self._what} must be a local path (or a file:// URL); URLs are supported for "
                      "the capture of decode, segment, evaluate, export and inspect, for the --output of "
                      "decode, segment, evaluate and export, for evaluate's --gt-dir and --html, and for "
                      "--junit and compare's reports", param, ctx)
        return self._path.convert(str(folder), param, ctx)  # type: ignore[no-any-return]


rules_option = click.option("-r", "--rules", "rules_path", required=True,
                            type=LocalPath("the rules file", dir_okay=False),
                            help="Rules TOML file: classes as unions of boxes.")

# Commands whose pipeline reads a capture at a URL (decode, segment, evaluate, export, inspect) take
# url_capture_argument; the others a local folder, a URL being a usage error until they are wired.
url_capture_argument = click.argument("capture", type=PathOrUrl())
capture_argument = click.argument("capture", type=LocalPath("the capture of this command"))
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


junit_option = click.option("--junit", type=PathOrUrl(dir_okay=False), metavar="PATH_OR_URL",
                            help="Write each gate (and each failed frame) as a JUnit XML test case, to this "
                                 "file or fsspec URL.")

gt_dir_option = click.option("--gt-dir", type=LocalPath("the ground-truth folder", file_okay=False),
                             help="Folder of label images <frame>.png holding class ids; overrides [ground_truth].")
url_gt_dir_option = click.option(
    "--gt-dir", type=PathOrUrl(), metavar="PATH_OR_URL",
    help="Folder (or fsspec URL) of label images <frame>.png holding class ids; overrides [ground_truth]. "
         "A URL's label images are copied into gbuftools' cache (GBUFTOOLS_CACHE_DIR), new or changed ones only.")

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
                                     "and going on (exit 5 at the end); the frames finished before it are "
                                     "kept, and --resume finishes the run.")

jobs_option = click.option("-j", "--jobs", type=click.IntRange(min=1), default=None,
                           help="Worker processes (default: one per core when the capture has at least 8 frames "
                                "per core, else this process with a kernel thread per core).")

resume_option = click.option("--resume", is_flag=True,
                             help="Finish an earlier (killed or failed) run into the same output: keep the frames its "
                                  "manifest records as done whose inputs and outputs are unchanged, redo the rest.")


def check_resume(resume: bool, overwrite: bool) -> None:
    """--resume keeps finished frames and --overwrite redoes them: asking for both is a usage error (exit 2)."""
    if resume and overwrite:
        raise click.UsageError("--resume and --overwrite exclude each other: --resume keeps the frames already done, "
                               "--overwrite redoes every frame")


@contextlib.contextmanager
def exit_on_signal(ctx: click.Context, *, then: str = "the frames finished so far are kept: rerun with "
                                                     "--resume to finish the run") -> Iterator[None]:
    """Run the block so that SIGINT and SIGTERM end it cleanly (the pipeline removes its staging
    folder and leaves a consistent journal), then exit 130 or 143 saying ``then``, what to do next."""
    import logging

    from gbuftools.manifest import Interrupted, interruptible

    try:
        with interruptible():
            yield
    except Interrupted as err:
        quiet_teardown()
        logging.getLogger("gbuftools").error("%s; %s", err, then)
        ctx.exit(err.exit_code)


def quiet_teardown() -> None:
    """Keep finalisers that fail from here on out of stderr (they go to the debug log), for a
    process that a signal is ending. The signal raised wherever the process was, perhaps inside
    a constructor (llvmlite's, while numba compiled a kernel): the half-built object's finaliser
    then fails when it is freed, as late as the interpreter's exit, and Python would print its
    traceback after gbuf's own message. The run has ended and said why; its exit code stands."""
    import logging

    log = logging.getLogger("gbuftools")

    def quiet(unraisable: Any) -> None:
        log.debug("after the signal: %s in %r ignored", unraisable.exc_type.__name__, unraisable.object)

    sys.unraisablehook = quiet


def _scheduler(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value is None:
        return None
    from gbuftools.distributed import SchedulerError, check_address

    try:
        return check_address(value)
    except SchedulerError as err:
        raise click.BadParameter(str(err)) from None


scheduler_option = click.option(
    "--scheduler", metavar="ADDRESS", callback=_scheduler,
    help="Run the frames on the Dask cluster of this scheduler (e.g. tcp://host:8786; needs "
         "pip install 'gbuftools[dask]'). Inputs and outputs must be on a file system the workers share.")


def refuse_jobs_with_scheduler(jobs: int | None, scheduler: str | None) -> None:
    """--jobs counts local processes; on a cluster its workers decide, so the two exclude each other."""
    if jobs is not None and scheduler is not None:
        raise click.UsageError("--jobs and --scheduler exclude each other: on a Dask cluster the workers "
                               "and their threads decide the parallelism")
