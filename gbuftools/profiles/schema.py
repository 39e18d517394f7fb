"""Engine profiles: TOML to frozen dataclasses, strictly validated, every chain type-checked at load."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools._toml import Table, read_toml
from gbuftools.channels import CHANNELS, suggest
from gbuftools.errors import ProfileError
from gbuftools.profiles.derive import DERIVES
from gbuftools.profiles.ops import OPS, Kind

FORMAT = "gbuftools-profile"
FORMAT_VERSIONS = (1,)
STORAGE_KINDS: dict[str, Kind] = {
    "unorm2": "float", "unorm8": "float", "unorm10": "float", "unorm16": "float",
    "unorm8_srgb": "float", "float16": "float", "float32": "float",
    "uint8": "uint", "uint16": "uint", "uint32": "uint",
}
CONFIDENCE = ("high", "medium", "low")
RECOVERY = ("exact", "approximate")
# Where an id channel's names come from: the file's Cryptomatte manifest.
NAME_SOURCES = ("cryptomatte",)
# How a capture's final image stores colour: display sRGB codes, or linear light (HDR when float).
IMAGE_ENCODINGS = ("srgb", "linear")


@dataclass(frozen=True, slots=True)
class CameraRef:
    """A parameter whose value comes from the capture's camera (``{ camera = "near" }``)."""

    name: str


@dataclass(frozen=True, slots=True)
class OpCall:
    op: str
    params: tuple[tuple[str, Any], ...]
    when: tuple[tuple[str, str], ...] = ()

    def resolve(self, camera: dict[str, float]) -> dict[str, Any]:
        """Parameter values, camera references filled in and checked like literals."""
        out = {}
        for k, v in self.params:
            if isinstance(v, CameraRef):
                value = camera[v.name]
                problem = next(p for p in OPS[self.op].params if p.name == k).problem(value)
                if problem:
                    raise ProfileError(f"camera parameter {v.name!r} (for op {self.op!r} "
                                       f"{k!r}) {problem}")
                out[k] = value
            else:
                out[k] = v
        return out


@dataclass(frozen=True, slots=True)
class TargetSpec:
    """A render target: the files that may hold it and its channels as stored by the engine."""

    name: str
    files: tuple[str, ...]
    channels: tuple[str, ...]
    storage: tuple[str, ...]
    format: str
    optional: bool
    note: str
    aliases: dict[str, tuple[str, ...]] = field(default_factory=dict)
    optional_channels: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """How one canonical channel is decoded: source components and an op chain."""

    name: str
    target: str
    components: tuple[str, ...]
    ops: tuple[OpCall, ...]
    when: tuple[tuple[str, str], ...]
    note: str
    recovery: str = "exact"
    names: str = ""

    @property
    def source(self) -> str:
        """``GBufferA.RGB`` for single-letter channels, ``T.depth,alpha`` otherwise."""
        single = all(len(c) == 1 for c in self.components)
        return f"{self.target}.{('' if single else ',').join(self.components)}"


@dataclass(frozen=True, slots=True)
class DerivedSpec:
    """A canonical channel computed from other canonical channels by a derivation."""

    name: str
    derive: str
    params: tuple[tuple[str, Any], ...]
    inputs: tuple[str, ...]
    when: tuple[tuple[str, str], ...]
    recovery: str
    note: str


@dataclass(frozen=True, slots=True)
class Refusal:
    """A target whose presence means the capture cannot be decoded by this profile."""

    target: str
    reason: str


@dataclass(frozen=True, slots=True)
class OptionSpec:
    name: str
    choices: tuple[str, ...]
    default: str
    doc: str


@dataclass(frozen=True, slots=True)
class Check:
    check: str
    channel: str
    tolerance: float


@dataclass(frozen=True, slots=True)
class ImageSpec:
    """The capture's final (shaded) image: file templates, the extensions tried, its encoding."""

    files: tuple[str, ...]
    extensions: tuple[str, ...]
    encoding: str


