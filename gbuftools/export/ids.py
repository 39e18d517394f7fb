"""The ``ids`` format: 16-bit PNG label maps of class ids (0 = unlabelled), beside classes.json."""

from __future__ import annotations

from pathlib import Path

from gbuftools.export.formats import ExportContext, Format, FrameLabels, Record
from gbuftools.io import write_image


class IdsFormat(Format):
    name = "ids"
    doc = "ids/<frame>.png: 16-bit grey PNG of class ids (0 = unlabelled, every id up to 65535 kept)"

    def frame_files(self, frame_id: str) -> list[str]:
        return [f"ids/{frame_id}.png"]

    def write_frame(self, staging: Path, frame: FrameLabels, ctx: ExportContext) -> Record | None:
        path = staging / "ids" / f"{frame.frame_id}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        # Always 16-bit, even when every id fits in 8 bits: a loader then never has to
        # guess the depth, and ids above 255 are never truncated.
        write_image(path, frame.labels.astype("uint16", copy=False))
        return None
