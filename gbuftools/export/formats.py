"""The export format registry: what each format writes per frame and per export, and its checks."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gbuftools._typing import AnyArray
from gbuftools.export.instances import Instance
from gbuftools.io import write_bytes_atomic
from gbuftools.rules import ClassDef, RuleSet


@dataclass(frozen=True, slots=True)
class ExportContext:
    """What every writer needs besides one frame: the rules, which classes are things, the polygon tolerance."""

    rules: RuleSet
    things: tuple[int, ...]
    tolerance: float

    def cls(self, class_id: int) -> ClassDef:
        return next(c for c in self.rules.classes if c.id == class_id)

    @property
    def stuff(self) -> tuple[int, ...]:
        return tuple(c.id for c in self.rules.classes if c.id not in self.things)


@dataclass(frozen=True, slots=True)
class FrameLabels:
    """One frame's labels as the writers see them. ``index`` is the 1-based image id;
    ``image`` the exported image's path relative to the export folder."""

    frame_id: str
    index: int
    labels: AnyArray
    instances: Sequence[Instance]
    image: str

    @property
    def size(self) -> tuple[int, int]:
        return (int(self.labels.shape[0]), int(self.labels.shape[1]))


Record = dict[str, Any]


class Format:
    """One export format. Subclasses set ``name``, ``doc`` and ``aggregates`` and write files."""

    name = ""
    doc = ""
    aggregates: tuple[str, ...] = ()
    # Whether the aggregate files hold per-frame records (read back on resume).
    records = False

    def check(self, ctx: ExportContext) -> None:
        """Refuse, before any pixel is read, rules this format cannot hold."""

    def frame_files(self, frame_id: str) -> list[str]:
        raise NotImplementedError

    def write_frame(self, staging: Path, frame: FrameLabels, ctx: ExportContext) -> Record | None:
        """Write one frame's files into ``staging``; return what the aggregate files need of it."""
        raise NotImplementedError

    def write_aggregates(self, staging: Path, frames: Sequence[tuple[FrameLabels | None, str, int, Record | None]],
                         ctx: ExportContext) -> None:
        """Write the files that cover every frame from (frame or None, frame id, index, record)."""

    def read_records(self, out: Path) -> dict[str, Record]:
        """Per-frame records by frame id, read back from an existing export's aggregate files."""
        return {}


def write_json(path: Path, doc: Any) -> None:
    """JSON with a fixed layout (keys in insertion order, two-space indent, newline at the end)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode())


def write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, text.encode())


def registry() -> dict[str, Format]:
    """Every export format by name, in the order the CLI lists them."""
    from gbuftools.export.cityscapes import CityscapesFormat
    from gbuftools.export.coco import CocoFormat, CocoPanopticFormat
    from gbuftools.export.ids import IdsFormat
    from gbuftools.export.voc import VocFormat
    from gbuftools.export.yolo import YoloFormat

    formats: list[Format] = [IdsFormat(), VocFormat(), CityscapesFormat(), CocoFormat(), CocoPanopticFormat(),
                             YoloFormat()]
    return {f.name: f for f in formats}


