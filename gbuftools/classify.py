"""Applying a rule set to a frame: label maps, truth indices and their confusion in one kernel pass."""

from __future__ import annotations

from dataclasses import dataclass
from fnmatch import fnmatchcase

import numpy as np

from gbuftools._memo import ByIdentity, frozen
from gbuftools._typing import AnyArray, IndexArray, LabelArray
from gbuftools.channels import split_component
from gbuftools.errors import CaptureError, RulesError
from gbuftools.frame import Coded, Frame, ValidTests
from gbuftools.metrics import Confusion
from gbuftools.rules import GroundTruth, RuleSet


@dataclass(frozen=True, slots=True)
class LabelMap:
    """Class ids per pixel (0 = unlabelled) and the rules that made them."""

    labels: LabelArray
    rules_id: str
    rules_digest: str


def class_names(rules: RuleSet) -> tuple[str, ...]:
    """Names by class index: ``unlabelled`` first, then the rules' classes in order."""
    return ("unlabelled", *(c.name for c in rules.classes))


def _planes(frame: Frame, refs: tuple[str, ...]) -> AnyArray:
    h, w = frame.size
    planes = np.empty((len(refs), h, w), dtype=np.float32)
    for i, ref in enumerate(refs):
        channel, comp = split_component(ref)
        frame.require(channel.name)
        data = frame.channels[channel.name]
        planes[i] = data if comp is None else data[..., comp]
    return planes


def _lookup(values: AnyArray, keys: AnyArray, mapped: AnyArray, default: int) -> IndexArray:
    """Map each value through sorted ``keys`` → ``mapped``, ``default`` where absent."""
    if keys.size == 0:
        return np.full(values.shape, default, dtype=np.int32)
    if values.dtype in (np.uint8, np.uint16):
        # Small integer channels (stencil, 16-bit labels): one table indexed by the
        # value, a single gather instead of a binary search per pixel.
        from gbuftools.kernels import gather_int

        table = np.full(np.iinfo(values.dtype).max + 1, default, dtype=np.int32)
        inside = keys <= np.iinfo(values.dtype).max
        table[keys[inside]] = mapped[inside]
        return gather_int(table, values)
    values = values.astype(np.int64)
    pos = np.clip(np.searchsorted(keys, values), 0, keys.size - 1)
    hit = keys[pos] == values
    return np.where(hit, mapped[pos], default).astype(np.int32)


@dataclass(frozen=True, slots=True)
class CodedTruth:
    """Truth as an id channel's stored codes and the class index of every code (-1 = ignored):
    ``table[codes]`` is what :func:`truth_from_channel` returns, without making it."""

    codes: AnyArray
    table: IndexArray

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.codes.shape)

    def indices(self, *, narrow: bool = False) -> IndexArray:
        """``table[codes]``: int32, or with ``narrow`` int8 when every class index fits (up to 127
        classes), a quarter of the bytes for a kernel that reads them (boundary counts)."""
        from gbuftools.kernels import gather_int

        table = self.table
        if narrow and table.size and int(table.min()) >= -128 and int(table.max()) <= 127:
            table = table.astype(np.int8)
        return gather_int(table, self.codes)


def coded_truth(frame: Frame, rules: RuleSet) -> CodedTruth | None:
    """The truth of :func:`truth_from_channel` as codes and a per-code table, when the
    rules' truth channel is held as codes (an 8/16-bit stencil); None otherwise."""
    gt = rules.ground_truth
    if gt is None or gt.channel not in frame.coded:
        return None
    coded = frame.coded[gt.channel]

    def make() -> IndexArray:
        return _lookup(coded.table, *_truth_pairs(frame, rules), 0)

    # Names map through this frame's manifest, so their table is this frame's alone.
    table = make() if gt.names else _TRUTH_TABLES.get_if_unchanging((rules, coded.table), (), make)
    coded.verify(lambda: frame.valid)
    return CodedTruth(coded.codes, table)


# The class index of every code of a truth channel's code table, per rule set and table.
_TRUTH_TABLES = ByIdentity(64)
# A truth table with ignore_in_eval applied, per table and rule set.
_SCORED_TABLES = ByIdentity(64)


def _truth_pairs(frame: Frame, rules: RuleSet) -> tuple[AnyArray, IndexArray]:
    """Sorted truth values and the class index each maps to."""
    gt = rules.ground_truth
    assert gt is not None
    frame.require(gt.channel)
    index = {c.name: i + 1 for i, c in enumerate(rules.classes)}
    if gt.names:
        pairs = _name_pairs(frame, rules, gt, index)
    else:
        pairs = sorted([(v, index[name]) for name, vals in gt.values for v in vals] +
                       [(v, -1) for v in gt.ignore])
    return np.array([p[0] for p in pairs], dtype=np.int64), np.array([p[1] for p in pairs], dtype=np.int32)


