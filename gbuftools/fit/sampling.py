"""Truth for fitting (a channel or label images), holdout frame choice and stratified pixel sampling."""

from __future__ import annotations

import fnmatch
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gbuftools._typing import AnyArray, IndexArray
from gbuftools.channels import CHANNELS, split_component
from gbuftools.errors import FitError
from gbuftools.frame import Frame
from gbuftools.profiles import Profile
from gbuftools.rules import PALETTE, ClassDef, GroundTruth, RuleSet

GT_CHANNELS = ("stencil", "object_id", "material_id")
DEFAULT_CHANNELS = ("roughness", "metallic", "specular")
# 200k pixels keep a tree fit under a second and the samples under 10 MB, while a class
# of 1 % of the pixels still gets thousands of samples per frame of a 10-frame fit.
DEFAULT_MAX_SAMPLES = 200_000

_VALUES = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def parse_class(spec: str) -> tuple[str, tuple[int, ...]]:
    """``"foliage=1,2,5-9"`` → ``("foliage", (1, 2, 5, 6, 7, 8, 9))``; raises FitError on malformed specs."""
    name, eq, values = spec.partition("=")
    name = name.strip()
    if not eq or not name or not values.strip():
        raise FitError(f"--class {spec!r}: expected NAME=VALUES such as foliage=1,2 or crate=4-6")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", name):
        raise FitError(f"--class {spec!r}: class name {name!r} must start with a letter or _ and hold only "
                       "letters, digits, _ and -")
    out: list[int] = []
    for part in values.split(","):
        m = _VALUES.match(part)
        if m is None:
            raise FitError(f"--class {spec!r}: {part.strip()!r} is not an integer or a range a-b")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b < a:
            raise FitError(f"--class {spec!r}: range {a}-{b} is inverted")
        out.extend(range(a, b + 1))
    return name, tuple(dict.fromkeys(out))


def check_classes(classes: Sequence[tuple[str, tuple[int, ...]]], *, gt: str | None) -> None:
    """Refuse duplicate names, values claimed twice and values the truth cannot hold."""
    if not classes:
        raise FitError("give at least one --class NAME=VALUES")
    seen: dict[int, str] = {}
    names: set[str] = set()
    vmax = int(CHANNELS[gt].hi) if gt is not None else 65535
    for name, values in classes:
        if name in names:
            raise FitError(f"--class {name}: the class is given twice")
        names.add(name)
        if gt is None and len(values) != 1:
            raise FitError(f"--class {name}={','.join(map(str, values))}: with --gt-dir the label images hold "
                           "class ids, so give one id per class (e.g. foliage=1)")
        for v in values:
            if gt is None and v == 0:
                raise FitError(f"--class {name}: id 0 means unlabelled in label images; use ids 1-65535")
            if v > vmax:
                raise FitError(f"--class {name}: value {v} does not fit {gt or 'a 16-bit label image'} "
                               f"(0-{vmax})")
            if v in seen:
                raise FitError(f"--class {name}: value {v} already belongs to class {seen[v]!r}")
            seen[v] = name


def check_channels(profile: Profile, refs: Sequence[str]) -> tuple[str, ...]:
    """Validate channel references (``roughness``, ``base_color.g``) against the profile."""
    if not refs:
        raise FitError("--channels: give at least one channel")
    out = []
    decodable = profile.decodable
    for ref in refs:
        try:
            channel, _ = split_component(ref)
        except KeyError as err:
            raise FitError(f"--channels: {err.args[0]}; profile {profile.id} decodes: "
                           f"{', '.join(decodable)}") from None
        if channel.name not in decodable:
            raise FitError(f"--channels: profile {profile.id} does not decode {channel.name!r}; it decodes: "
                           f"{', '.join(decodable)}")
        if channel.name in GT_CHANNELS:
            raise FitError(f"--channels: {ref!r} is an id channel; ids are ground truth (--gt), not material")
        out.append(ref)
    if len(set(out)) != len(out):
        raise FitError(f"--channels: a channel is listed twice ({', '.join(out)})")
    return tuple(out)


