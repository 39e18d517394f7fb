"""Decoding render targets into a Frame of canonical channels, through a profile's op chains."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Iterable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from gbuftools import cryptomatte
from gbuftools._memo import ByIdentity
from gbuftools._typing import AnyArray, BoolArray
from gbuftools.channels import CHANNELS
from gbuftools.errors import CaptureError, InvalidPixelsError, ProfileError
from gbuftools.frame import Coded, Frame, FrameMeta, ValidTests
from gbuftools.io import ImageFile, RawTarget, normalise_stored, pick_target, read_image_file
from gbuftools.io.capture import FrameFiles
from gbuftools.profiles.derive import DERIVES
from gbuftools.profiles.ops import OPS, OpInputError
from gbuftools.profiles.schema import ChannelSpec, Profile, TargetSpec

# Float data from a capture may overshoot a closed range by a rounding step
# (half-float 1.0 + ulp); anything beyond this is an error, never clipped.
RANGE_TOLERANCE = 1e-3


def channels_to_decode(profile: Profile, wanted: Iterable[str] | None) -> list[str]:
    """The channels a job must decode: those asked for plus those that define ``valid``."""
    if wanted is None:
        return profile.decodable
    names = list(dict.fromkeys([*wanted, *profile.valid_finite, *profile.valid_nonzero]))
    for name in names:
        if name not in profile.channels and name not in profile.derived:
            known = ", ".join(profile.decodable)
            if name in profile.all_channels or name in profile.all_derived:
                spec = profile.all_channels.get(name) or profile.all_derived[name]
                conds = ", ".join(f"{k}={v}" for k, v in spec.when)
                raise ProfileError(f"profile {profile.id}: channel {name!r} is decoded only with "
                                   f"option {conds}; pass --option {conds}")
            raise ProfileError(f"profile {profile.id} does not decode channel {name!r}; "
                               f"it decodes: {known}")
    return names


def read_frame_targets(profile: Profile, frame: FrameFiles, target_names: Iterable[str]) -> dict[str, RawTarget]:
    """Read the given targets of one frame, checking that all exist and have one size."""
    target_names = list(target_names)
    missing = [t for t in target_names if t not in frame.files]
    if missing:
        tried = "; ".join(f"{t}: {', '.join(profile.targets[t].files)}" for t in missing)
        raise CaptureError(f"frame {frame.frame_id} in {frame.folder}: missing target(s) "
                           f"{', '.join(missing)} (looked for {tried})")
    # Several targets may live in one file (a multilayer or multi-part EXR): read it once.
    images: dict[str, ImageFile] = {}
    out = {}
    for t in target_names:
        path = frame.files[t]
        if str(path) not in images:
            images[str(path)] = read_image_file(path)
        spec = profile.targets[t]
        out[t] = pick_target(images[str(path)], spec.channels, name=t, aliases=spec.aliases,
                             optional=spec.optional_channels)
        _check_storage(spec, out[t], frame.frame_id)
    sizes = {t: r.size for t, r in out.items()}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{out[t].path.name} {h}x{w}" for t, (h, w) in sizes.items())
        raise CaptureError(f"frame {frame.frame_id}: targets differ in size (height x width): {listing}")
    return out


_UNORM_BITS = {"unorm2": 2, "unorm8": 8, "unorm8_srgb": 8, "unorm10": 10, "unorm16": 16}
_INT_BITS = {"uint8": 8, "uint16": 16}


def _check_storage(spec: TargetSpec, raw: RawTarget, frame_id: str) -> None:
    """Refuse integer image data that cannot hold what the target declares: fewer bits than
    a UNORM target has, integers for a float32 target (depth, ids), or 16-bit integers for an 8-bit target
    that are its raw codes (all at most 255, where a 16-bit export holds code x 257; raw codes
    would all read as code 0). Float data of any width holds every code."""
    for channel, declared in zip(spec.channels, spec.storage, strict=True):
        stored = raw.stored_types.get(channel)
        if stored not in _INT_BITS:
            continue
        bits = _INT_BITS[stored]
        where = (f"{raw.path}: frame {frame_id}: target {spec.name} declares {declared} for channel "
                 f"{channel}, but the file stores {bits}-bit integers ({stored})")
        # float16 is also what a profile declares for a target whose engine format depends on
        # an option (Unity URP's GBuffer2: SNorm, UNorm or half), whose 8-bit export is fine.
        if declared == "float32":
            raise CaptureError(f"{where}: values are clipped to [0, 1] and quantised; save the target "
                               "as a float (half or full) EXR")
        need = _UNORM_BITS.get(declared)
        if need is not None and bits < need:
            raise CaptureError(f"{where}: {need - bits} bit(s) of every value are lost; save the target as "
                               "16-bit or float")
        if need is not None and need <= 8 < bits:
            values = raw.stored[channel]
            top = int(values.max())
            if 0 < top < 256:
                raise CaptureError(f"{where} no larger than 255: {need}-bit codes written without the 16-bit "
                                   "scale (v x 257), which would all read as code 0; save it as 8-bit, or as "
                                   "16-bit with every code times 257")
            if top >= 256 and not np.any(values & 0xFF):
                # v << 8 instead of v x 257: 127 of the 256 codes then decode one code lower.
                raise CaptureError(f"{where} that are all multiples of 256: {need}-bit codes shifted by 8 bits "
                                   "(v x 256) instead of scaled (v x 257), so half of them read one code low; "
                                   "save it as 8-bit, or as 16-bit with every code times 257")


def _source(spec: ChannelSpec, raw: RawTarget) -> AnyArray:
    parts = [raw.channels[c] for c in spec.components]
    kinds = {p.dtype.kind for p in parts}
    if len(kinds) > 1:
        raise CaptureError(f"{raw.path}: channels {', '.join(spec.components)} mix integer and "
                           "float storage")
    return parts[0] if len(parts) == 1 else np.stack(parts, axis=-1)


# Stored types whose every value can be listed: half bits and 8/16-bit integers.
_TABLE_TYPES = {np.dtype(np.float16): 65536, np.dtype(np.uint8): 256, np.dtype(np.uint16): 65536}
_BAD_UINT = np.uint32(0xFFFFFFFF)


def _table_key(spec: ChannelSpec, raw: RawTarget, camera: Mapping[str, float]) -> tuple[Any, ...] | None:
    """The key of a code table for this channel, or None when the chain cannot use one:
    one stored component of a listable type and ops that work element by element."""
    if len(spec.components) != 1:
        return None
    stored = raw.stored.get(spec.components[0])
    if stored is None or any(OPS[c.op].in_components not in (None, 1) for c in spec.ops):
        return None
    params = tuple((c.op, tuple(sorted(c.resolve(dict(camera)).items()))) for c in spec.ops)
    if stored.dtype in _TABLE_TYPES:
        return (stored.dtype.str, params, CHANNELS[spec.name].dtype.str)
    bits = _unorm_bits(params)
    if stored.dtype == np.float32 and bits is not None:
        # A UNORM texel saved as float: its first op reduces it to one of 2^bits codes,
        # so the chain has a table over those codes.
        return (f"unorm{bits}", params, CHANNELS[spec.name].dtype.str)
    return None


def _unorm_bits(params: tuple[Any, ...]) -> int | None:
    """The bit depth when a chain starts by snapping to UNORM codes the kernel computes."""
    if not params or params[0][0] not in ("quantize", "unorm_to_uint"):
        return None
    bits = dict(params[0][1])["bits"]
    return bits if bits <= 12 else None


@functools.lru_cache(maxsize=256)
def _code_table(key: tuple[Any, ...]) -> AnyArray:
    """Every stored code decoded by the chain, element by element as the array path does.

    Codes the chain refuses (NaN, out of range, negative depth...) hold NaN, or
    0xFFFFFFFF in an integer table: a frame that contains one is decoded again by
    the array path, which raises with its own message. Integer tables hold uint32 so
    that marker and values too large for the canonical type stay visible.
    """
    dtype_str, params, out_str = key
    if dtype_str.startswith("unorm"):
        # k / (2^n - 1) stands for every float whose code is k: the first op's output
        # depends on the code alone.
        n = 2 ** int(dtype_str[5:])
        values = (np.arange(n, dtype=np.float64) / (n - 1)).astype(np.float32)
    else:
        dtype = np.dtype(dtype_str)
        n = _TABLE_TYPES[dtype]
        codes = np.arange(n, dtype=np.uint32).astype(np.uint16 if n == 65536 else np.uint8)
        values = normalise_stored(codes.view(np.float16) if dtype == np.float16 else codes.astype(dtype))
    canonical = np.dtype(out_str)
    out_dtype = np.dtype(np.uint32) if canonical.kind == "u" else canonical
    table = np.full(n, _BAD_UINT if out_dtype.kind == "u" else np.nan, out_dtype)
    ok = np.ones(n, bool)
    v = values
    # Listing every code runs the chain on NaN, Inf and out-of-range values too: each
    # op's domain says which elements it accepts, the rest are marked refused, and
    # their warnings say nothing about the capture.
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for op, p in params:
            spec, prm = OPS[op], dict(p)
            if spec.domain is not None:
                keep = np.asarray(spec.domain(v, prm), bool)
                ok[ok] = keep
                v = v[keep]
            v = spec.decode(v, prm)
    if canonical.kind == "u" and v.size:
        fits = v <= np.iinfo(canonical).max
        ok[ok] = fits
        v = v[fits]
    table[ok] = v.astype(out_dtype, copy=False)
    if n not in (256, 65536):
        # Codes of fewer bits than their type (10 bits in uint16) index a table padded
        # with refusals; such codes never occur.
        pad = np.full(256 if n < 256 else 65536, _BAD_UINT if out_dtype.kind == "u" else np.nan, out_dtype)
        pad[:n] = table
        table = pad
    table.flags.writeable = False
    return table


@functools.lru_cache(maxsize=256)
def _code_flags(key: tuple[Any, ...], name: str) -> AnyArray:
    """Per code: bit 0 when the chain refuses it, bit 1 when its value breaks the checks
    _check_range applies to valid pixels (outside the canonical range, depth <= 0)."""
    table = _code_table(key)
    canon = CHANNELS[name]
    if table.dtype.kind == "u":
        refused = table == _BAD_UINT
        breaks = np.zeros(table.shape, bool)
    else:
        refused = np.isnan(table)
        breaks = (table < canon.lo - RANGE_TOLERANCE) | (table > canon.hi + RANGE_TOLERANCE)
        if name == "depth":
            breaks |= table <= 0
    flags = refused.astype(np.uint8) | (breaks.astype(np.uint8) << 1)
    flags.flags.writeable = False
    return flags


@functools.lru_cache(maxsize=256)
def _any_flag(key: tuple[Any, ...], name: str) -> bool:
    return bool(_code_flags(key, name).any())


def _gather(table: AnyArray, codes: AnyArray) -> AnyArray:
    from gbuftools.kernels import gather_codes

    return gather_codes(table, codes)[0]


def _count_flags(codes: AnyArray, flags: AnyArray, valid: AnyArray | None) -> tuple[int, int]:
    from gbuftools.kernels import flag_counts

    return flag_counts((codes,), (flags,), valid)[0]


def _decode_by_table(spec: ChannelSpec, raw: RawTarget, camera: Mapping[str, float],
                     where: str = "") -> Coded | None:
    """The channel as its stored codes and code table, or None when the chain cannot use one.

    Nothing is gathered or checked here: the float array is made when something reads
    it, and whoever reads the codes checks them against the table's flags (Coded.verify,
    or the table kernel in its classification pass). A marked code then takes the array
    path, whose error, naming ``where`` and the file and channel, is the one raised."""
    plan = _table_plan(spec, raw, camera)
    if plan is None:
        return None
    key, table, flags = plan
    stored = raw.stored[spec.components[0]]
    if key[0].startswith("unorm"):
        from gbuftools.kernels import unorm_codes

        bits = int(key[0][5:])
        codes, outside = unorm_codes(stored, bits, dtype=np.uint8 if bits <= 8 else np.uint16)
        if outside:
            return None  # values the first op refuses: the array path names them
    else:
        codes = np.ascontiguousarray(stored.view(np.uint16) if stored.dtype == np.float16 else stored)

    def fail(valid: AnyArray) -> None:
        # The flags are a superset: a NaN the chain passes through is marked, though the
        # array path only objects to it on valid pixels. The array path decides.
        _check_range(spec.name, _run_chain(spec, raw, camera, where), valid, where, f"{raw.path} {spec.source}")

    return Coded(codes, table, _gather, CHANNELS[spec.name].dtype, flags, _count_flags, fail)


_Plan = tuple[tuple[Any, ...], AnyArray, AnyArray | None]
_PLANS = ByIdentity(1024)


def _table_plan(spec: ChannelSpec, raw: RawTarget, camera: Mapping[str, float]) -> _Plan | None:
    """``(key, table, flags or None)`` of the channel's code table, or None when its chain
    has none (see :func:`_table_key`) or an op without a stated domain refused some code.
    Found on a channel's first frame for its stored type and camera, not on each (the key
    alone is a dozen small objects, hashed three times)."""
    stored = raw.stored.get(spec.components[0]) if len(spec.components) == 1 else None

    def make() -> _Plan | None:
        key = _table_key(spec, raw, camera)
        if key is None:
            return None
        try:
            table = _code_table(key)
        except OpInputError:
            return None
        return key, table, _code_flags(key, spec.name) if _any_flag(key, spec.name) else None

    return _PLANS.get((spec,), ("" if stored is None else stored.dtype.str, tuple(sorted(camera.items()))), make)


def _materialise(spec: ChannelSpec, raw: RawTarget, camera: Mapping[str, float], where: str,
                 coded: Coded) -> AnyArray:
    """The coded channel as an array; a refused code sends it down the array path, whose
    error names the problem."""
    from gbuftools.kernels import gather_codes

    arr, refused = gather_codes(coded.table, coded.codes)
    if refused:
        return _run_chain(spec, raw, camera, where)
    return arr.astype(coded.dtype, copy=False)


def _by_component_tables(spec: ChannelSpec, raw: RawTarget, camera: Mapping[str, float],
                         where: str = "") -> tuple[AnyArray | None, int, bool]:
    """A vector channel's leading element-wise float ops (quantize, unorm_to_snorm,
    srgb_to_linear...) applied through one code table per component, and how many ops that
    covers; (None, 0) when they cannot be. Element-wise ops decode each element as they would
    alone (tests/fuzz holds them to it), so the values are the array path's, about 50x
    sooner for base colour's sRGB EOTF (bench_decode.py). An op right after them that offers
    ``from_tables`` (normalize) runs in the same pass as the gather and is covered too. A code
    the chain refuses sends the channel down the array path, which names it. The flag is True
    when the value is gathered and every number in the tables lies in the channel's range, so
    no pixel can break it."""
    if len(spec.components) < 2:
        return None, 0, False
    n = 0
    for call in spec.ops:
        op = OPS[call.op]
        if op.in_components is not None or op.out_kind != "float":
            break
        n += 1
    if n == 0:
        return None, 0, False
    params = tuple((c.op, tuple(sorted(c.resolve(dict(camera)).items()))) for c in spec.ops[:n])
    from gbuftools.kernels import gather_components, unorm_codes

    tables, planes, keys = [], [], []
    for comp in spec.components:
        stored = raw.stored.get(comp)
        if stored is None:
            return None, 0, False
        if stored.dtype in _TABLE_TYPES:
            key = (stored.dtype.str, params, "<f4")
            codes = stored.view(np.uint16) if stored.dtype == np.float16 else stored
        elif stored.dtype == np.float32 and (bits := _unorm_bits(params)) is not None:
            key = (f"unorm{bits}", params, "<f4")
            codes, outside = unorm_codes(stored, bits, dtype=np.uint8 if bits <= 8 else np.uint16)
            if outside:
                return None, 0, False
        else:
            return None, 0, False
        try:
            tables.append(_code_table(key))
        except OpInputError:
            return None, 0, False
        planes.append(codes)
        keys.append(key)
    if len({(c.dtype, c.shape) for c in planes}) != 1:
        return None, 0, False
    if n < len(spec.ops):
        call = spec.ops[n]
        op = OPS[call.op]
        if op.from_tables is not None and op.in_components in (None, len(planes)) and "float" in op.in_kind:
            try:
                value = op.from_tables(tables, planes, call.resolve(dict(camera)))
            except OpInputError as err:
                raise _op_failed(where, n, call.op, raw, err) from err
            return (None, 0, False) if value is None else (value, n + 1, False)
    value, refused = gather_components(tables, planes)
    if refused:
        return None, 0, False
    return value, n, all(_in_range(k, spec.name) for k in keys)


@functools.lru_cache(maxsize=256)
def _in_range(key: tuple[Any, ...], name: str) -> bool:
    return _within_range(_code_table(key), name)


def _within_range(table: AnyArray, name: str) -> bool:
    """Whether every value in a float code table lies in the channel's canonical range (with
    the range check's tolerance)."""
    canon = CHANNELS[name]
    # NaN marks a refused code, which the gather reports; an infinity is a value like any other.
    values = table[~np.isnan(table)]
    return bool(values.size == 0 or (float(values.min()) >= canon.lo - RANGE_TOLERANCE
                                     and float(values.max()) <= canon.hi + RANGE_TOLERANCE))


