"""The ``voc`` format: 8-bit palette PNGs whose indices are the class ids and whose palette is the class colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gbuftools.errors import ExportError
from gbuftools.export.formats import ExportContext, Format, FrameLabels, Record
from gbuftools.export.png import palette_png
from gbuftools.io import write_bytes_atomic

# PASCAL VOC marks object boundaries and "difficult" regions with index 255
# ("void"), which its loaders ignore. Boundaries are not drawn here, so 255 never
# appears unless a class has id 255, which VOC loaders would then ignore.
VOC_VOID = 255


def palette(ctx: ExportContext) -> list[tuple[int, int, int]]:
    """Entries 0..max class id: class colours, black for 0 (unlabelled) and unused ids."""
    top = max((c.id for c in ctx.rules.classes), default=0)
    entries = [(0, 0, 0)] * (top + 1)
    for c in ctx.rules.classes:
        entries[c.id] = (int(c.color[0]), int(c.color[1]), int(c.color[2]))
    return entries


def check_8bit(ctx: ExportContext, fmt: str) -> None:
    big = [c for c in ctx.rules.classes if c.id > 255]
    if big:
        listed = ", ".join(f"{c.name!r} (id {c.id})" for c in big)
        raise ExportError(f"{ctx.rules.path}: format {fmt} stores class ids in 8 bits (0-255), but class "
                          f"{listed} does not fit; renumber the class or export format ids (16-bit)")


class VocFormat(Format):
    name = "voc"
    doc = ("voc/SegmentationClass/<frame>.png: 8-bit palette PNG, index = class id, palette = class colours "
           "(255 is VOC's void label; no boundaries are drawn)")

    def check(self, ctx: ExportContext) -> None:
        check_8bit(ctx, self.name)

    def frame_files(self, frame_id: str) -> list[str]:
        return [f"voc/SegmentationClass/{frame_id}.png"]

    def write_frame(self, staging: Path, frame: FrameLabels, ctx: ExportContext) -> Record | None:
        path = staging / "voc" / "SegmentationClass" / f"{frame.frame_id}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, palette_png(frame.labels.astype(np.uint8), palette(ctx)))
        return None
