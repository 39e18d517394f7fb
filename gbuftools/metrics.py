"""Confusion matrices and the scores derived from them; no I/O."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gbuftools._defaults import DEFAULT_BOUNDARY_TOLERANCE
from gbuftools._typing import AnyArray, CountArray, IndexArray


def _ratio(num: int, den: int) -> float:
    return num / den if den else math.nan


@dataclass(frozen=True, slots=True)
class Confusion:
    """Pixel counts, **rows = truth, columns = prediction**, over class indices.

    Index 0 is ``unlabelled`` (no class); index k is ``names[k]``. Pixels whose
    truth is ignored are not counted, only tallied in ``ignored``. Adding two
    Confusions adds their counts, which is exact and order-independent, so a
    dataset's matrix is the sum of its frames'.
    """

    counts: CountArray
    names: tuple[str, ...]
    ignored: int = 0

    def __post_init__(self) -> None:
        k = len(self.names)
        if self.counts.shape != (k, k) or self.counts.dtype != np.int64:
            raise ValueError(f"counts must be int64 of shape {(k, k)}, found "
                             f"{self.counts.dtype} {self.counts.shape}")

    def __add__(self, other: Confusion) -> Confusion:
        if other.names != self.names:
            raise ValueError(f"cannot add confusions over different classes: {self.names} vs {other.names}")
        return Confusion(self.counts + other.counts, self.names, self.ignored + other.ignored)

    @classmethod
    def zeros(cls, names: tuple[str, ...]) -> Confusion:
        return cls(np.zeros((len(names), len(names)), dtype=np.int64), names)

    @property
    def total(self) -> int:
        return int(self.counts.sum())

    @property
    def pixel_accuracy(self) -> float:
        return _ratio(int(np.trace(self.counts)), self.total)

    def tp(self, k: int) -> int:
        return int(self.counts[k, k])

    def fp(self, k: int) -> int:
        return int(self.counts[:, k].sum() - self.counts[k, k])

    def fn(self, k: int) -> int:
        return int(self.counts[k, :].sum() - self.counts[k, k])

    def iou(self, k: int) -> float:
        """tp / (tp + fp + fn); NaN when the class is absent from truth and prediction."""
        return _ratio(self.tp(k), self.tp(k) + self.fp(k) + self.fn(k))

    def dice(self, k: int) -> float:
        return _ratio(2 * self.tp(k), 2 * self.tp(k) + self.fp(k) + self.fn(k))

    def precision(self, k: int) -> float:
        """NaN when nothing was predicted as the class."""
        return _ratio(self.tp(k), self.tp(k) + self.fp(k))

    def recall(self, k: int) -> float:
        """NaN when the class is absent from the truth."""
        return _ratio(self.tp(k), self.tp(k) + self.fn(k))

    def class_scores(self, k: int) -> dict[str, Any]:
        return {"iou": self.iou(k), "dice": self.dice(k), "precision": self.precision(k),
                "recall": self.recall(k), "tp": self.tp(k), "fp": self.fp(k), "fn": self.fn(k)}

    def mean_iou(self, include: tuple[int, ...] | None = None) -> float:
        """Mean IoU over class indices ``include`` (all classes but unlabelled by default).

        Classes whose IoU is undefined are left out, not counted as 0.
        """
        ks = include if include is not None else tuple(range(1, len(self.names)))
        values = [v for v in (self.iou(k) for k in ks) if not math.isnan(v)]
        return sum(values) / len(values) if values else math.nan


BOUNDARY_COLUMNS = ("matched_predicted", "predicted", "matched_true", "true")


@dataclass(frozen=True, slots=True)
class BoundaryCounts:
    """Boundary pixel counts per class index, for the boundary F-measure at ``tolerance`` pixels.

    ``counts[k]`` = (predicted boundary pixels of class k within ``tolerance`` px of a true
    one, predicted boundary pixels, true boundary pixels within ``tolerance`` px of a
    predicted one, true boundary pixels); see :func:`gbuftools.kernels.boundary_counts`
    for the definitions. Like :class:`Confusion`, adding two adds their counts, exactly
    and in any order, so a dataset's scores come from the sum of its frames'.
    """

    counts: CountArray
    names: tuple[str, ...]
    tolerance: int

    def __post_init__(self) -> None:
        k = len(self.names)
        if self.counts.shape != (k, 4) or self.counts.dtype != np.int64:
            raise ValueError(f"counts must be int64 of shape {(k, 4)}, found {self.counts.dtype} {self.counts.shape}")

    def __add__(self, other: BoundaryCounts) -> BoundaryCounts:
        if other.names != self.names or other.tolerance != self.tolerance:
            raise ValueError(f"cannot add boundary counts over different classes or tolerances: "
                             f"{self.names} at {self.tolerance} px vs {other.names} at {other.tolerance} px")
        return BoundaryCounts(self.counts + other.counts, self.names, self.tolerance)

    @classmethod
    def zeros(cls, names: tuple[str, ...], tolerance: int) -> BoundaryCounts:
        return cls(np.zeros((len(names), 4), dtype=np.int64), names, tolerance)

    def precision(self, k: int) -> float:
        """Share of predicted boundary pixels near a true one; NaN when none was predicted."""
        return _ratio(int(self.counts[k, 0]), int(self.counts[k, 1]))

    def recall(self, k: int) -> float:
        """Share of true boundary pixels near a predicted one; NaN when the truth has none."""
        return _ratio(int(self.counts[k, 2]), int(self.counts[k, 3]))

    def f(self, k: int) -> float:
        """2PR / (P + R); 0 when P + R = 0, NaN when either is undefined."""
        p, r = self.precision(k), self.recall(k)
        if math.isnan(p) or math.isnan(r):
            return math.nan
        return 2 * p * r / (p + r) if p + r else 0.0

    def class_scores(self, k: int) -> dict[str, Any]:
        return {"boundary_f": self.f(k), "boundary_precision": self.precision(k),
                "boundary_recall": self.recall(k)}

    def mean_f(self, include: tuple[int, ...] | None = None) -> float:
        """Mean boundary F over class indices ``include`` (all but unlabelled by default), defined ones only."""
        ks = include if include is not None else tuple(range(1, len(self.names)))
        values = [v for v in (self.f(k) for k in ks) if not math.isnan(v)]
        return sum(values) / len(values) if values else math.nan


def boundary_counts(labels: AnyArray, truth: IndexArray, *, class_ids: tuple[int, ...], names: tuple[str, ...],
                    tolerance: int = DEFAULT_BOUNDARY_TOLERANCE, ignore: tuple[int, ...] = ()) -> BoundaryCounts:
    """The boundary counts of a label map (class ids, uint16) against truth class indices (-1 = ignored).

    ``ignore`` lists class indices whose truth pixels are ignored (``ignore_in_eval``).
    """
    from gbuftools.kernels import boundary_counts as kernel

    counts = kernel(np.ascontiguousarray(labels), np.array(class_ids, np.uint16),
                    np.ascontiguousarray(truth), tolerance, ignore=ignore)
    return BoundaryCounts(counts, names, tolerance)