def _op_failed(where: str, i: int, op: str, raw: RawTarget, err: OpInputError) -> InvalidPixelsError:
    return InvalidPixelsError(f"{where}: decode[{i}] ({op}) on {raw.path}: {err}")


def _run_chain(spec: ChannelSpec, raw: RawTarget, camera: Mapping[str, float], where: str) -> AnyArray:
    return _chain(spec, raw, camera, where)[0]


def _chain(spec: ChannelSpec, raw: RawTarget, camera: Mapping[str, float], where: str) -> tuple[AnyArray, bool]:
    """The channel decoded by its op chain, and whether its values were all read off code
    tables whose every number is in the channel's range (no range check can fail)."""
    value, done, bounded = _by_component_tables(spec, raw, camera, where)
    bounded = bounded and done == len(spec.ops)
    if value is None:
        value = _source(spec, raw)
    for i, call in enumerate(spec.ops[done:], start=done):
        op = OPS[call.op]
        if value.dtype.kind == "u" and "uint" not in op.in_kind:
            raise CaptureError(f"{where}: decode[{i}] ({call.op}) needs float data, but "
                               f"{raw.path} stores {spec.source} as integers")
        if value.dtype.kind == "f" and "float" not in op.in_kind:
            raise CaptureError(f"{where}: decode[{i}] ({call.op}) needs integer data, found float")
        try:
            value = op.decode(value, call.resolve(dict(camera)))
        except OpInputError as err:
            raise _op_failed(where, i, call.op, raw, err) from err
    canon = CHANNELS[spec.name]
    if canon.is_integer:
        top = int(value.max(initial=0))
        if top > np.iinfo(canon.dtype).max:
            raise InvalidPixelsError(f"{where}: value {top} does not fit {canon.dtype}")
    return np.ascontiguousarray(value.astype(canon.dtype, copy=False)), bounded


