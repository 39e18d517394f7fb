"""The ``cityscapes`` format: ``*_gtFine_labelIds.png``, ``*_gtFine_color.png`` and ``*_gtFine_instanceIds.png``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gbuftools.errors import ExportError
from gbuftools.export.formats import ExportContext, Format, FrameLabels, Record
from gbuftools.export.voc import check_8bit, palette
from gbuftools.io import write_image

# cityscapesScripts/preparation/json2instanceImg.py: "The integer part of a division
# by 1000 of each ID provides the class ID ... The remainder is the instance ID"; the
# instances of a class are numbered from 0 (26000, 26001, ...), and pixels of classes
# without instances keep their class id. The file is 16-bit, so id * 1000 + k <= 65535.
INSTANCE_FACTOR = 1000
MAX_16BIT = 65535


class CityscapesFormat(Format):
    name = "cityscapes"
    doc = ("cityscapes/<frame>_gtFine_labelIds.png (8-bit class ids), _gtFine_color.png (class colours), "
           "_gtFine_instanceIds.png (16-bit: class id * 1000 + instance number for things, class id otherwise)")

    def check(self, ctx: ExportContext) -> None:
        check_8bit(ctx, self.name)
        big = [ctx.cls(cid) for cid in ctx.things if cid * INSTANCE_FACTOR > MAX_16BIT]
        if big:
            listed = ", ".join(f"{c.name!r} (id {c.id})" for c in big)
            raise ExportError(f"{ctx.rules.path}: format cityscapes encodes instances as class id * 1000 + "
                              f"instance number in 16 bits, so a thing class id must be at most 65; class "
                              f"{listed} is larger; renumber it or list it under --stuff")

    def frame_files(self, frame_id: str) -> list[str]:
        return [f"cityscapes/{frame_id}_gtFine_{kind}.png" for kind in ("labelIds", "color", "instanceIds")]

    def write_frame(self, staging: Path, frame: FrameLabels, ctx: ExportContext) -> Record | None:
        folder = staging / "cityscapes"
        folder.mkdir(parents=True, exist_ok=True)
        labels = frame.labels
        write_image(folder / f"{frame.frame_id}_gtFine_labelIds.png", labels.astype(np.uint8))
        colours = np.array(palette(ctx), np.uint8)
        write_image(folder / f"{frame.frame_id}_gtFine_color.png", colours[labels])
        instance_ids = labels.astype(np.int64)
        counts: dict[int, int] = {}
        for inst in frame.instances:
            k = counts.get(inst.class_id, 0)
            counts[inst.class_id] = k + 1
            value = inst.class_id * INSTANCE_FACTOR + k
            if value > MAX_16BIT:
                raise ExportError(f"frame {frame.frame_id}: class {ctx.cls(inst.class_id).name!r} has more "
                                  f"than {MAX_16BIT - inst.class_id * INSTANCE_FACTOR + 1} instances, which "
                                  "Cityscapes' 16-bit instanceIds cannot number")
            instance_ids[inst.mask] = value
        write_image(folder / f"{frame.frame_id}_gtFine_instanceIds.png", instance_ids.astype(np.uint16))
        return None