@dataclass(frozen=True, slots=True)
class SourceRef:
    fact: str
    ref: str
    confidence: str
    channels: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Profile:
    """A loaded engine profile with its options applied.

    ``digest`` is the sha256 of the normalised content plus the chosen options;
    every Frame and Report records it, so CI notices when a profile changed.
    """

    id: str
    engine: str
    engine_version: str
    description: str
    confidence: str
    world_axes: str
    depth_units: str
    extensions: tuple[str, ...]
    targets: dict[str, TargetSpec]
    channels: dict[str, ChannelSpec]
    all_channels: dict[str, ChannelSpec]
    derived: dict[str, DerivedSpec]
    all_derived: dict[str, DerivedSpec]
    not_recovered: dict[str, str]
    refuse: tuple[Refusal, ...]
    extends: str | None
    camera_required: tuple[str, ...]
    options: dict[str, OptionSpec]
    selected: dict[str, str]
    valid_finite: tuple[str, ...]
    valid_nonzero: tuple[str, ...]
    checks: tuple[Check, ...]
    sources: tuple[SourceRef, ...]
    path: str
    digest: str
    content: dict[str, Any] = field(repr=False)
    channel_variants: dict[str, tuple[ChannelSpec, ...]] = field(default_factory=dict, repr=False)
    image: ImageSpec | None = None

    def variants(self) -> dict[str, tuple[ChannelSpec, ...]]:
        """Every source each stored channel may have, under any options."""
        return {name: self.channel_variants.get(name, (c,)) for name, c in self.all_channels.items()}

    def with_options(self, options: dict[str, str] | None) -> Profile:
        """Apply profile options (``gbufferc_alpha="ao"``), validating names and values."""
        chosen = {name: o.default for name, o in self.options.items()}
        for key, value in (options or {}).items():
            if key not in self.options:
                raise ProfileError(
                    f"{self.path}: option {key!r} is not an option of profile {self.id}"
                    + suggest(key, self.options)
                    + f"; options: {', '.join(self.options) or 'none'}")
            if value not in self.options[key].choices:
                raise ProfileError(
                    f"{self.path}: options.{key}: expected one of "
                    f"{', '.join(self.options[key].choices)}, found {value!r}"
                    + suggest(value, self.options[key].choices))
            chosen[key] = value
        return _apply_options(self, chosen)

    @property
    def decodable(self) -> list[str]:
        """Every channel this profile yields with its options: stored, then derived."""
        return [*self.channels, *(d for d in self.derived if d not in self.channels)]

    def stored_inputs(self, names: set[str] | list[str]) -> list[str]:
        """The stored channels behind ``names``: themselves, or a derivation's inputs."""
        out: list[str] = []
        for n in names:
            if n in self.channels:
                out.append(n)
            elif n in self.derived:
                out.extend(self.derived[n].inputs)
        return list(dict.fromkeys(out))

    def targets_for(self, channel_names: set[str] | None = None) -> list[str]:
        """Targets needed to decode ``channel_names`` (all decodable channels if None)."""
        names = self.decodable if channel_names is None else channel_names
        return sorted({self.channels[n].target for n in self.stored_inputs(list(names))},
                      key=list(self.targets).index)

    def recovery(self, name: str) -> tuple[str, str]:
        """How a canonical channel is recovered: (``exact`` | ``approximate`` | ``not
        recovered`` | ``not stated``, the reason)."""
        if name in self.channels:
            c = self.channels[name]
            return c.recovery, c.note or f"from {c.source}" + (
                f" via {' -> '.join(o.op for o in c.ops)}" if c.ops else "")
        if name in self.derived:
            d = self.derived[name]
            return d.recovery, d.note or f"{d.derive} of {', '.join(d.inputs)}"
        if name in self.not_recovered:
            return "not recovered", self.not_recovered[name]
        if name in self.all_channels or name in self.all_derived:
            specs = self.variants().get(name) or (self.all_derived[name],)
            return "not recovered", "only with option " + " or ".join(
                ", ".join(f"{k}={v}" for k, v in spec.when) for spec in specs)
        return "not stated", ""