def _absence(spec: ChannelSpec, raw: RawTarget, profile: Profile) -> str | None:
    """Why a channel cannot be decoded from this file (an optional pass it lacks), or None."""
    lacking = [c for c in spec.components if c in raw.absent]
    if not lacking:
        return None
    aliases = profile.targets[spec.target].aliases
    tried = "; ".join(" / ".join(repr(n) for n in (c, *aliases.get(c, ()))) for c in lacking)
    return f"{raw.path} has no channel {tried}" + (f" ({spec.note})" if spec.note else "")


def _names(spec: ChannelSpec, raw: RawTarget, side_files: list[str]) -> tuple[dict[str, int] | None, str]:
    """Names → ids of a Cryptomatte id channel from the file's manifest, or None and why not;
    a sidecar manifest file it reads is added to ``side_files``."""
    comp = spec.components[0]
    found = raw.resolved[comp]
    stored = raw.stored_types.get(comp, "")
    if stored != "float32":
        raise CaptureError(f"{raw.path}: Cryptomatte ids in {found!r} are stored as {stored}; they need "
                           "float32 (a half-float copy destroys the ids): save as Float (Full)")
    layers = cryptomatte.discover_layers(raw.attributes, raw.file_channels, source=str(raw.path))
    hit = cryptomatte.layer_of(found, layers)
    if hit is None:
        declared = ", ".join(f"{ly.name!r}" for ly in layers) or "none"
        return None, (f"{raw.path}: channel {found!r} belongs to no Cryptomatte layer of the header "
                      f"(cryptomatte/<key>/name; layers declared: {declared})")
    layer, _ = hit
    sidecar = cryptomatte.sidecar_of(layer, raw.path)
    if sidecar is not None:
        side_files.append(str(sidecar))
    names = cryptomatte.manifest(layer, raw.path)
    if names is None:
        return None, (f"{raw.path}: Cryptomatte layer {layer.name!r} has no manifest "
                      f"(neither cryptomatte/{layer.key}/manifest nor cryptomatte/{layer.key}/manif_file)")
    return names, ""


