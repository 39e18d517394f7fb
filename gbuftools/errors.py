"""Exception and warning hierarchy of gbuftools; imports nothing from the package."""

from __future__ import annotations


class GbufError(Exception):
    """Base of every error gbuftools raises on purpose.

    The CLI maps any ``GbufError`` to exit code 3 (bad input) and prints its
    message, which always names where the problem is and what was expected.
    """


class ProfileError(GbufError, ValueError):
    """An engine profile is malformed: the message names the file and the key path."""


class RulesError(GbufError, ValueError):
    """A rules file is malformed or cannot be applied to a frame."""


class CaptureError(GbufError, OSError):
    """A capture is missing, unreadable, corrupt or inconsistent."""


class ChannelMissingError(CaptureError):
    """A channel that was asked for is absent from a file or a frame."""


class InvalidPixelsError(CaptureError):
    """A channel holds values outside its canonical range (NaN, Inf, out of bounds)."""


class NoMatchingProfileError(CaptureError):
    """No profile matches a capture folder; the message lists every candidate and why."""


class SchedulerError(GbufError, ConnectionError):
    """A Dask scheduler cannot be reached, or the cluster went away or kept losing workers during a run."""


class GbufWarning(UserWarning):
    """Base of the warnings gbuftools emits."""


class CheckFailedWarning(GbufWarning):
    """A profile ``[[checks]]`` item failed on a frame."""


class LossyCompressionWarning(GbufWarning):
    """A capture uses a lossy EXR codec, which shifts material values and mask labels."""


class OutputError(GbufError, OSError):
    """An output cannot be written (missing folder, no permission, disk full)."""


class OutputExistsError(OutputError, FileExistsError):
    """An output file exists and ``overwrite`` was not asked for."""


class FitError(GbufError, ValueError):
    """Rules cannot be fitted: a bad class, channel or holdout option, or a class with no pixels."""


class ExportError(GbufError, ValueError):
    """A dataset export cannot be made as asked (a class id a format cannot hold, an unknown format)."""


class GateError(GbufError, ValueError):
    """A regression gate cannot be evaluated: an unknown metric or class, or a file that is not a report."""


def reworded(err: GbufError, text: str) -> GbufError:
    """``err`` as a new error of its own class saying ``text`` (a message naming a URL rather than
    the local copy it was raised on), or ``err`` itself when ``text`` is its message or its class
    cannot be built from a message alone."""
    if text == str(err):
        return err
    try:
        return type(err)(text)
    except TypeError:
        return err