def _when(t: Table, key: str, options: dict[str, OptionSpec]) -> tuple[tuple[str, str], ...]:
    sub = t.table(key, required=False)
    if sub is None:
        return ()
    out = []
    for name in sub.data:
        if name not in options:
            raise sub.fail(name, "unknown profile option" + suggest(name, options)
                           + f"; options: {', '.join(options) or 'none'}")
        value = sub.choice(name, options[name].choices)
        out.append((name, value))
    sub.finish()
    return tuple(out)


def _file_templates(t: Table, key: str) -> tuple[str, ...]:
    files = t.str_list(key)
    for i, f in enumerate(files):
        rest = f.replace("{frame}", "")
        if "{frame}" not in f or "{" in rest or "}" in rest:
            raise t.fail(key, f"item {i}: a file template holds exactly the placeholder "
                              f"{{frame}} and nothing else in braces, found {f!r}")
        parts = f.replace("\\", "/").split("/")
        if f.startswith(("/", "\\")) or (len(f) > 1 and f[1] == ":") or ".." in parts:
            raise t.fail(key, f"item {i}: a file template names a file inside the capture folder (relative, "
                              f"no '..'), found {f!r}")
    return files


def _parse_image(top: Table, extensions: tuple[str, ...]) -> ImageSpec | None:
    """``[image]``: where a frame's final image is (templates as for targets, tried in order)
    and whether it holds display sRGB codes or linear light. It is never decoded, only
    exported beside the labels."""
    t = top.table("image", required=False)
    if t is None:
        return None
    files = _file_templates(t, "files")
    if not files:
        raise t.fail("files", "an empty list names no file; give templates such as '{frame}/FinalImage'")
    exts = t.str_list("extensions", extensions)
    if not exts:
        raise t.fail("extensions", "an empty list allows no file; leave the key out to use [capture].extensions")
    spec = ImageSpec(files, tuple(e.lstrip(".").lower() for e in exts), t.choice("encoding", IMAGE_ENCODINGS))
    t.finish()
    return spec


def _parse_from(t: Table, key: str, targets: dict[str, TargetSpec]) -> tuple[str, tuple[str, ...]]:
    """``from``: one ``Target.Channels`` reference, or a list of single-channel references of
    one target (``["Render.Normal.X", "Render.Normal.Y", "Render.Normal.Z"]``), which
    multi-letter channel names need."""
    value = t.get(key, (str, list))
    if isinstance(value, str):
        return _parse_source(value, t, key, targets)
    if not value:
        raise t.fail(key, "an empty list names no channel; give 'Target.Channel' references")
    target = ""
    comps: list[str] = []
    for i, item in enumerate(value):
        if not isinstance(item, str):
            raise t.fail(key, f"item {i}: expected a string such as 'Render.Normal.X', found {item!r}")
        name, _, chan = item.partition(".")
        if name not in targets:
            raise t.fail(key, f"item {i}: unknown render target {name!r}" + suggest(name, targets)
                         + f"; targets: {', '.join(targets)}")
        if target and name != target:
            raise t.fail(key, f"item {i}: every channel of one canonical channel comes from one target; "
                              f"found {target!r} and {name!r}")
        target = name
        if chan not in targets[name].channels:
            raise t.fail(key, f"item {i}: target {name!r} declares no channel {chan!r}"
                         + suggest(chan, targets[name].channels)
                         + f"; it has {', '.join(targets[name].channels)}")
        if chan in comps:
            raise t.fail(key, f"item {i}: names channel {chan!r} twice")
        comps.append(chan)
    return target, tuple(comps)


def _parse_source(ref: str, t: Table, key: str, targets: dict[str, TargetSpec]) -> tuple[str, tuple[str, ...]]:
    target_name, dot, comps = ref.partition(".")
    if target_name not in targets:
        raise t.fail(key, f"unknown render target {target_name!r}" + suggest(target_name, targets)
                     + f"; targets: {', '.join(targets)}")
    if not dot or not comps:
        raise t.fail(key, f"expected 'Target.Channels' such as '{target_name}.RGB', found {ref!r}")
    declared = targets[target_name].channels
    if comps in declared:
        return target_name, (comps,)
    if all(c in declared for c in comps) and len(set(comps)) == len(comps):
        return target_name, tuple(comps)
    raise t.fail(key, f"target {target_name!r} has channels {', '.join(declared)}; "
                      f"cannot read {comps!r}")