_KEEP_TABLES = ByIdentity(512)


def _keep_table(table: AnyArray, flags: AnyArray | None, finite: bool, code_type: np.dtype[Any]) -> AnyArray:
    """kernels.and_keep's table for a coded channel's validity test (finite, else non-zero)
    and its marked codes, made once per code table rather than once per frame."""
    from gbuftools.kernels import pack_keep

    def make() -> AnyArray:
        with np.errstate(invalid="ignore"):
            if finite:
                keep = np.ones(table.shape, bool) if table.dtype.kind == "u" else np.isfinite(table)
            else:
                keep = np.asarray(table != 0, bool)
        return pack_keep(keep, flags, np.iinfo(code_type).max + 1)

    return _KEEP_TABLES.get_if_unchanging((table, flags), (finite,), make)


def _valid_mask(profile: Profile, channels: Mapping[str, AnyArray], coded: Mapping[str, Coded],
                keeps: Mapping[str, Callable[[BoolArray], tuple[float, float]]],
                shape: tuple[int, int]) -> tuple[BoolArray, set[str], dict[str, tuple[float, float]]]:
    """Pixels with material data; the coded channels among those that define them in which a
    marked code (one to check) occurs; and (min, max) over the valid pixels of the channel
    whose range the last test took in its own pass.

    A coded channel's test is evaluated once per code and applied through its codes, so its
    values are never made for it; its marks are counted in the same pass. A channel in
    ``keeps`` is tested from its stored values (``OpSpec.keep_finite``), never decoded. The
    coded tests run first and a finiteness test last (of a ``keeps`` channel, else of a
    float32 array), so that when it runs every other test has been applied and the range
    check of its channel can share its pass."""
    from gbuftools.kernels import and_keep, interval_keep

    marked: set[str] = set()
    ranges: dict[str, tuple[float, float]] = {}
    # The first coded test writes the mask rather than ANDs into it, so it is not filled first.
    tests = [*((n, True) for n in profile.valid_finite), *((n, False) for n in profile.valid_nonzero)]
    fresh = any(n in coded for n, _ in tests)
    valid = np.empty(shape, dtype=bool) if fresh else np.ones(shape, dtype=bool)
    for name, finite in tests:
        c = coded.get(name)
        if c is None:
            continue
        if and_keep(valid, c.codes, packed=_keep_table(c.table, c.flags, finite, c.codes.dtype), overwrite=fresh):
            marked.add(name)
        fresh = False
    arrays = [(n, finite) for n, finite in tests if n not in coded and n not in keeps]
    last = next((i for i in range(len(arrays) - 1, -1, -1)
                 if arrays[i][1] and channels[arrays[i][0]].dtype == np.float32
                 and channels[arrays[i][0]].ndim == 2), None) if not keeps else None
    if last is not None:
        arrays.append(arrays.pop(last))
    for i, (name, finite) in enumerate(arrays):
        arr = channels[name]
        if last is not None and i == len(arrays) - 1:
            # Finite is -inf < x < inf; the count outside is not needed here.
            ranges[name] = interval_keep(arr, valid, keep=(-np.inf, np.inf), ok=(-np.inf, np.inf))[1:]
        elif finite:
            valid &= np.isfinite(arr)
        else:
            valid &= arr != 0
    for name, keep_finite in keeps.items():
        ranges[name] = keep_finite(valid)
    return valid, marked, ranges


