"""Instances of a label map: from an id channel intersected with each class mask, else connected components."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gbuftools._typing import AnyArray, BoolArray

# Connected components join pixels that touch by an edge or a corner (skimage's
# connectivity=2 in 2-D), the same neighbourhood the polygon tracer joins
# (find_contours with fully_connected="high"), so a component is one polygon part.
CONNECTIVITY = 8


@dataclass(frozen=True, slots=True)
class Instance:
    """One object of a thing class in one frame.

    ``source_id`` is the id channel's value the instance carries, or None when it
    is a connected component (no id channel, or id 0 there).
    """

    class_id: int
    mask: BoolArray
    source_id: int | None


def components(mask: BoolArray) -> list[BoolArray]:
    """The 8-connected components of a mask, in raster order of their first pixel."""
    from skimage.measure import label

    lab, n = label(mask, connectivity=2, return_num=True)
    return [lab == k for k in range(1, n + 1)]


def find_instances(labels: AnyArray, things: tuple[int, ...], ids: AnyArray | None) -> list[Instance]:
    """Instances of the thing classes ``things`` (class ids, in this order) in a label map.

    With an id channel ``ids``, an instance is one (class, id) pair: the pixels of
    the class holding that id, whether they are connected or not, because an object
    that another occludes in two parts is still one object. Id 0 means "no id"
    (Unreal clears CustomStencil to 0, Cryptomatte and object ids are 0 where
    nothing was drawn), so a class's pixels with id 0 fall back to connected
    components. Without an id channel every instance is a connected component.
    Instances come by class, then by ascending id, then components in raster order.
    """
    out: list[Instance] = []
    for cid in things:
        cls = labels == cid
        if not cls.any():
            continue
        if ids is None:
            out += [Instance(cid, m, None) for m in components(cls)]
            continue
        for value in np.unique(ids[cls]):
            part = cls & (ids == value)
            if value == 0:
                out += [Instance(cid, m, None) for m in components(part)]
            else:
                out.append(Instance(cid, part, int(value)))
    return out