def _aliases(t: Table, chans: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """``aliases = { "IndexOB.X" = ["Object Index.X"] }``: other names a file may give a
    declared channel (an engine version's renamed pass), tried in order."""
    sub = t.table("aliases", required=False)
    if sub is None:
        return {}
    out: dict[str, tuple[str, ...]] = {}
    owner: dict[str, str] = {}
    for chan in sub.data:
        if chan not in chans:
            raise sub.fail(chan, "not a channel of this target" + suggest(chan, chans)
                           + f"; channels: {', '.join(chans)}")
        names = sub.str_list(chan)
        if not names:
            raise sub.fail(chan, "an empty list gives no alias; leave the channel out")
        for alias in names:
            if alias in chans:
                raise sub.fail(chan, f"alias {alias!r} is itself a channel of this target")
            if alias in owner:
                raise sub.fail(chan, f"alias {alias!r} is already an alias of {owner[alias]!r}")
            owner[alias] = chan
        out[chan] = names
    sub.finish(tuple(sub.data))
    return out


def _optional_channels(t: Table, chans: tuple[str, ...]) -> tuple[str, ...]:
    """``optional_channels``: channels a file may lack (a pass or AOV not enabled). A
    canonical channel read from one is left out of the frame, with the reason."""
    names = t.str_list("optional_channels", ())
    for i, chan in enumerate(names):
        if chan not in chans:
            raise t.fail("optional_channels", f"item {i}: {chan!r} is not a channel of this target"
                         + suggest(chan, chans))
    if len(set(names)) != len(names):
        raise t.fail("optional_channels", f"names a channel twice: {list(names)}")
    return names


def _check_names(spec: ChannelSpec, targets: dict[str, TargetSpec], t: Table) -> None:
    """A channel whose names come from a Cryptomatte manifest holds the manifest's ids
    unchanged: one float32 source channel, bit-cast by float_bits_to_uint alone."""
    canon = CHANNELS[spec.name]
    if canon.dtype != np.dtype(np.uint32):
        raise t.fail("names", f"names come with 32-bit ids; channel {spec.name!r} is {canon.dtype}")
    target = targets[spec.target]
    storage = [target.storage[target.channels.index(c)] for c in spec.components]
    if len(spec.components) != 1 or storage != ["float32"]:
        raise t.fail("names", "a Cryptomatte id is one float32 channel (the rank-0 id, e.g. "
                              f"'CryptoObject00.r'), found {', '.join(spec.components)} stored as "
                              f"{', '.join(storage)}")
    if [o.op for o in spec.ops] != ["float_bits_to_uint"] or spec.ops[0].when:
        raise t.fail("names", "a Cryptomatte id decodes with exactly one op, float_bits_to_uint, so "
                              "the manifest's ids match the pixels bit for bit")


def _parse_ops(t: Table, options: dict[str, OptionSpec]) -> tuple[OpCall, ...]:
    calls = []
    for item in t.tables("decode"):
        name = item.get("op", str)
        if name not in OPS:
            raise item.fail("op", f"unknown op {name!r}; known: {', '.join(OPS)}" + suggest(name, OPS))
        spec = OPS[name]
        params: list[tuple[str, Any]] = []
        for p in spec.params:
            if p.name not in item.data:
                if p.required:
                    raise item.fail(p.name, f"op {name!r} needs parameter {p.name!r} ({p.doc})")
                params.append((p.name, p.default))
                continue
            value = item.data[p.name]
            if isinstance(value, dict):
                if not p.camera_ok:
                    raise item.fail(p.name, f"op {name!r} takes a literal {p.type.__name__} here, "
                                            "not a camera reference")
                ref = item.table(p.name)
                assert ref is not None
                cam = ref.get("camera", str)
                ref.finish()
                params.append((p.name, CameraRef(cam)))
                continue
            value = item.get(p.name, p.type)
            problem = p.problem(value)
            if problem:
                raise item.fail(p.name, f"op {name!r} parameter {p.name!r} {problem}")
            params.append((p.name, value))
        literal = {k: v for k, v in params if not isinstance(v, CameraRef)}
        problem = _cross_check(name, literal)
        if problem:
            raise item.fail(None, problem)
        when = _when(item, "when", options)
        item.finish(("op",))
        calls.append(OpCall(name, tuple(params), when))
    return tuple(calls)


def _cross_check(op: str, params: dict[str, Any]) -> str | None:
    """Constraints between an op's parameters that no single range states."""
    if op == "bitfield" and params.get("lsb", 0) + params.get("width", 0) > 32:
        return f"bitfield: lsb + width must be <= 32, found {params['lsb']} + {params['width']}"
    if op == "clamp" and params["lo"] > params["hi"]:
        return f"clamp: lo must be <= hi, found [{params['lo']}, {params['hi']}]"
    if "near" in params and "far" in params and params["near"] >= params["far"]:
        return f"{op}: near must be < far, found near {params['near']}, far {params['far']}"
    return None


def _typecheck_chain(spec: ChannelSpec, targets: dict[str, TargetSpec], t: Table,
                     active: dict[str, str] | None) -> None:
    """Walk the chain with component counts and kinds; fail with the op's index."""
    target = targets[spec.target]
    kinds = {STORAGE_KINDS[target.storage[target.channels.index(c)]] for c in spec.components}
    if len(kinds) != 1:
        raise t.fail("from", "mixes integer and float source channels")
    kind: Kind = kinds.pop()
    n = len(spec.components)
    for i, call in enumerate(spec.ops):
        if active is not None and any(active.get(k) != v for k, v in call.when):
            continue
        op = OPS[call.op]
        where = f"decode[{i}] ({call.op})"
        if kind not in op.in_kind:
            raise t.fail(where, f"takes {' or '.join(op.in_kind)} input, but the chain carries "
                                f"{kind} values here")
        if op.in_components is not None and op.in_components != n:
            raise t.fail(where, f"takes {op.in_components} component(s), but the chain carries {n} here")
        kind, n = op.out_kind, op.output_components(n)
    canon = CHANNELS[spec.name]
    if n != canon.components:
        raise t.fail("decode", f"chain ends with {n} component(s); channel {spec.name!r} has "
                               f"{canon.components}")
    want: Kind = "uint" if canon.is_integer else "float"
    if kind != want:
        raise t.fail("decode", f"chain ends with {kind} values; channel {spec.name!r} is {canon.dtype}"
                     + (" (add unorm_to_uint)" if want == "uint" else ""))


def _parse_channel(name: str, c: Table, targets: dict[str, TargetSpec], options: dict[str, OptionSpec],
                   combos: list[dict[str, str]], camera_required: tuple[str, ...]) -> ChannelSpec:
    """One ``[channels.<name>]`` table (or one alternative of it), type-checked."""
    target, comps = _parse_from(c, "from", targets)
    spec = ChannelSpec(name, target, comps, _parse_ops(c, options), _when(c, "when", options),
                       c.get("note", str, ""), c.choice("recovery", RECOVERY, "exact"),
                       c.choice("names", NAME_SOURCES, "") if "names" in c.data else "")
    if spec.names:
        _check_names(spec, targets, c)
    c.finish()
    # Type-check under every combination the options allow: each op's own
    # `when` may drop it, so check the chain with each choice of each option.
    for combo in combos:
        if all(combo.get(k) == v for k, v in spec.when):
            _typecheck_chain(spec, targets, c, combo)
    for i, call in enumerate(spec.ops):
        for k, v in call.params:
            if isinstance(v, CameraRef) and v.name not in camera_required:
                raise c.fail(f"decode[{i}].{k}", f"op {call.op!r} parameter {k!r} reads camera "
                             f"parameter {v.name!r}, which [camera].required does not list "
                             f"({', '.join(camera_required) or 'empty'})"
                             + suggest(v.name, camera_required))
    return spec


def _digest(content: dict[str, Any], selected: dict[str, str]) -> str:
    blob = json.dumps({"profile": content, "options": selected}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _apply_options(p: Profile, chosen: dict[str, str]) -> Profile:
    def on(when: tuple[tuple[str, str], ...]) -> bool:
        return all(chosen.get(k) == v for k, v in when)

    channels = {
        name: replace(c, ops=tuple(o for o in c.ops if on(o.when)))
        for name, specs in p.variants().items() for c in specs if on(c.when)
    }
    derived = {name: d for name, d in p.all_derived.items() if on(d.when)}
    for name, d in derived.items():
        missing = [i for i in d.inputs if i not in channels]
        if missing:
            raise ProfileError(f"{p.path}: derived.{name}: inputs {', '.join(missing)} are not "
                               f"decoded with options {chosen}")
    return replace(p, channels=channels, derived=derived, selected=dict(chosen),
                   digest=_digest(p.content, chosen))


def parse_profile(data: dict[str, Any], source: str) -> Profile:
    """Validate a profile's TOML content and apply the default options.

    ``source`` names the profile in every error message.
    """
    top = Table(data, "", source, ProfileError)
    fmt = top.get("format", str)
    if fmt != FORMAT:
        raise top.fail("format", f"expected {FORMAT!r}, found {fmt!r}")
    version = top.get("format_version", int)
    if version not in FORMAT_VERSIONS:
        raise top.fail("format_version", f"supported versions: {FORMAT_VERSIONS}, found {version}")
    pid = top.get("id", str)
    engine = top.get("engine", str)
    engine_version = top.get("engine_version", str)
    description = top.get("description", str)
    confidence = top.choice("confidence", CONFIDENCE)
    world_axes = top.get("world_axes", str)
    depth_units = top.get("depth_units", str)

    capture = top.table("capture")
    assert capture is not None
    extensions = capture.str_list("extensions")
    capture.finish()

    options: dict[str, OptionSpec] = {}
    opts = top.table("options", required=False)
    if opts is not None:
        for name in opts.data:
            o = opts.sub(name)
            choices = o.str_list("choices")
            default = o.choice("default", choices)
            options[name] = OptionSpec(name, choices, default, o.get("doc", str))
            o.finish()
        opts.finish(tuple(opts.data))

    cam = top.table("camera", required=False)
    camera_required: tuple[str, ...] = ()
    if cam is not None:
        camera_required = cam.str_list("required", ())
        cam.finish()

    targets: dict[str, TargetSpec] = {}
    tt = top.table("targets")
    assert tt is not None
    for name in tt.data:
        t = tt.sub(name)
        files = _file_templates(t, "files")
        chans = t.str_list("channels")
        if len(set(chans)) != len(chans):
            raise t.fail("channels", f"names a channel twice: {list(chans)}")
        storage = t.get("storage", (str, list))
        storage_t = (storage,) * len(chans) if isinstance(storage, str) else tuple(storage)
        if len(storage_t) != len(chans):
            raise t.fail("storage", f"gives {len(storage_t)} entries for {len(chans)} channels")
        for s in storage_t:
            # Check the type first: a table or array item is unhashable and would
            # escape as a TypeError instead of naming the key.
            if not isinstance(s, str) or s not in STORAGE_KINDS:
                raise t.fail("storage", f"unknown storage {s!r}" + suggest(str(s), STORAGE_KINDS)
                             + f"; known: {', '.join(STORAGE_KINDS)}")
        targets[name] = TargetSpec(name, files, chans, storage_t, t.get("format", str),
                                   t.get("optional", bool, False), t.get("note", str, ""),
                                   _aliases(t, chans), _optional_channels(t, chans))
        t.finish()
    tt.finish(tuple(tt.data))

    channels: dict[str, ChannelSpec] = {}
    variants: dict[str, tuple[ChannelSpec, ...]] = {}
    combos: list[dict[str, str]] = [{}]
    for o in options.values():
        combos = [dict(cmb, **{o.name: ch}) for cmb in combos for ch in o.choices]
    ct = top.table("channels")
    assert ct is not None
    for name in ct.data:
        if name not in CHANNELS:
            raise ct.fail(name, f"unknown canonical channel{suggest(name, CHANNELS)}; "
                                f"known: {', '.join(CHANNELS)}")
        # One table, or an array of tables: alternative sources chosen by an option
        # (`[[channels.object_id]]` with `when = { ids = "cryptomatte" }`, ...).
        alternatives = isinstance(ct.data[name], list)
        items = ct.tables(name) if alternatives else [ct.sub(name)]
        if alternatives and not items:
            raise ct.fail(name, "an empty array gives no source for this channel")
        specs = []
        for c in items:
            if alternatives and "when" not in c.data:
                raise c.fail("when", "each alternative source of a channel needs a `when` "
                                     "naming the option choice that selects it")
            specs.append(_parse_channel(name, c, targets, options, combos, camera_required))
        for combo in combos:
            active = [i for i, sp in enumerate(specs) if all(combo.get(k) == v for k, v in sp.when)]
            if len(active) > 1:
                raise ct.fail(name, f"alternatives {active} are all selected with options {combo}; "
                                    "their `when`s must exclude each other")
        channels[name] = specs[0]
        variants[name] = tuple(specs)
    ct.finish(tuple(ct.data))

    derived: dict[str, DerivedSpec] = {}
    dt = top.table("derived", required=False)
    if dt is not None:
        for name in dt.data:
            if name not in CHANNELS:
                raise dt.fail(name, f"unknown canonical channel{suggest(name, CHANNELS)}")
            d = dt.sub(name)
            op = d.get("derive", str)
            if op not in DERIVES:
                raise d.fail("derive", f"unknown derivation {op!r}{suggest(op, DERIVES)}; "
                                       f"known: {', '.join(DERIVES)}")
            dspec = DERIVES[op]
            if dspec.output != name:
                raise d.fail("derive", f"{op!r} yields {dspec.output!r}, not {name!r}")
            params = []
            for prm in dspec.params:
                value = d.get(prm.name, prm.type, prm.default)
                problem = prm.problem(value)
                if problem:
                    raise d.fail(prm.name, f"{op!r} parameter {prm.name!r} {problem}")
                params.append((prm.name, value))
            when = _when(d, "when", options)
            for i in dspec.inputs:
                if i not in channels:
                    raise d.fail("derive", f"{op!r} needs channel {i!r}, which this profile "
                                           f"does not decode")
            derived[name] = DerivedSpec(name, op, tuple(params), dspec.inputs, when,
                                        d.choice("recovery", RECOVERY, "approximate"),
                                        d.get("note", str, ""))
            d.finish()
        dt.finish(tuple(dt.data))

    not_recovered: dict[str, str] = {}
    nt = top.table("not_recovered", required=False)
    if nt is not None:
        for name in nt.data:
            if name not in CHANNELS:
                raise nt.fail(name, f"unknown canonical channel{suggest(name, CHANNELS)}")
            if name in channels or name in derived:
                raise nt.fail(name, "is decoded by this profile; it cannot also be not recovered")
            not_recovered[name] = nt.get(name, str)
        nt.finish(tuple(nt.data))

    refuse = []
    for r in top.tables("refuse"):
        target = r.get("target", str)
        if target not in targets:
            raise r.fail("target", f"unknown render target {target!r}" + suggest(target, targets))
        if not targets[target].optional:
            raise r.fail("target", f"target {target!r} must be optional to serve as a refusal")
        refuse.append(Refusal(target, r.get("reason", str)))
        r.finish()

    valid = top.table("valid")
    assert valid is not None
    valid_finite = valid.str_list("finite", ())
    valid_nonzero = valid.str_list("nonzero", ())
    for key, names in (("finite", valid_finite), ("nonzero", valid_nonzero)):
        for n in names:
            if n not in channels:
                raise valid.fail(key, f"channel {n!r} is not decoded by this profile"
                                 + suggest(n, channels))
            if channels[n].when:
                raise valid.fail(key, f"channel {n!r} is decoded only under option "
                                      f"{dict(channels[n].when)}; the valid mask needs a channel "
                                      "every option decodes")
    valid.finish()

    checks = []
    for c in top.tables("checks"):
        kind = c.choice("check", ("unit_length", "range"))
        ch = c.get("channel", str)
        if ch not in channels:
            raise c.fail("channel", f"channel {ch!r} is not decoded by this profile" + suggest(ch, channels))
        checks.append(Check(kind, ch, c.get("tolerance", float, 0.0)))
        c.finish()

    sources = []
    if not top.data.get("sources"):
        raise top.fail("sources", "a profile cites at least one source for its layout facts "
                                  "([[sources]] with fact, ref and confidence)")
    for s in top.tables("sources", required=True):
        linked = s.str_list("channels", ())
        for n in linked:
            if n not in CHANNELS:
                raise s.fail("channels", f"unknown canonical channel {n!r}{suggest(n, CHANNELS)}")
        sources.append(SourceRef(s.get("fact", str), s.get("ref", str), s.choice("confidence", CONFIDENCE),
                                 linked))
        s.finish()
    image = _parse_image(top, extensions)
    top.get("extends", str, None)
    top.finish()

    profile = Profile(
        id=pid, engine=engine, engine_version=engine_version, description=description,
        confidence=confidence, world_axes=world_axes, depth_units=depth_units,
        extensions=tuple(e.lstrip(".").lower() for e in extensions), targets=targets,
        channels=channels, all_channels=channels, derived=derived, all_derived=derived,
        not_recovered=not_recovered, refuse=tuple(refuse), extends=data.get("extends"),
        camera_required=camera_required, options=options, selected={},
        valid_finite=valid_finite, valid_nonzero=valid_nonzero, checks=tuple(checks),
        sources=tuple(sources), path=source, digest="", content=data, channel_variants=variants,
        image=image,
    )
    return profile.with_options(None)


# Tables whose entries a child profile replaces one by one; arrays of tables are
# appended; any other key is replaced whole.
_MERGED_BY_ENTRY = ("targets", "channels", "derived", "options", "not_recovered")
_APPENDED = ("sources", "checks", "refuse")


def merge_extends(child: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """The content of a profile that ``extends`` another: the base with the child's
    named channels, targets, options and other keys replacing the base's."""
    out = {k: v for k, v in base.items()}
    for key, value in child.items():
        if key in _MERGED_BY_ENTRY and isinstance(value, dict) and isinstance(base.get(key), dict):
            out[key] = {**base[key], **value}
        elif key in _APPENDED and isinstance(value, list) and isinstance(base.get(key), list):
            out[key] = [*base[key], *value]
        else:
            out[key] = value
    return out


def resolve_extends(data: dict[str, Any], source: str, base_content: Any,
                    seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """Flatten a chain of ``extends``; ``base_content(id)`` returns a profile's raw content."""
    parent = data.get("extends")
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ProfileError(f"{source}: extends: expected a profile id, found {parent!r}")
    if base_content is None:
        raise ProfileError(f"{source}: extends: cannot resolve {parent!r} without the registry")
    if parent in seen or parent == data.get("id"):
        raise ProfileError(f"{source}: extends: {parent!r} is part of a cycle "
                           f"({' -> '.join((*seen, parent))})")
    base = resolve_extends(base_content(parent), parent, base_content, (*seen, parent))
    merged = merge_extends({k: v for k, v in data.items() if k != "extends"},
                           {k: v for k, v in base.items() if k != "extends"})
    merged["extends"] = parent
    return merged


def load_profile_file(path: Path, base_content: Any = None) -> Profile:
    """Read and validate one profile file, with its default options.

    ``base_content(id)`` returns the TOML content of a profile by id, for files
    that ``extends`` another; the registry passes it.
    """
    data = read_toml(path, ProfileError, "profile")
    return parse_profile(resolve_extends(data, str(path), base_content), str(path))