def _keep_finite(spec: ChannelSpec, raw: RawTarget, camera: Mapping[str, float],
                 where: str) -> Callable[[BoolArray], tuple[float, float]] | None:
    """``valid &= isfinite(channel)`` and the channel's range on the pixels still valid,
    from its stored float values, when its chain is one op that offers it; else None."""
    if len(spec.ops) != 1 or CHANNELS[spec.name].components != 1:
        return None
    call = spec.ops[0]
    op = OPS[call.op]
    source = _source(spec, raw)
    if op.keep_finite is None or source.dtype.kind != "f":
        return None
    params = call.resolve(dict(camera))

    def keep(valid: BoolArray) -> tuple[float, float]:
        try:
            return op.keep_finite(source, params, valid)
        except OpInputError as err:
            raise InvalidPixelsError(f"{where}: decode[0] ({call.op}) on {raw.path}: {err}") from err

    return keep


def _valid_tests(profile: Profile, coded: Mapping[str, Coded], keeps: Mapping[str, object],
                 targets: Mapping[str, RawTarget], camera: Mapping[str, float],
                 compute: Callable[[], BoolArray]) -> ValidTests | None:
    """The tests of :func:`_valid_mask` as frame.ValidTests, when each is a coded channel's or
    the one ``keeps`` channel's interval; None when one must run on a decoded array."""
    found: list[tuple[AnyArray, AnyArray]] = []
    for names, finite in ((profile.valid_finite, True), (profile.valid_nonzero, False)):
        for name in names:
            c = coded.get(name)
            if c is not None:
                found.append((c.codes, _keep_table(c.table, c.flags, finite, c.codes.dtype)))
            elif name not in keeps:
                return None
    plane = None
    for name in keeps:
        spec = profile.channels[name]
        plane = _keep_plane(name, spec, targets[spec.target], camera)
        if plane is None:
            return None
    return ValidTests(tuple(found), plane, compute)