def truth_from_channel(frame: Frame, rules: RuleSet) -> IndexArray:
    """Truth class indices from the rules' ``[ground_truth]`` channel (-1 = ignored)."""
    gt = rules.ground_truth
    if gt is None:
        raise RulesError(f"{rules.path}: no [ground_truth] table; add one or pass label images (--gt-dir)")
    coded = coded_truth(frame, rules)
    if coded is not None:
        # The class of every code, then one gather: the id array itself is never made.
        return coded.indices()
    keys, mapped = _truth_pairs(frame, rules)
    return _lookup(frame.channels[gt.channel], keys, mapped, 0)


def _name_pairs(frame: Frame, rules: RuleSet, gt: GroundTruth,
                index: dict[str, int]) -> list[tuple[int, int]]:
    """(id, class index) pairs from the frame's names → ids and the rules' name patterns.

    A name matching patterns of two classes (or a class and ``ignore_names``),
    two names of different classes sharing one id, and a pattern that matches no
    name of the frame's manifest are errors: Cryptomatte manifests list every
    object (material) of the render, visible in the frame or not, so a pattern
    that matches nothing is a typo rather than an absent object, and would
    otherwise score an empty class silently.
    """
    names = frame.meta.names.get(gt.channel)
    if names is None:
        why = frame.meta.unnamed.get(gt.channel) or (
            f"profile {frame.meta.profile_id} decodes {gt.channel} without names; names come from a "
            "Cryptomatte manifest (a channel with names = \"cryptomatte\", e.g. profile blender with "
            "its default --option ids=cryptomatte)")
        raise RulesError(f"{rules.path}: [ground_truth.names] needs names for channel {gt.channel!r}, "
                         f"but frame {frame.id} has none: {why}")
    used: set[str] = set()
    by_id: dict[int, tuple[int, str]] = {}
    for name, ident in sorted(names.items()):
        hits = {(cname, pat) for cname, pats in gt.names for pat in pats if fnmatchcase(name, pat)}
        hits |= {("(ignore_names)", pat) for pat in gt.ignore_names if fnmatchcase(name, pat)}
        used |= {pat for _, pat in hits}
        owners = sorted({cname for cname, _ in hits})
        if len(owners) > 1:
            detail = ", ".join(f"{c} ({pat!r})" for c, pat in sorted(hits))
            raise RulesError(f"{rules.path}: frame {frame.id}: {gt.channel} name {name!r} matches the "
                             f"patterns of several classes: {detail}; make the patterns disjoint")
        if not owners:
            continue
        value = -1 if owners[0] == "(ignore_names)" else index[owners[0]]
        if ident in by_id and by_id[ident][0] != value:
            raise RulesError(f"{rules.path}: frame {frame.id}: {gt.channel} names {by_id[ident][1]!r} and "
                             f"{name!r} share the id 0x{ident:08x} (a hash collision) but belong to "
                             "different classes; rename one of them")
        by_id[ident] = (value, name)
    patterns = [(c, p) for c, pats in gt.names for p in pats] + [("ignore_names", p) for p in gt.ignore_names]
    unmatched = [f"{p!r} ({c})" for c, p in patterns if p not in used]
    if unmatched:
        shown = ", ".join(repr(n) for n in sorted(names)[:12]) + (" …" if len(names) > 12 else "")
        raise RulesError(f"{rules.path}: frame {frame.id}: pattern(s) {', '.join(unmatched)} match no "
                         f"{gt.channel} name of the frame's manifest ({len(names)} names: "
                         f"{shown or 'none'}); patterns are case-sensitive fnmatch")
    return sorted((ident, value) for ident, (value, _) in by_id.items())


def truth_from_labels(labels: AnyArray, rules: RuleSet, *, source: str) -> IndexArray:
    """Truth class indices from a label image of class ids (0 = unlabelled).

    ``ignore_id`` pixels and classes marked ``ignore_in_eval`` become -1; any
    other id that is not a class of the rules is an error naming the file.
    """
    known = {0: 0, **{c.id: i + 1 for i, c in enumerate(rules.classes)}}
    for c in rules.classes:
        if c.ignore_in_eval:
            known[c.id] = -1
    if rules.ignore_id is not None:
        known[rules.ignore_id] = -1
    present = np.unique(labels)
    unknown = [int(v) for v in present if int(v) not in known]
    if unknown:
        raise CaptureError(f"{source}: label value(s) {unknown[:10]} are not class ids of "
                           f"{rules.path} (ids: {sorted(k for k in known if k)}); set ignore_id "
                           "for a void label")
    keys = np.array(sorted(known), dtype=np.int64)
    mapped = np.array([known[k] for k in sorted(known)], dtype=np.int32)
    return _lookup(labels.astype(np.uint16) if labels.max(initial=0) < 65536 else labels, keys, mapped, 0)


