"""Rule sets: classes as unions of boxes over canonical channels, loaded strictly from TOML."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools._memo import ByIdentity, frozen
from gbuftools._toml import Table, read_toml
from gbuftools._typing import AnyArray
from gbuftools.channels import CHANNELS, split_component, suggest
from gbuftools.errors import RulesError

FORMAT = "gbuftools-rules"
FORMAT_VERSIONS = (1,)
MAX_BOXES = 4096
# float32 holds every integer up to 2^24 exactly; the kernel compares in float32.
MAX_EXACT_INTEGER = 2**24

# A qualitative palette (Sasha Trubetskoy's 20 distinct colours) for classes
# that give no colour of their own.
PALETTE = (
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
    (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128),
    (220, 190, 255), (170, 110, 40), (255, 250, 200), (128, 0, 0), (170, 255, 195),
    (128, 128, 0), (255, 215, 180), (0, 0, 128), (128, 128, 128),
)


@dataclass(frozen=True, slots=True)
class Box:
    """Closed intervals per channel reference (``roughness``, ``base_color.g``); unlisted = unbounded."""

    bounds: tuple[tuple[str, float, float], ...]

    def to_dict(self) -> dict[str, list[float]]:
        return {ref: [lo, hi] for ref, lo, hi in self.bounds}


@dataclass(frozen=True, slots=True)
class ClassDef:
    id: int
    name: str
    color: tuple[int, int, int]
    boxes: tuple[Box, ...]
    ignore_in_eval: bool = False


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """How truth is read from an integer channel of the same dump.

    Either ``values`` map the channel's values to classes, or ``names`` map
    name patterns (``fnmatch``, case-sensitive: ``Plant*``, ``Leaf_??``) to
    classes through the frame's id → name map (a Cryptomatte manifest);
    ``ignore_names`` are patterns of names not scored.
    """

    channel: str
    values: tuple[tuple[str, tuple[int, ...]], ...]
    ignore: tuple[int, ...] = ()
    names: tuple[tuple[str, tuple[str, ...]], ...] = ()
    ignore_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class CompiledRules:
    """Dense arrays for the kernel.

    ``lo``/``hi`` are float32 (B, C) with ±inf for unbounded sides, over the
    channel references in ``refs``; ``box_class`` holds each box's class index
    (1-based, 0 = unlabelled); ``class_ids[index]`` is the label written.
    """

    refs: tuple[str, ...]
    lo: AnyArray
    hi: AnyArray
    box_class: AnyArray
    class_ids: AnyArray


_COMPILED = ByIdentity(64)


@dataclass(frozen=True, slots=True)
class RuleSet:
    """An ordered list of classes; the first class whose box matches a pixel wins.

    With ``on_overlap = "error"`` a pixel matched by two classes is an error
    instead. ``ignore_id`` is the label-image value that means "not scored".
    """

    id: str
    classes: tuple[ClassDef, ...]
    on_overlap: str
    ignore_id: int | None
    ground_truth: GroundTruth | None
    path: str
    digest: str

    def key_of(self, channel: str) -> str:
        """The key path of the first place this file reads a canonical channel
        (``classes[1].boxes[0].emissive.r``, or ``ground_truth.channel``), for errors."""
        for i, c in enumerate(self.classes):
            for j, b in enumerate(c.boxes):
                for ref, _, _ in b.bounds:
                    if ref.split(".")[0] == channel:
                        return f"classes[{i}].boxes[{j}].{ref}"
        return "ground_truth.channel"

    @property
    def channels(self) -> tuple[str, ...]:
        """Canonical channel names the boxes read, in first-use order."""
        refs = [ref.split(".")[0] for c in self.classes for b in c.boxes for ref, _, _ in b.bounds]
        return tuple(dict.fromkeys(refs))

    @property
    def refs(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(ref for c in self.classes for b in c.boxes for ref, _, _ in b.bounds))

    def compile(self) -> CompiledRules:
        """The dense arrays, made once per rule set and read-only: classification asks for
        them on every frame."""
        return _COMPILED.get((self,), (), self._compile)

    def _compile(self) -> CompiledRules:
        refs = self.refs
        boxes = [(i + 1, b) for i, c in enumerate(self.classes) for b in c.boxes]
        lo = np.full((len(boxes), len(refs)), -np.inf, dtype=np.float32)
        hi = np.full((len(boxes), len(refs)), np.inf, dtype=np.float32)
        for b, (_, box) in enumerate(boxes):
            for ref, blo, bhi in box.bounds:
                lo[b, refs.index(ref)] = blo
                hi[b, refs.index(ref)] = bhi
        box_class = np.array([k for k, _ in boxes], dtype=np.int32)
        class_ids = np.array([0, *(c.id for c in self.classes)], dtype=np.uint16)
        return CompiledRules(refs=refs, lo=frozen(lo), hi=frozen(hi), box_class=frozen(box_class),
                             class_ids=frozen(class_ids))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "format": FORMAT, "format_version": 1, "id": self.id, "on_overlap": self.on_overlap,
            "classes": [{"name": c.name, "id": c.id, "color": list(c.color),
                         "ignore_in_eval": c.ignore_in_eval,
                         "boxes": [b.to_dict() for b in c.boxes]} for c in self.classes],
        }
        if self.ignore_id is not None:
            out["ignore_id"] = self.ignore_id
        if self.ground_truth is not None:
            gt = self.ground_truth
            out["ground_truth"] = {"channel": gt.channel}
            if gt.names:
                out["ground_truth"]["names"] = {k: list(v) for k, v in gt.names}
                out["ground_truth"]["ignore_names"] = list(gt.ignore_names)
            else:
                out["ground_truth"]["classes"] = {k: list(v) for k, v in gt.values}
                out["ground_truth"]["ignore"] = list(gt.ignore)
        return out


def _interval(box: Table, ref: str) -> tuple[float, float]:
    value = box.data[ref]
    if not isinstance(value, list):
        raise box.fail(ref, f"expected an interval [lo, hi], found {value!r}")
    if len(value) != 2:
        raise box.fail(ref, f"an interval has exactly two bounds [lo, hi], found {len(value)}"
                       + (" (empty interval)" if not value else f": {value!r}"))
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise box.fail(ref, f"bounds must be numbers, found {v!r}")
    lo, hi = float(value[0]), float(value[1])
    if math.isnan(lo) or math.isnan(hi):
        raise box.fail(ref, "a bound is NaN")
    if lo > hi:
        raise box.fail(ref, f"inverted interval [{value[0]}, {value[1]}]: lo must be <= hi")
    if lo == -math.inf and hi == math.inf:
        # The kernel leaves unbounded channels untested; refusing [-inf, inf] keeps
        # "NaN is inside no interval" true for every interval a file can state.
        raise box.fail(ref, "interval [-inf, inf] bounds nothing: leave the channel out of "
                            "the box to leave it unbounded")
    try:
        channel, _ = split_component(ref)
    except KeyError as err:
        raise box.fail(ref, str(err.args[0])) from None
    if channel.is_integer and max(abs(lo) if math.isfinite(lo) else 0,
                                  abs(hi) if math.isfinite(hi) else 0) > MAX_EXACT_INTEGER:
        raise box.fail(ref, f"integer bounds above {MAX_EXACT_INTEGER} are not supported "
                            "(the kernel compares in float32)")
    # Comparisons with an infinite side are exact, so a half-open interval such as
    # [1.5, inf] on roughness is caught too.
    if hi < channel.lo or lo > channel.hi:
        raise box.fail(ref, f"interval [{lo}, {hi}] lies outside the channel's range "
                            f"[{channel.lo}, {channel.hi}]: the box can never match")
    return lo, hi


def _flatten_components(box: dict[str, Any]) -> dict[str, Any]:
    """TOML reads ``{ base_color.g = [0, 1] }`` as ``{base_color: {g: [0, 1]}}``; rules
    mean the component reference ``base_color.g``, as the quoted form spells it."""
    out: dict[str, Any] = {}
    for key, value in box.items():
        if isinstance(value, dict):
            for comp, interval in value.items():
                out[f"{key}.{comp}"] = interval
        else:
            out[key] = value
    return out


def _color(t: Table, index: int) -> tuple[int, int, int]:
    value = t.get("color", list, None)
    if value is None:
        return PALETTE[index % len(PALETTE)]
    if len(value) != 3 or not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255
                                  for v in value):
        raise t.fail("color", f"expected [r, g, b] with integers 0-255, found {value!r}")
    return (value[0], value[1], value[2])


def parse_rules(data: dict[str, Any], source: str, *, default_id: str = "rules") -> RuleSet:
    """Validate a rules file's content; ``source`` names it in every error."""
    top = Table(data, "", source, RulesError)
    fmt = top.get("format", str, FORMAT)
    if fmt != FORMAT:
        raise top.fail("format", f"expected {FORMAT!r}, found {fmt!r}")
    version = top.get("format_version", int, 1)
    if version not in FORMAT_VERSIONS:
        raise top.fail("format_version", f"supported versions: {FORMAT_VERSIONS}, found {version}")
    rid = top.get("id", str, default_id)
    top.get("description", str, "")
    on_overlap = top.choice("on_overlap", ("first", "error"), "first")
    ignore_id = top.get("ignore_id", int, None)
    if ignore_id is not None and not 0 < ignore_id <= 65535:
        raise top.fail("ignore_id", f"expected an integer 1-65535, found {ignore_id}")

    classes: list[ClassDef] = []
    seen_ids: dict[int, str] = {}
    total_boxes = 0
    for i, ct in enumerate(top.tables("classes", required=True)):
        name = ct.get("name", str)
        cid = ct.get("id", int)
        if not 1 <= cid <= 65535:
            raise ct.fail("id", f"class ids are 1-65535 (0 means unlabelled), found {cid}")
        if cid == ignore_id:
            raise ct.fail("id", f"id {cid} is the ignore_id")
        if cid in seen_ids:
            raise ct.fail("id", f"duplicate class id {cid} (already used by {seen_ids[cid]!r})")
        if name in {c.name for c in classes}:
            raise ct.fail("name", f"duplicate class name {name!r}")
        seen_ids[cid] = name
        boxes = []
        items = ct.get("boxes", list)
        if total_boxes + len(items) > MAX_BOXES:
            # Counted before any box is parsed: a generated file may hold millions.
            raise ct.fail("boxes", f"more than {MAX_BOXES} boxes in all: {len(items)} boxes here, "
                                   f"{total_boxes + len(items)} with the classes before")
        for j, item in enumerate(items):
            if not isinstance(item, dict):
                raise ct.fail("boxes", f"item {j}: expected a table such as "
                                       f"{{ roughness = [0.2, 0.6] }}, found {item!r}")
            item = _flatten_components(item)
            bt = Table(item, f"{ct.where('boxes')}[{j}]", source, RulesError)
            if not item:
                raise bt.fail(None, "empty box: it bounds nothing and would match every valid "
                                    "pixel; give at least one interval")
            bounds = tuple((ref, *_interval(bt, ref)) for ref in item)
            boxes.append(Box(bounds))  # type: ignore[arg-type]
        total_boxes += len(boxes)
        classes.append(ClassDef(cid, name, _color(ct, i), tuple(boxes),
                                ct.get("ignore_in_eval", bool, False)))
        ct.get("description", str, "")
        ct.finish()
    if not classes:
        raise top.fail("classes", "a rules file defines at least one class")

    gt = None
    gtt = top.table("ground_truth", required=False)
    if gtt is not None:
        channel = gtt.get("channel", str)
        if channel not in CHANNELS or not CHANNELS[channel].is_integer:
            ints = [n for n, c in CHANNELS.items() if c.is_integer]
            raise gtt.fail("channel", f"expected an integer canonical channel ({', '.join(ints)}), "
                                      f"found {channel!r}" + suggest(channel, ints))
        if "names" in gtt.data:
            if "classes" in gtt.data or "ignore" in gtt.data:
                raise gtt.fail("names", "give [ground_truth.classes] (channel values) or "
                                        "[ground_truth.names] (name patterns), not both; with names, "
                                        "ignore_names takes patterns")
            gt = _name_truth(gtt, channel, seen_ids)
        else:
            vmax = int(CHANNELS[channel].hi)
            mapping = gtt.table("classes")
            assert mapping is not None
            owner: dict[int, str] = {}
            values = []
            for cname in mapping.data:
                if cname not in seen_ids.values():
                    raise mapping.fail(cname, "not a class of this file"
                                       + suggest(cname, list(seen_ids.values())))
                vals = mapping.get(cname, list)
                for v in vals:
                    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= vmax:
                        raise mapping.fail(cname, f"values must be integers 0-{vmax} ({channel}), "
                                                  f"found {v!r}")
                    if v in owner:
                        raise mapping.fail(cname, f"value {v} already belongs to class {owner[v]!r}")
                    owner[v] = cname
                values.append((cname, tuple(vals)))
            mapping.finish(tuple(mapping.data))
            ignore = []
            for v in gtt.get("ignore", list, []):
                if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= vmax:
                    raise gtt.fail("ignore", f"values must be integers 0-{vmax}, found {v!r}")
                if v in owner:
                    raise gtt.fail("ignore", f"value {v} is also mapped to class {owner[v]!r}")
                ignore.append(v)
            gtt.finish()
            gt = GroundTruth(channel, tuple(values), tuple(ignore))
    top.finish()
    digest = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()
    return RuleSet(rid, tuple(classes), on_overlap, ignore_id, gt, source, digest)