def _keep_plane(name: str, spec: ChannelSpec, raw: RawTarget,
                camera: Mapping[str, float]) -> tuple[AnyArray, float, float, float, float] | None:
    """The stored float32 plane and ``(lo, hi, fine_lo, fine_hi)`` of a ``keeps`` channel's
    test (frame.ValidTests.plane), when its op states them and every value it can keep
    fits the channel's range (so no range check can fail inside the fine bounds); else None."""
    op = OPS[spec.ops[0].op]
    source = _source(spec, raw)
    if op.keep_bounds is None or source.dtype != np.float32 or CHANNELS[name].is_integer:
        return None
    b = op.keep_bounds(spec.ops[0].resolve(dict(camera)))
    if _bounds_problem(name, b.out_lo, b.out_hi) is not None:
        return None
    return np.ascontiguousarray(source), b.lo, b.hi, b.fine_lo, b.fine_hi


def _check_range(name: str, arr: AnyArray, valid: BoolArray, where: str, source: str) -> None:
    canon = CHANNELS[name]
    if canon.is_integer:
        return
    if arr.ndim == 2 and arr.dtype == np.float32:
        from gbuftools.kernels import masked_stats

        # One pass without copying the valid pixels out: the common case of a scalar channel.
        n_nan, lo, hi = masked_stats(arr, valid)
        if n_nan:
            raise InvalidPixelsError(f"{where}: {n_nan} valid pixel(s) hold NaN (from {source})")
        if lo <= hi:
            _check_bounds(name, lo, hi, where, source)
        return
    if arr.ndim == 3 and arr.dtype == np.float32 and valid.shape == arr.shape[:2]:
        from gbuftools.kernels import vector_stats

        # The same checks in one pass over the vectors, without copying the valid pixels out.
        n_nan, lo, hi, short = vector_stats(arr, valid)
        if n_nan:
            raise InvalidPixelsError(f"{where}: {n_nan} valid pixel(s) hold NaN (from {source})")
        if lo > hi:
            return
        if name == "normal" and short:
            raise InvalidPixelsError(f"{where}: {short} valid pixel(s) hold a normal "
                                     f"shorter than 0.5 (zero normals?) (from {source})")
        _check_bounds(name, lo, hi, where, source)
        return
    sel = arr[valid]
    if sel.size == 0:
        return
    nan = np.isnan(sel)
    if nan.any():
        raise InvalidPixelsError(f"{where}: {int(nan.sum() if nan.ndim == 1 else nan.any(-1).sum())} "
                                 f"valid pixel(s) hold NaN (from {source})")
    lo, hi = float(sel.min()), float(sel.max())
    if name == "normal":
        short = np.einsum("ij,ij->i", sel, sel) < 0.25
        if short.any():
            raise InvalidPixelsError(f"{where}: {int(short.sum())} valid pixel(s) hold a normal "
                                     f"shorter than 0.5 (zero normals?) (from {source})")
    _check_bounds(name, lo, hi, where, source)


def _check_bounds(name: str, lo: float, hi: float, where: str, source: str) -> None:
    problem = _bounds_problem(name, lo, hi)
    if problem is not None:
        raise InvalidPixelsError(f"{where}: {problem} (from {source})")


def _bounds_problem(name: str, lo: float, hi: float) -> str | None:
    """Why valid values from ``lo`` to ``hi`` do not fit the channel's canonical range, or None.
    Values inside a range that fits also fit."""
    canon = CHANNELS[name]
    if name == "depth" and lo <= 0:
        return f"depth must be > 0 on valid pixels, found minimum {lo}"
    if lo < canon.lo - RANGE_TOLERANCE or hi > canon.hi + RANGE_TOLERANCE:
        return f"values must lie in [{canon.lo}, {canon.hi}], found [{lo:.6g}, {hi:.6g}]"
    return None


