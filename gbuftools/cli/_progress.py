"""Per-frame progress for long commands: a bar with ETA on a terminal's stderr, nothing otherwise."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from gbuftools.errors import GbufError

if TYPE_CHECKING:
    from gbuftools.profiles import Profile

log = logging.getLogger("gbuftools")
Total = int | None | Callable[[], int | None]


def _quiet() -> bool:
    # `-q` raises the root level to ERROR; a bar is output the user asked not to see.
    return logging.getLogger().getEffectiveLevel() > logging.WARNING


def _count(total: Total) -> int | None:
    if not callable(total):
        return total
    try:
        return total()
    except GbufError:
        # The command itself is about to fail with this error, and say it better.
        return None


def frames_in(capture: Path | str, profile: Profile, *, channels: Iterable[str] | None = None) -> Callable[[], int]:
    """A function counting a capture's frames by the pipeline's own discovery, for sizing a bar."""
    from gbuftools.pipeline import open_capture
    return lambda: len(open_capture(capture, profile, channels=channels).frames)


@contextlib.contextmanager
def frame_bar(verb: str, total: Total = None, *, stream: TextIO | None = None, console: Any = None,
              get_time: Callable[[], float] | None = None) -> Iterator[Callable[[str], None]]:
    """Yield the ``progress`` callback a pipeline function calls once per frame.

    On a terminal it drives a rich bar (frames done, percentage, elapsed, ETA);
    ``total`` (or a function counting the frames, called only then) sizes it, and
    without one the bar is indeterminate. When the stream is not a terminal,
    under ``-q`` or with ``NO_COLOR`` set, nothing is drawn and each frame is a ``-v`` log line instead.
    ``console`` (a rich Console) and ``get_time`` let tests stand in for the terminal and the clock.
    """
    stream = stream if stream is not None else sys.stderr
    tty = console.is_terminal if console is not None else bool(getattr(stream, "isatty", lambda: False)())
    # HOUSE_STYLE: no colour and no bars under NO_COLOR, whatever its value.
    if not tty or _quiet() or os.environ.get("NO_COLOR"):
        yield lambda frame: log.info("%s frame %s", verb, frame)
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TaskProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = console if console is not None else Console(file=stream)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TaskProgressColumn(),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    progress = Progress(*columns, console=console, get_time=get_time, transient=False)
    with progress:
        task = progress.add_task(verb, total=_count(total))
        # Log lines (warnings, -v) must print above the bar, not through it: point the
        # handlers that write to the real stderr at rich's redirected stream meanwhile.
        swapped = [h for h in logging.getLogger().handlers
                   if isinstance(h, logging.StreamHandler) and h.stream is stream and sys.stderr is not stream]
        for handler in swapped:
            handler.setStream(sys.stderr)
        try:
            def advance(frame: str) -> None:
                log.info("%s frame %s", verb, frame)
                progress.update(task, advance=1, description=f"{verb} {frame}")
                known = progress.tasks[0].total
                if known is not None and progress.tasks[0].completed > known:
                    progress.update(task, total=progress.tasks[0].completed)
                progress.refresh()

            yield advance
            progress.update(task, description=verb)
        finally:
            for handler in swapped:
                handler.setStream(stream)