def ignore_in_eval(truth: IndexArray, rules: RuleSet) -> IndexArray:
    """Truth with the pixels of ``ignore_in_eval`` classes set to -1 (ignored)."""
    skip = [i + 1 for i, c in enumerate(rules.classes) if c.ignore_in_eval]
    return np.where(np.isin(truth, skip), -1, truth).astype(np.int32) if skip else truth


# Box tables by rules digest and the code tables they were built from (kept alive here, so
# their ids stay theirs); a run reuses one entry for every frame.
_LUT_CACHE: dict[tuple[object, ...], tuple[tuple[AnyArray, ...], AnyArray, int | None]] = {}
_LUT_CACHE_SIZE = 32


@dataclass(frozen=True, slots=True)
class _CodeInputs:
    """What the table kernel reads for a frame: one code array per channel the boxes read
    (then one per coded validity test, when ``tests`` are run in the pass), their tables,
    the table bit that marks codes to check (None when nothing is marked), the coded
    channels of the boxes, and the validity tests the pass runs (None: it reads
    ``frame.valid``)."""

    codes: tuple[AnyArray, ...]
    luts: AnyArray
    flag_bit: int | None
    coded: list[Coded]
    tests: ValidTests | None


def _code_inputs(frame: Frame, rules: RuleSet, refs: tuple[str, ...], lo: AnyArray,
                 hi: AnyArray) -> _CodeInputs | None:
    """The table kernel's inputs, or None when the float path must be used: a ref that is
    not a coded scalar channel, more boxes than a table word holds, or overlap checking
    (which the table kernel does not do). A frame whose validity is not computed yet has
    its tests run in the pass when their codes are of the boxes' code type and a table bit
    is left above the boxes to mark what they must check."""
    from gbuftools.kernels import LUT_SIZE, MAX_LUT_BOXES, build_luts, narrow_luts

    if rules.on_overlap == "error" or not refs or lo.shape[0] > MAX_LUT_BOXES:
        return None
    coded = []
    for ref in refs:
        channel, comp = split_component(ref)
        c = frame.coded.get(channel.name)
        if comp is not None or c is None:
            return None
        coded.append(c)
    codes = tuple(c.codes for c in coded)
    if len({c.dtype for c in codes}) > 1:
        codes = tuple(c.astype(np.uint16) for c in codes)
    n_boxes = lo.shape[0]
    tests = frame.pending_valid
    if tests is not None and (n_boxes >= MAX_LUT_BOXES or any(c.dtype != codes[0].dtype for c, _ in tests.coded)):
        tests = None
    keeps = () if tests is None else tuple(k for _, k in tests.coded)
    tables = tuple(c.table for c in coded)
    with_plane = tests is not None and tests.plane is not None
    key = (rules.digest, refs, *(id(t) for t in tables), *(id(k) for k in keeps), with_plane)
    hit = _LUT_CACHE.get(key)
    if hit is None or any(a is not b for a, b in zip(hit[0], (*tables, *keeps), strict=True)):
        values = []
        for t in tables:
            v = np.full(LUT_SIZE, np.nan, np.float32)
            # Integer tables mark refused codes with 0xFFFFFFFF; such codes never reach here.
            v[:t.shape[0]] = np.where(t == np.uint32(0xFFFFFFFF), np.nan, t) if t.dtype.kind == "u" else t
            values.append(v)
        if len(_LUT_CACHE) >= _LUT_CACHE_SIZE:
            # Emptied, not trimmed by its oldest key: threads evicting at once (a Dask worker's)
            # would pop the same key, or iterate while another inserts.
            _LUT_CACHE.clear()
        luts = build_luts(lo, hi, values)
        flag_bit = None
        marks = [c.flags != 0 if c.flags is not None else None for c in coded]
        marks += [(k & 2) != 0 for k in keeps]
        needs_bit = any(c.flags is not None for c in coded) or any(m.any() for m in marks[len(coded):]) or with_plane
        if needs_bit and n_boxes < MAX_LUT_BOXES:
            # Codes the decoder must look at carry the bit above the boxes, so the kernel finds
            # them in its one pass; the full per-channel check runs only if one occurs.
            flag_bit = n_boxes
        if keeps:
            # A validity test is one more channel: all boxes for a code it keeps, none otherwise.
            boxes = np.uint64((1 << n_boxes) - 1)
            rows = np.zeros((len(keeps), LUT_SIZE), np.uint64)
            for i, k in enumerate(keeps):
                rows[i, :k.shape[0]] = np.where((k & 1) != 0, boxes, np.uint64(0))
            luts = np.concatenate([luts, rows])
        if flag_bit is not None:
            for i, m in enumerate(marks):
                if m is not None:
                    marked = np.zeros(LUT_SIZE, bool)
                    marked[:m.shape[0]] = m
                    luts[i] |= marked.astype(np.uint64) << np.uint64(flag_bit)
        hit = _LUT_CACHE[key] = ((*tables, *keeps), frozen(narrow_luts(luts, n_boxes + (flag_bit is not None))),
                                 flag_bit)
    if tests is not None:
        codes = (*codes, *(c for c, _ in tests.coded))
    return _CodeInputs(codes, hit[1], hit[2], coded, tests)