def decode(profile: Profile, targets: Mapping[str, RawTarget], *, camera: Mapping[str, float] | None = None,
           channels: Iterable[str] | None = None, frame_id: str = "frame", defer_valid: bool = False) -> Frame:
    """Decode raw targets into a Frame.

    Parameters
    ----------
    profile
        The engine profile, with its options applied.
    targets
        Raw targets by name, as :func:`read_frame_targets` returns them.
    camera
        Camera parameters the profile's ops need (``near``).
    channels
        Canonical channels to decode; all the profile decodes when None. The
        channels that define ``valid`` are always decoded too.
    frame_id
        Named in error messages and stored in the Frame.
    defer_valid
        Leave ``valid`` to be computed when first read, where its tests allow another pass
        to run them (``Frame.pending_valid``): :func:`gbuftools.classify.classify` then
        runs them in its table kernel's pass. The errors a bad value of a channel that
        defines validity raises come from that reader instead of from here.

    Raises
    ------
    CaptureError
        A target is missing, values cannot be decoded, or a channel leaves its
        canonical range on valid pixels.
    """
    camera = dict(camera or {})
    missing_cam = [k for k in profile.camera_required if k not in camera]
    if missing_cam:
        raise CaptureError(f"frame {frame_id}: camera parameter(s) {', '.join(missing_cam)} not given "
                           f"(profile {profile.id} needs {', '.join(profile.camera_required)})")
    names = channels_to_decode(profile, channels)
    if not targets:
        raise CaptureError(f"frame {frame_id}: no targets given")
    out: dict[str, AnyArray] = {}
    coded: dict[str, Coded] = {}
    absent: dict[str, str] = {}
    id_names: dict[str, dict[str, int]] = {}
    unnamed: dict[str, str] = {}

    # Channels that feed a derived channel are needed as arrays now; the others stay as
    # codes until something reads them.
    eager = {i for n in names if n in profile.derived for i in profile.derived[n].inputs}
    # One float channel that only defines validity, through an op that can test its output
    # from its input, is not decoded unless read (depth, in most profiles).
    keeps: dict[str, Callable[[BoolArray], tuple[float, float]]] = {}
    deferred: dict[str, Callable[[], AnyArray]] = {}
    # Channels whose values all came from code tables inside their range: nothing to check.
    in_range: set[str] = set()
    side_files: list[str] = []
    for name in profile.stored_inputs(names):
        spec = profile.channels[name]
        if spec.target not in targets:
            raise CaptureError(f"frame {frame_id}: channel {name!r} needs target {spec.target}, "
                               f"which was not read (read: {', '.join(targets)})")
        raw = targets[spec.target]
        why = _absence(spec, raw, profile)
        if why is not None:
            # An optional pass the file lacks: the frame goes without this channel and
            # says why, so a job that needs it fails naming the pass.
            absent[name] = why
            continue
        where = f"frame {frame_id}: channel {name}"
        as_codes = _decode_by_table(spec, raw, camera, where)
        if as_codes is not None:
            coded[name] = as_codes
        elif not keeps and name in profile.valid_finite and name not in profile.valid_nonzero \
                and name not in eager and \
                (keep := _keep_finite(spec, raw, camera, where)) is not None:
            keeps[name] = keep
            deferred[name] = functools.partial(_run_chain, spec, raw, camera, where)
        else:
            out[name], tabled = _chain(spec, raw, camera, where)
            # A normal's length check needs its vectors whatever their range.
            if tabled and name != "normal":
                in_range.add(name)
        if spec.names == "cryptomatte":
            found, reason = _names(spec, raw, side_files)
            if found is None:
                unnamed[name] = reason
            else:
                id_names[name] = found
    for name in (*profile.valid_finite, *profile.valid_nonzero):
        if name in absent:
            raise CaptureError(f"frame {frame_id}: channel {name!r} defines which pixels are valid, "
                               f"but {absent[name]}")
    for name in [n for n in coded if n in eager]:
        spec = profile.channels[name]
        out[name] = _materialise(spec, targets[spec.target], camera, f"frame {frame_id}: channel {name}",
                                 coded.pop(name))
    size = next(iter(targets.values())).size

    def mask() -> tuple[BoolArray, dict[str, tuple[float, float]]]:
        valid, marked, ranges = _valid_mask(profile, out, coded, keeps, size)
        # The channels that define validity were read through their codes just now, marks
        # counted; the exact check runs where a marked code occurred. The other coded channels
        # are checked by whatever reads them.
        for name in marked:
            coded[name].verify(valid)
        return valid, ranges

    def check_deferred(ranges: Mapping[str, tuple[float, float]]) -> None:
        for name in deferred:
            spec = profile.channels[name]
            if not CHANNELS[name].is_integer and ranges[name][0] <= ranges[name][1]:
                _check_bounds(name, *ranges[name], f"frame {frame_id}: channel {name}",
                              f"{targets[spec.target].path} {spec.source}")

    def compute_valid() -> BoolArray:
        valid, ranges = mask()
        check_deferred(ranges)
        return valid

    tests = None
    # Validity is left to its first reader only when nothing else here needs it: no array to
    # range-check, no derived channel to make.
    if defer_valid and all(n in in_range for n in out) and \
            all(n in out or n in coded or n in deferred or n in absent for n in names):
        tests = _valid_tests(profile, coded, keeps, targets, camera, compute_valid)
    if tests is not None:
        valid: BoolArray | ValidTests = tests
    else:
        valid, ranges = mask()
        for name in out:
            if name not in in_range:
                spec = profile.channels[name]
                _check_range(name, out[name], valid, f"frame {frame_id}: channel {name}",
                             f"{targets[spec.target].path} {spec.source}")
        check_deferred(ranges)
    for name in names:
        if name in out or name in coded or name in deferred or name in absent:
            continue
        d = profile.derived[name]
        lacking = [i for i in d.inputs if i not in out]
        if lacking:
            absent[name] = f"{d.derive} needs {', '.join(lacking)}: " + "; ".join(
                absent.get(i, "not decoded") for i in lacking)
            continue
        value = DERIVES[d.derive].derive({i: out[i] for i in d.inputs}, dict(d.params))
        out[name] = np.ascontiguousarray(value.astype(CHANNELS[name].dtype, copy=False))
        _check_range(name, out[name], valid, f"frame {frame_id}: channel {name}",
                     f"{d.derive} of {', '.join(d.inputs)}")
    approximate = _approximate(profile)
    meta = FrameMeta(
        frame_id=frame_id, profile_id=profile.id, profile_digest=profile.digest, engine=profile.engine,
        world_axes=profile.world_axes, depth_units=profile.depth_units, size=size,
        sources={t: str(r.path) for t, r in targets.items()}, camera=camera,
        options=dict(profile.selected),
        approximate=tuple(n for n in [*out, *coded, *deferred] if n in approximate),
        names={k: MappingProxyType(v) for k, v in id_names.items()}, unnamed=unnamed, absent=absent,
        side_files=tuple(dict.fromkeys(side_files)),
    )
    return Frame(frame_id, out, valid, meta, coded, deferred)