def truth_rules(classes: Sequence[tuple[str, tuple[int, ...]]], *, gt: str | None) -> RuleSet:
    """A box-less rule set that maps truth values to classes, in command-line order."""
    if gt is None:
        defs = tuple(ClassDef(values[0], name, PALETTE[i % len(PALETTE)], ()) for i, (name, values) in
                     enumerate(classes))
        truth = None
    else:
        defs = tuple(ClassDef(i + 1, name, PALETTE[i % len(PALETTE)], ()) for i, (name, _) in enumerate(classes))
        truth = GroundTruth(gt, tuple((n, v) for n, v in classes))
    return RuleSet("fit", defs, "first", None, truth, "--class", "")


def planes(frame: Frame, refs: Sequence[str]) -> AnyArray:
    """The referenced channel components as one float32 (C, H, W) array."""
    h, w = frame.size
    out = np.empty((len(refs), h, w), np.float32)
    for i, ref in enumerate(refs):
        channel, comp = split_component(ref)
        frame.require(channel.name)
        data = frame.channels[channel.name]
        out[i] = data if comp is None else data[..., comp]
    return out


def choose_holdout(frame_ids: Sequence[str], *, fraction: float, pattern: str | None,
                   seed: int) -> tuple[list[str], list[str]]:
    """Split frame ids into (training, held-out), whole frames, deterministically for a seed.

    With a pattern, the held-out frames are those it matches (fnmatch). Otherwise
    ``round(fraction * n)`` frames, at least one when there are two frames or more
    and ``fraction > 0``, drawn with the seed. One frame cannot be held out.
    """
    ids = list(frame_ids)
    if pattern is not None:
        held = [f for f in ids if fnmatch.fnmatchcase(f, pattern)]
        if not held:
            raise FitError(f"--holdout-frames {pattern!r} matches no frame (frames: {', '.join(ids)})")
        if len(held) == len(ids):
            raise FitError(f"--holdout-frames {pattern!r} matches every frame; nothing is left to fit on")
    else:
        if not 0.0 <= fraction < 1.0:
            raise FitError(f"--holdout: expected a fraction in [0, 1), found {fraction}")
        n = len(ids)
        k = 0 if n < 2 or fraction == 0 else min(max(1, round(fraction * n)), n - 1)
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x686F6C64]))
        picked = set(rng.choice(n, size=k, replace=False).tolist()) if k else set()
        held = [f for i, f in enumerate(ids) if i in picked]
    return [f for f in ids if f not in held], held


@dataclass(frozen=True, slots=True)
class Samples:
    """Sampled pixels: values (N, C) float32 over ``refs``, truth class index, weight, frame index.

    A sample's weight is the number of pixels of its frame and class it stands for,
    so weighted counts estimate the frames' true pixel counts.
    """

    refs: tuple[str, ...]
    values: AnyArray
    truth: AnyArray
    weight: AnyArray
    frame: AnyArray
    available: AnyArray

    @property
    def size(self) -> int:
        return int(self.truth.size)


def sample_frame(values: AnyArray, valid: AnyArray, truth: IndexArray, *, n_classes: int, per_class: int,
                 rng: np.random.Generator) -> tuple[AnyArray, AnyArray, AnyArray, AnyArray]:
    """At most ``per_class`` valid, scored pixels of each truth class of one frame, drawn uniformly.

    Returns values (n, C), truth (n,), weights (n,) and the per-class pixel counts.
    """
    flat_truth = truth.reshape(-1)
    keep = valid.reshape(-1) & (flat_truth >= 0)
    idx_all = np.flatnonzero(keep)
    cls = flat_truth[idx_all]
    counts = np.bincount(cls, minlength=n_classes + 1)[: n_classes + 1]
    picks, weights = [], []
    for c in range(n_classes + 1):
        if counts[c] == 0:
            continue
        members = idx_all[cls == c]
        if members.size > per_class:
            # Drawing positions (not permuting the members) keeps this O(per_class) per class.
            members = members[np.sort(rng.choice(members.size, size=per_class, replace=False))]
        picks.append(members)
        weights.append(np.full(members.size, counts[c] / members.size))
    if not picks:
        c_dim = values.shape[0]
        return np.empty((0, c_dim), np.float32), np.empty(0, np.int32), np.empty(0), counts
    idx = np.concatenate(picks)
    flat = values.reshape(values.shape[0], -1)
    return (np.ascontiguousarray(flat[:, idx].T), flat_truth[idx].astype(np.int32),
            np.concatenate(weights), counts)