def classify(frame: Frame, rules: RuleSet, *, truth: IndexArray | CodedTruth | None = None,
             n_threads: int | None = None) -> tuple[LabelMap, Confusion | None]:
    """Label a frame's pixels, and score them when ``truth`` is given.

    Parameters
    ----------
    frame
        A decoded frame holding every channel the rules read.
    rules
        The rule set; its class order decides overlaps unless it asks for
        ``on_overlap = "error"``.
    truth
        Truth class indices (H, W), -1 = ignored, from :func:`truth_from_channel`
        or :func:`truth_from_labels`; or :func:`coded_truth`'s codes and table, which
        the table kernel looks up itself.

    Returns
    -------
    (LabelMap, Confusion or None)
        Labels are the class ids (uint16), 0 where no class matched or the
        pixel is not ``valid``. The confusion has rows = truth, columns =
        prediction.
    """
    # numba compiles or loads the kernel on import (~0.5 s); keep that off the
    # import path of the CLI and of `import gbuftools`.
    from gbuftools.kernels import classify_confusion, classify_planes_lut

    compiled = rules.compile()
    for ref in compiled.refs:
        frame.require(split_component(ref)[0].name)
    if truth is not None:
        if truth.shape != frame.size:
            raise CaptureError(f"frame {frame.id}: ground truth is {truth.shape[0]}x{truth.shape[1]} "
                               f"but the frame is {frame.size[0]}x{frame.size[1]} (height x width)")
        if isinstance(truth, CodedTruth):
            # ignore_in_eval is applied once per code, not per pixel, and once per table.
            table = truth.table

            def scored() -> IndexArray:
                return np.ascontiguousarray(ignore_in_eval(table, rules), np.int32)

            truth = CodedTruth(truth.codes, _SCORED_TABLES.get_if_unchanging((table, rules), (), scored))
        else:
            truth = np.ascontiguousarray(ignore_in_eval(truth, rules), dtype=np.int32)
    from_codes = _code_inputs(frame, rules, compiled.refs, compiled.lo, compiled.hi)
    if from_codes is not None:
        # Straight from the stored codes through per-code box tables: the same labels as
        # comparing decoded floats (the tables hold those floats), at a cost that does
        # not grow with the box count.
        from gbuftools.kernels import KeepPlane

        coded_gt = isinstance(truth, CodedTruth)
        tests = from_codes.tests
        plane = None if tests is None or tests.plane is None else KeepPlane(*tests.plane)
        result = classify_planes_lut(from_codes.codes, from_codes.luts, frame.valid if tests is None else None,
                                     compiled.box_class, compiled.class_ids, None if coded_gt else truth,
                                     gt_codes=truth.codes if coded_gt else None,
                                     gt_table=truth.table if coded_gt else None, flag_bit=from_codes.flag_bit,
                                     keep=plane, n_threads=n_threads)
        if result.flagged or (from_codes.flag_bit is None and any(c.flags is not None for c in from_codes.coded)):
            # A marked code occurred, or a validity value outside its checked bounds (or, with
            # 64 boxes, no bit was left to mark them): validity is computed, which raises the
            # decoder's error if there is one, then each channel's exact check (a NaN on a
            # pixel that is not valid is allowed).
            valid = frame.valid
            for c in from_codes.coded:
                c.verify(valid)
    else:
        if isinstance(truth, CodedTruth):
            truth = truth.indices()
        result = classify_confusion(_planes(frame, compiled.refs), frame.valid, compiled.lo, compiled.hi,
                                    compiled.box_class, compiled.class_ids, truth,
                                    overlaps=rules.on_overlap == "error", n_threads=n_threads)
    names = class_names(rules)
    if result.overlap is not None and result.overlap.any():
        pairs = [f"{names[a]} & {names[b]}: {int(result.overlap[a, b])} px"
                 for a, b in zip(*np.nonzero(result.overlap), strict=True)]
        raise RulesError(f"{rules.path}: on_overlap = \"error\" and classes overlap in frame "
                         f"{frame.id}: {'; '.join(pairs)}")
    label_map = LabelMap(result.labels, rules.id, rules.digest)
    if result.confusion is None:
        return label_map, None
    return label_map, Confusion(result.confusion.astype(np.int64), names, result.ignored or 0)