_APPROXIMATE = ByIdentity(64)


def _approximate(profile: Profile) -> frozenset[str]:
    """The channels a profile recovers only approximately; Profile.recovery also words the
    reason for each, which a frame does not need."""
    return _APPROXIMATE.get((profile,), (), lambda: frozenset(
        n for n in (*profile.channels, *profile.derived) if profile.recovery(n)[0] == "approximate"))


def run_checks(profile: Profile, frame: Frame) -> list[str]:
    """Run the profile's ``[[checks]]`` on a frame; return one message per failed check."""
    failures = []
    for check in profile.checks:
        if check.channel not in frame.channels:
            continue
        arr = frame.channels[check.channel][frame.valid]
        if arr.size == 0:
            continue
        if check.check == "unit_length":
            err = np.abs(np.linalg.norm(arr.astype(np.float64), axis=-1) - 1.0)
            worst = float(err.max())
            if worst > check.tolerance:
                failures.append(f"frame {frame.id}: {check.channel}: |length - 1| up to {worst:.3g} "
                                f"on {int((err > check.tolerance).sum())} pixel(s), tolerance "
                                f"{check.tolerance}")
        elif check.check == "range":
            canon = CHANNELS[check.channel]
            lo, hi = float(arr.min()), float(arr.max())
            if lo < canon.lo - check.tolerance or hi > canon.hi + check.tolerance:
                failures.append(f"frame {frame.id}: {check.channel}: range [{lo:.6g}, {hi:.6g}] "
                                f"outside [{canon.lo}, {canon.hi}]")
    return failures


__all__ = ["channels_to_decode", "decode", "read_frame_targets", "run_checks"]


def representable_values(profile: Profile, targets: Mapping[str, RawTarget], channel: str, *,
                         camera: Mapping[str, float] | None = None) -> list[AnyArray | None]:
    """Sorted distinct values each component of ``channel`` can decode to, from its code tables.

    One entry per canonical component: the values of the chain evaluated over every
    stored code (as decoding does), or None where no table exists (float32 storage, a
    derived channel, an op that mixes components). Used to snap fitted bounds to the
    values a capture can hold.
    """
    import dataclasses

    spec = profile.channels.get(channel)
    n = CHANNELS[channel].components
    if spec is None or spec.target not in targets or len(spec.components) != n:
        return [None] * n
    out: list[AnyArray | None] = []
    for comp in spec.components:
        key = _table_key(dataclasses.replace(spec, components=(comp,)), targets[spec.target], dict(camera or {}))
        if key is None:
            out.append(None)
            continue
        try:
            table = _code_table(key)
        except OpInputError:
            out.append(None)
            continue
        kept = table[table != _BAD_UINT] if table.dtype.kind == "u" else table[np.isfinite(table)]
        out.append(np.unique(kept))
    return out