def _patterns(t: Table, key: str) -> tuple[str, ...]:
    pats = t.str_list(key)
    for i, pat in enumerate(pats):
        if not pat:
            raise t.fail(key, f"item {i}: an empty pattern matches no name")
    return pats


def _name_truth(gtt: Table, channel: str, seen_ids: dict[int, str]) -> GroundTruth:
    """``[ground_truth.names]``: class → fnmatch patterns over the channel's names."""
    mapping = gtt.table("names")
    assert mapping is not None
    if not mapping.data:
        raise mapping.fail(None, "maps no class to names; give e.g. foliage = [\"Plant*\"]")
    names = []
    owner: dict[str, str] = {}
    for cname in mapping.data:
        if cname not in seen_ids.values():
            raise mapping.fail(cname, "not a class of this file" + suggest(cname, list(seen_ids.values())))
        pats = _patterns(mapping, cname)
        if not pats:
            raise mapping.fail(cname, "an empty list matches no name")
        for pat in pats:
            if pat in owner:
                raise mapping.fail(cname, f"pattern {pat!r} already belongs to class {owner[pat]!r}")
            owner[pat] = cname
        names.append((cname, pats))
    mapping.finish(tuple(mapping.data))
    ignore_names = _patterns(gtt, "ignore_names") if "ignore_names" in gtt.data else ()
    gtt.finish()
    return GroundTruth(channel, (), (), tuple(names), ignore_names)


def load_rules(path: str | Path) -> RuleSet:
    """Load and validate a rules TOML file."""
    path = Path(path)
    return parse_rules(read_toml(path, RulesError, "rules file"), str(path), default_id=path.stem)
