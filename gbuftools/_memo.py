"""A memo of values derived from long-lived objects, keyed by those objects' identities."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


class ByIdentity:
    """Values derived from long-lived objects that do not change (a profile's channel specs, a
    rule set, the cached read-only code tables), keyed by those objects' identities and some
    plain values, so a frame finds them without rebuilding or hashing the objects. An entry
    holds its objects, so an id is never reused under it."""

    def __init__(self, size: int) -> None:
        self._size = size
        self._entries: dict[tuple[Any, ...], tuple[tuple[object, ...], Any]] = {}

    def get(self, objects: tuple[object, ...], values: tuple[Any, ...], make: Callable[[], Any]) -> Any:
        key = (*map(id, objects), *values)
        hit = self._entries.get(key)
        if hit is not None and all(a is b for a, b in zip(hit[0], objects, strict=True)):
            return hit[1]
        value = make()
        if len(self._entries) >= self._size:
            self._entries.clear()
        self._entries[key] = (objects, value)
        return value

    def get_if_unchanging(self, objects: tuple[object, ...], values: tuple[Any, ...], make: Callable[[], Any]) -> Any:
        """:meth:`get` when every array among ``objects`` is :func:`unchanging`, the array it keeps
        read-only and its own; else ``make()`` afresh, as a value made from an array someone may
        still change is not one to remember."""
        if not all(unchanging(o) for o in objects if isinstance(o, np.ndarray)):
            return make()
        return self.get(objects, values, lambda: frozen(make()))


def frozen(value: Any) -> Any:
    """``value`` made read-only when it is an array, copied first when it is a view (whose
    base could still be written)."""
    if isinstance(value, np.ndarray):
        if value.base is not None:
            value = value.copy()
        value.flags.writeable = False
    return value


def unchanging(array: Any) -> bool:
    """Whether an array may be taken never to change, as a key or source of a memo: read-only
    and owning its memory. A read-only view still shows what is written through its base."""
    return not array.flags.writeable and array.base is None
