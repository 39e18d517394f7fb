"""Preview overlays: class colours blended over a frame's base colour, as display (sRGB) bytes."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from gbuftools._typing import AnyArray
from gbuftools.classify import LabelMap
from gbuftools.frame import Frame
from gbuftools.profiles.ops import OPS
from gbuftools.rules import RuleSet

# srgb_to_linear's encoder switches from its linear to its power segment past this linear value.
# The two meet 3e-8 apart in float32 rather than exactly, so a byte is monotone in each piece
# but not across the knee, and each piece gets its own step table.
_KNEE = 0.0031308
_KNEE_BITS = int(np.float32(_KNEE).view(np.int32)) - (float(np.float32(_KNEE)) > _KNEE)
_ONE_BITS = int(np.float32(1.0).view(np.int32))
# The kernel's piece test, v > knee in float32, is then the encoder's float64 test of v.
_KNEE_F32 = float(np.int32(_KNEE_BITS).view(np.float32))
_GREY = np.full(3, 0.5, np.float32)


def display_bytes(linear: AnyArray, keep: AnyArray, mix: AnyArray) -> AnyArray:
    """The overlay's bytes in float32 arithmetic, as numpy evaluates it: ``linear`` (in [0, 1])
    sRGB-encoded, scaled by ``keep``, plus ``mix``, clipped, then rounded to 0-255."""
    shown = OPS["srgb_to_linear"].encode(linear, {})
    return np.floor(np.clip(keep * shown + mix, 0, 1) * np.float32(255) + np.float32(0.5))


def _steps(colors: tuple[tuple[int, int, int], ...], alpha: float) -> np.ndarray:
    """Step tables (1 + classes, 3, 2, 255) of :func:`display_bytes` for the kernel: row 0 is the
    base colour alone, row k its blend with class k - 1's colour; piece 0 covers [0, knee] and
    piece 1 (knee, 1]. Entry m - 1 is the piece's smallest float32 shown as byte m or more, found
    by bisection over the float32 bit patterns, which order non-negative floats by value."""
    keep = np.float32(1 - alpha)
    rows = 1 + len(colors)
    keeps = np.array([np.float32(1.0)] + [keep] * len(colors), np.float32)[:, None, None, None]
    mixes = np.zeros((rows, 3, 1, 1), np.float32)
    if colors:
        mixes[1:, :, 0, 0] = np.float32(alpha) * (np.array(colors, np.float32) / 255.0)
    shape = (rows, 3, 2, 255)
    wanted = np.broadcast_to(np.arange(1, 256, dtype=np.float32), shape)
    first = np.broadcast_to(np.array([0, _KNEE_BITS + 1])[:, None], shape).astype(np.int64)
    last = np.broadcast_to(np.array([_KNEE_BITS, _ONE_BITS])[:, None], shape).astype(np.int64)

    def reaches(bits: np.ndarray) -> np.ndarray:
        return display_bytes(bits.astype(np.int32).view(np.float32), keeps, mixes) >= wanted

    # lo is never a value that reaches its byte, hi always is (entries that cannot, +inf below).
    lo, hi = first - 1, last.copy()
    while np.any(open_ := hi - lo > 1):
        mid = (lo + hi) // 2
        ok = reaches(mid)
        hi, lo = np.where(open_ & ok, mid, hi), np.where(open_ & ~ok, mid, lo)
    steps = hi.astype(np.int32).view(np.float32).copy()
    steps[~reaches(last)] = np.inf
    return steps


def blend(base: AnyArray | None, labels: AnyArray, classes: Sequence[tuple[int, tuple[int, int, int]]], *,
          alpha: float = 0.55) -> AnyArray:
    """Bytes (H, W, 3) of class colours over linear ``base`` (H, W, 3) float32, or mid grey when
    None: a pixel whose uint16 label is one of ``classes`` (id, colour) shows
    ``(1 - alpha) * sRGB(base) + alpha * colour``, others ``sRGB(base)``; the base is clipped
    to [0, 1], NaN read as 0. Bytes equal :func:`display_bytes` per pixel; a kernel reads them
    off step tables, as a power function per pixel costs several times the PNG write."""
    from gbuftools.kernels import step_bytes

    if not 0 <= alpha <= 1:
        # Outside [0, 1] the blend falls as the base rises, and a step table needs it to rise.
        raise ValueError(f"alpha: expected a weight in [0, 1], found {alpha!r}")
    row_of = np.zeros(65536, np.int32)
    for row, (class_id, _) in enumerate(classes, 1):
        row_of[class_id] = row
    steps, starts = _tables(tuple(tuple(color) for _, color in classes), float(alpha))
    return step_bytes(_GREY if base is None else np.ascontiguousarray(base), labels, row_of, steps, _KNEE_F32,
                      starts=starts)


@functools.lru_cache(maxsize=16)
def _tables(colors: tuple[tuple[int, int, int], ...], alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """The step tables and where the kernel starts counting in each, made once per rule set."""
    from gbuftools.kernels import step_starts

    steps = _steps(colors, alpha)
    starts = step_starts(steps)
    steps.flags.writeable = False
    starts.flags.writeable = False
    return steps, starts


def preview(frame: Frame, label_map: LabelMap, rules: RuleSet, *, alpha: float = 0.55) -> AnyArray:
    """Class colours blended over the frame's base colour (sRGB for display), uint8 (H, W, 3); see :func:`blend`."""
    return blend(frame.channels.get("base_color"), label_map.labels, [(c.id, c.color) for c in rules.classes],
                 alpha=alpha)
