"""The closed vocabulary of decode ops: each op decodes one packing and knows its exact inverse.

Every op is pure numpy. ``decode`` turns stored values into canonical ones and
``encode`` is its inverse, so that ``decode(encode(x)) == x`` within the op's
stated ``precision``. Encoders serve the synthetic-dump generator and the tests;
they also let a user write captures in an engine's layout.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np

from gbuftools._typing import AnyArray

Kind = Literal["float", "uint"]


class OpInputError(ValueError):
    """Stored values that an op cannot decode (the decoder adds file, frame and channel)."""


@dataclass(frozen=True, slots=True)
class Param:
    name: str
    type: type
    doc: str
    required: bool = True
    default: Any = None
    camera_ok: bool = False  # may be given as { camera = "near" }
    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    nonzero: bool = False

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is not acceptable for this parameter, or None."""
        if isinstance(value, float) and not math.isfinite(value):
            return f"must be finite, found {value}"
        if self.lo is not None and value < self.lo:
            return f"must be >= {self.lo:g}, found {value}"
        if self.hi is not None and value > self.hi:
            return f"must be <= {self.hi:g}, found {value}"
        if self.positive and value <= 0:
            return f"must be > 0, found {value}"
        if self.nonzero and value == 0:
            return "must not be 0"
        return None


class KeepBounds(NamedTuple):
    """What ``OpSpec.keep_bounds`` gives, as float32 values: decode(x) is finite exactly where
    ``lo < x < hi``; for x in ``[fine_lo, fine_hi]`` decode does not refuse x, and where it is
    finite it lies in ``[out_lo, out_hi]``. A pass that finds every value inside the fine
    bounds therefore knows the mask ``keep_finite`` would make, and that the range of the
    channel's valid values lies in ``[out_lo, out_hi]``, without computing either."""

    lo: float
    hi: float
    fine_lo: float
    fine_hi: float
    out_lo: float
    out_hi: float


@dataclass(frozen=True, slots=True)
class OpSpec:
    """One op of the vocabulary.

    ``in_components`` of ``None`` accepts any component count;
    ``out_components`` of ``None`` keeps the input's count.
    """

    name: str
    doc: str
    source: str
    precision: str
    in_kind: tuple[Kind, ...]
    out_kind: Kind
    in_components: int | None
    out_components: int | None
    params: tuple[Param, ...]
    decode: Callable[[AnyArray, Mapping[str, Any]], AnyArray]
    encode: Callable[[AnyArray, Mapping[str, Any]], AnyArray]
    # For ops that refuse some inputs: which elements decode accepts, element by
    # element (the same test decode applies to the whole array). None: accepts all.
    domain: Callable[[AnyArray, Mapping[str, Any]], AnyArray] | None = None
    # For scalar ops whose output validity decides: ``keep_finite(x, params, valid)`` does
    # ``valid &= isfinite(decode(x))`` and returns (min, max) of decode(x) over the pixels
    # still valid (inf, -inf when none), without making decode(x); it raises OpInputError
    # where decode would. It lets a channel that only defines validity skip its array.
    keep_finite: Callable[[AnyArray, Mapping[str, Any], AnyArray], tuple[float, float]] | None = None
    # For ops with keep_finite whose test is an interval of the input: its bounds (KeepBounds),
    # so that another pass (the table kernel's) can run the test and know when the checks of
    # keep_finite could fail.
    keep_bounds: Callable[[Mapping[str, Any]], KeepBounds] | None = None
    # For vector ops whose input comes through one code table per component (the element-wise
    # ops before them evaluated over every stored code): ``from_tables(tables, codes, params)``
    # is decode of the vector ``tables[c][codes[c]]`` in the pass that gathers it, or None when
    # a code is refused (NaN in its table); it raises OpInputError where decode would.
    from_tables: Callable[[Sequence[AnyArray], Sequence[AnyArray], Mapping[str, Any]], AnyArray | None] | None = None

    def output_components(self, n: int) -> int:
        return n if self.out_components is None else self.out_components


OPS: dict[str, OpSpec] = {}


def _register(spec: OpSpec) -> None:
    OPS[spec.name] = spec


def _f32(x: AnyArray) -> AnyArray:
    return np.asarray(x, dtype=np.float32)


def _gpu_round(x: AnyArray) -> AnyArray:
    # D3D float->UNORM conversion rounds half up (floor(x + 0.5)), not to even.
    return np.floor(np.asarray(x, dtype=np.float64) + 0.5)


# The UNORM tolerance as float32, the type decode passes and the code kernel compares in:
# the check, the domain and kernels.unorm_codes must accept exactly the same values.
_UNORM_LO = float(np.float32(-1e-3))
_UNORM_HI = float(np.float32(1.0 + 1e-3))


def _check_unorm(x: AnyArray, what: str) -> None:
    lo = float(np.float32(x.min(initial=0.0)))
    hi = float(np.float32(x.max(initial=0.0)))
    # NaN propagates into min/max and fails both comparisons. A half-float copy of
    # k/(2^n-1) may overshoot 1 by half an ulp, nothing more.
    if lo >= _UNORM_LO and hi <= _UNORM_HI:
        return
    finite = np.isfinite(x)
    if not finite.all():
        raise OpInputError(f"{what}: {int((~finite).sum())} non-finite value(s) in a UNORM channel")
    raise OpInputError(f"{what}: values must lie in [0, 1], found [{lo:.6g}, {hi:.6g}]")


def _unorm_domain(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    """The elements _check_unorm accepts: finite, within [0, 1] up to its tolerance."""
    if x.dtype.kind == "u":
        return np.ones(x.shape, bool)
    with np.errstate(over="ignore"):
        v = np.asarray(x, dtype=np.float32)
    return np.isfinite(v) & (v >= np.float32(_UNORM_LO)) & (v <= np.float32(_UNORM_HI))


def _codes(x: AnyArray, bits: int) -> AnyArray:
    """The UNORM codes of values in [0, 1] (already checked), as uint32."""
    scale = 2**bits - 1
    if bits <= 12:
        # float32 keeps x * scale within 3e-4 of a code here: far from any rounding tie
        # for stored codes, and half the memory traffic of float64.
        v = np.asarray(x, dtype=np.float32) * np.float32(scale)
        v += np.float32(0.5)
        np.floor(v, out=v)
        np.clip(v, 0, scale, out=v)
        return v.astype(np.uint32)
    return np.clip(_gpu_round(np.asarray(x, dtype=np.float64) * scale), 0, scale).astype(np.uint32)


@functools.cache
def _code_values(bits: int) -> AnyArray:
    """k / (2^n - 1) for every code, rounded once from float64 to float32."""
    return (np.arange(2**bits, dtype=np.float64) / (2**bits - 1)).astype(np.float32)


def _checked_codes(x: AnyArray, bits: int, what: str) -> AnyArray:
    """_check_unorm then _codes; for float32 data of up to 12 bits, one parallel kernel pass
    that computes the same codes and counts the values _check_unorm would reject."""
    if x.dtype == np.float32 and bits <= 12 and x.size:
        from gbuftools.kernels import unorm_codes

        codes, outside = unorm_codes(x, bits)
        if outside:
            _check_unorm(x, what)
        return codes
    _check_unorm(x, what)
    return _codes(x, bits)


def _quantize_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    bits = p["bits"]
    if bits <= 16:
        return _code_values(bits)[_checked_codes(x, bits, "quantize")]
    _check_unorm(x, "quantize")
    scale = float(2**bits - 1)
    return _f32(np.clip(_gpu_round(x * scale), 0, scale) / scale)


_register(OpSpec(
    name="quantize",
    doc="Snap a UNORM value to the nearest code of an n-bit render target, k/(2^n-1). "
        "A texel saved as half, float, 8- or 16-bit integers then decodes to one value.",
    source="D3D11 functional spec, 3.2.3.6 FLOAT -> UNORM conversion (round to nearest)",
    precision="exact: the output is the stored code",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(Param("bits", int, "bit depth of the engine's render target channel", lo=1, hi=32),),
    decode=_quantize_decode,
    domain=_unorm_domain,
    encode=_quantize_decode,
))


def _unorm_to_uint_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    if x.dtype.kind == "u":
        return x.astype(np.uint32)
    return _checked_codes(x, p["bits"], "unorm_to_uint")


def _unorm_to_uint_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return _f32(np.asarray(x, dtype=np.float64) / float(2 ** p["bits"] - 1))


_register(OpSpec(
    name="unorm_to_uint",
    doc="Recover the integer code k of an n-bit UNORM value k/(2^n-1). Integer input "
        "(a UINT EXR channel holding the code itself) passes through unchanged.",
    source="D3D11 functional spec, UNORM conversion; Unreal DeferredShadingCommon.ush "
           "(DecodeShadingModelId reads round(GBufferB.a * 255))",
    precision="exact",
    in_kind=("float", "uint"), out_kind="uint", in_components=None, out_components=None,
    params=(Param("bits", int, "bit depth of the UNORM channel", lo=1, hi=32),),
    decode=_unorm_to_uint_decode,
    domain=_unorm_domain,
    encode=_unorm_to_uint_encode,
))


def _bitfield_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return (x.astype(np.uint32) >> np.uint32(p["lsb"])) & np.uint32((1 << p["width"]) - 1)


def _bitfield_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x).astype(np.uint32)
    if (v >> np.uint32(p["width"])).any():
        raise OpInputError(f"bitfield: value {int(v.max())} does not fit in {p['width']} bits")
    return v << np.uint32(p["lsb"])


_register(OpSpec(
    name="bitfield",
    doc="Extract `width` bits starting at bit `lsb` and shift them down: (x >> lsb) & (2^width - 1).",
    source="bit packing as used by Unreal GBufferB.a (ShadingModelID in bits 0-3)",
    precision="exact",
    in_kind=("uint",), out_kind="uint", in_components=1, out_components=1,
    params=(Param("lsb", int, "lowest bit of the field", lo=0, hi=31),
            Param("width", int, "number of bits", lo=1, hi=32)),
    decode=_bitfield_decode,
    encode=_bitfield_encode,
))


def _bitmask_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return x.astype(np.uint32) & np.uint32(p["mask"])


def _bitmask_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x).astype(np.uint32)
    if (v & ~np.uint32(p["mask"])).any():
        raise OpInputError(f"bitmask: value has bits outside mask {p['mask']:#x}")
    return v


_register(OpSpec(
    name="bitmask",
    doc="Keep the bits of `mask` in place: x & mask. Used where an engine defines flags by "
        "their in-place values (Unreal SKIP_VELOCITY_MASK = 0x80).",
    source="Unreal DeferredShadingCommon.ush (SelectiveOutputMask bits 4-7 of GBufferB.a)",
    precision="exact",
    in_kind=("uint",), out_kind="uint", in_components=1, out_components=1,
    params=(Param("mask", int, "bit mask, e.g. 240 (0xF0)", lo=1, hi=2**32 - 1),),
    decode=_bitmask_decode,
    encode=_bitmask_encode,
))


def _unorm_to_snorm_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return _f32(np.asarray(x, dtype=np.float32) * 2.0 - 1.0)


def _unorm_to_snorm_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return _f32(np.asarray(x, dtype=np.float32) * 0.5 + 0.5)


_register(OpSpec(
    name="unorm_to_snorm",
    doc="Undo the bias of a signed value stored in a UNORM target: 2x - 1.",
    source="Unreal DeferredShadingCommon.ush EncodeNormal/DecodeNormal (n*0.5+0.5)",
    precision="exact in float32 up to one ulp",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(),
    decode=_unorm_to_snorm_decode,
    encode=_unorm_to_snorm_encode,
))


# The unit-length check looks at this many evenly spaced pixels at most: a median of the
# whole 1080p frame (a partition of 2 million lengths) cost more than normalising it.
UNIT_CHECK_SAMPLES = 1 << 16


def _normalize_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    from gbuftools.kernels import normalize3

    v = np.ascontiguousarray(x, dtype=np.float32)
    # Zero vectors (cleared pixels) stay zero rather than turning into NaN; decode refuses
    # them on valid pixels. A NaN component makes the vector NaN, so that it is reported as
    # NaN and not as a zero normal (the kernel sums x*x + y*y + z*z in float32).
    out, length = normalize3(v)
    tolerance = p.get("unit_tolerance", 0.0)
    if tolerance:
        step = _unit_check_step(length.size)
        rows = v.reshape(-1, 3)[::step]
        _check_unit_length([rows[:, c] for c in range(3)], length.reshape(-1)[::step], tolerance)
    return out


def _normalize_from_tables(tables: Sequence[AnyArray], codes: Sequence[AnyArray],
                           p: Mapping[str, Any]) -> AnyArray | None:
    from gbuftools.kernels import gather_normalize3

    tolerance = p.get("unit_tolerance", 0.0)
    step = _unit_check_step(codes[0].size) if tolerance else 0
    out, refused, sample_v, sample_len = gather_normalize3(list(tables), list(codes), sample_step=step)
    if refused:
        return None
    if tolerance:
        _check_unit_length(sample_v, sample_len, tolerance)
    return out


def _unit_check_step(n: int) -> int:
    """The stride between the pixels the unit-length check looks at."""
    return max(1, n // UNIT_CHECK_SAMPLES)


def _check_unit_length(components: Sequence[AnyArray], lengths: AnyArray, tolerance: float) -> None:
    """Refuse vectors whose median |length - 1| over the sampled pixels exceeds ``tolerance``;
    ``components`` holds the x, y, z of the sampled vectors, ``lengths`` their lengths.

    Stored biased-XYZ normals are unit length up to quantisation; other data in the same
    target (an octahedral pair, say) is not. Cleared texels (-1, -1, -1) are left out, so a
    sky-heavy frame is not mistaken for such data."""
    # One comparison per component: np.all over a last axis of three is a slow reduction.
    cleared = functools.reduce(np.logical_and, [c == -1 for c in components])
    stored = lengths[~cleared]
    if not stored.size:
        return
    deviation = np.abs(stored - 1)
    if _median_exceeds(deviation, tolerance):
        raise OpInputError(
            f"normalize: the stored vectors are not unit length (median |length - 1| = "
            f"{float(np.median(deviation)):.3g} > {tolerance}, over {stored.size} evenly "
            "spaced pixels): this target does not hold biased-XYZ normals (an octahedral encoding, "
            "such as Unreal's mobile deferred GBufferA, or another layout)")


def _median_exceeds(x: AnyArray, limit: float) -> bool:
    """``float(np.median(x)) > limit`` for a non-empty float array, from a count where that
    decides it, which it does but at a tie: a count is one pass, np.median a partition.

    With c of the m values above the limit, the median (the middle value, or the mean of the
    two middle ones, which lies between them) exceeds it when 2c > m and does not when 2c < m;
    at 2c = m, where the two middle values straddle the limit, with a NaN (which np.median
    returns), or with a limit so large that the mean of two values below it can overflow to
    inf in x's type, np.median decides."""
    above = 2 * int(np.count_nonzero(x.astype(np.float64) > limit))
    if above != x.size and limit <= float(np.finfo(x.dtype).max) / 2 and not np.isnan(x).any():
        return above > x.size
    return float(np.median(x)) > limit


def _normalize_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return _f32(x)


_register(OpSpec(
    name="normalize",
    doc="Scale a 3-vector to unit length, which absorbs the quantisation of each component.",
    source="Unreal DeferredShadingCommon.ush DecodeNormal (normalize after the bias)",
    precision="unit length within 1e-6; the direction keeps its quantised value",
    in_kind=("float",), out_kind="float", in_components=3, out_components=3,
    params=(Param("unit_tolerance", float, "refuse data whose median |length - 1| exceeds this "
                  "(0: no check)", required=False, default=0.0, lo=0.0),),
    decode=_normalize_decode,
    encode=_normalize_encode,
    from_tables=_normalize_from_tables,
))


def _srgb_to_linear_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x, dtype=np.float64)
    return _f32(np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.04045) + 0.055) / 1.055) ** 2.4))


def _srgb_to_linear_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x, dtype=np.float64)
    return _f32(np.where(v <= 0.0031308, v * 12.92,
                         1.055 * np.maximum(v, 0.0031308) ** (1 / 2.4) - 0.055))


_register(OpSpec(
    name="srgb_to_linear",
    doc="The exact piecewise sRGB EOTF (IEC 61966-2-1), as GPUs apply it when reading an "
        "sRGB-typed render target. Alpha is never sRGB-encoded: apply this to RGB only.",
    source="IEC 61966-2-1; Unreal GBufferInfo.cpp (GBufferC is an sRGB target)",
    precision="exact up to float32 rounding; round trip of 8-bit codes is exact",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(),
    decode=_srgb_to_linear_decode,
    encode=_srgb_to_linear_encode,
))


_register(OpSpec(
    name="linear_to_srgb",
    doc="The exact sRGB OETF: for captures whose tool already applied the GPU's sRGB read "
        "conversion (float dumps of an sRGB target), so that `quantize` can snap the value "
        "back onto the target's 8-bit code grid before `srgb_to_linear`.",
    source="IEC 61966-2-1; sRGB dumps: PNG keeps the stored bytes, float formats get linear values",
    precision="exact up to float32 rounding",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(),
    decode=_srgb_to_linear_encode,
    encode=_srgb_to_linear_decode,
))


def _one_minus(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return _f32(1.0 - np.asarray(x, dtype=np.float32))


_register(OpSpec(
    name="one_minus",
    doc="1 - x: smoothness or gloss to perceptual roughness, and back.",
    source="Unity UnityStandardUtils.cginc (roughness = 1 - smoothness); CryEngine ShadeLib.cfi",
    precision="exact in float32 up to one ulp",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(),
    decode=_one_minus,
    encode=_one_minus,
))


def _reversed_z_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    from gbuftools.kernels import reversed_z_depth

    d = np.asarray(x, dtype=np.float32)
    # A parallel kernel; tests/reference.py's numpy version is its oracle, bit for bit.
    depth, n_bad = reversed_z_depth(d, float(np.float32(p["near"])))
    if n_bad:
        _refuse_device_depth(d)
    return depth


def _refuse_device_depth(d: AnyArray) -> None:
    bad = ~np.isfinite(d) | (d < 0)
    raise OpInputError(
        f"reversed_z_to_view_depth: device depth must be finite and >= 0, found "
        f"{int(bad.sum())} bad value(s) (e.g. {float(d[bad].flat[0])!r})")


def _reversed_z_bounds(p: Mapping[str, Any]) -> KeepBounds:
    return _reversed_z_bounds_at(np.float32(p["near"]))


@functools.lru_cache(maxsize=64)
def _reversed_z_bounds_at(near: np.float32) -> KeepBounds:
    """Made once per near plane rather than once per frame, like _overflowing_divisor."""
    fmax = float(np.finfo(np.float32).max)
    # near / d for d up to near * 2**126 is at least the smallest normal float32, never 0
    # (division rounds monotonically and that bound is representable); d is finite up to fmax.
    tiny = np.finfo(np.float32).tiny
    fine_hi = np.float32(min(fmax, float(near) / float(tiny)))
    while near / fine_hi < tiny:
        fine_hi = np.nextafter(fine_hi, np.float32(0))
    # near / d is finite exactly where d lies above the largest device depth whose quotient
    # overflows (a tiny one, or 0) and below inf.
    return KeepBounds(_overflowing_divisor(near), np.inf, 0.0, float(fine_hi), float(tiny), fmax)


def _reversed_z_keep(x: AnyArray, p: Mapping[str, Any], valid: AnyArray) -> tuple[float, float]:
    from gbuftools.kernels import interval_keep

    d = np.ascontiguousarray(x, dtype=np.float32)
    near = np.float32(p["near"])
    bounds = _reversed_z_bounds(p)
    n_bad, lo, hi = interval_keep(d, valid, keep=(bounds.lo, bounds.hi), ok=(0.0, float(np.finfo(np.float32).max)))
    if n_bad:
        _refuse_device_depth(d)
    if lo > hi:
        return np.inf, -np.inf
    # float32 division is monotone, so the depth range is near over the device depth range, reversed.
    return float(near / np.float32(hi)), float(near / np.float32(lo))


@functools.lru_cache(maxsize=64)
def _overflowing_divisor(near: np.float32) -> float:
    """The largest float32 d >= 0 for which near / d, in float32, is not finite (a search
    of float32 steps, made once per near plane rather than once per frame)."""
    with np.errstate(divide="ignore", over="ignore"):
        d = near / np.finfo(np.float32).max
        while d > 0 and np.isfinite(near / d):
            d = np.nextafter(d, np.float32(0))
        while not np.isfinite(near / np.nextafter(d, np.float32(np.inf))):
            d = np.nextafter(d, np.float32(np.inf))
    return float(d)


def _reversed_z_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    z = np.asarray(x, dtype=np.float32)
    near = np.float32(p["near"])
    return _f32(np.where(np.isfinite(z), near / np.where(np.isfinite(z), z, 1), 0))


_register(OpSpec(
    name="reversed_z_to_view_depth",
    doc="Reversed-Z device depth with an infinite far plane to planar view depth: near / d. "
        "d = 0 (nothing drawn) becomes inf.",
    source="Unreal SceneView.cpp CreateInvDeviceZToWorldZTransform and Common.ush "
           "ConvertFromDeviceZ (reversed infinite perspective: SceneDepth = near / DeviceZ)",
    precision="relative 1e-6 (float32 division); a half-float capture of d limits it to ~5e-4",
    in_kind=("float",), out_kind="float", in_components=1, out_components=1,
    params=(Param("near", float, "near clip plane in engine units", camera_ok=True, positive=True),),
    decode=_reversed_z_decode,
    domain=lambda x, _: np.isfinite(x) & (x >= 0),
    keep_finite=_reversed_z_keep,
    keep_bounds=_reversed_z_bounds,
    encode=_reversed_z_encode,
))


def _scale_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return _f32(np.asarray(x, dtype=np.float32) * np.float32(p["factor"]))


def _scale_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return _f32(np.asarray(x, dtype=np.float32) / np.float32(p["factor"]))


_register(OpSpec(
    name="scale",
    doc="Multiply by a constant: unit changes, or a linear depth target stored as a fraction of far.",
    source="generic",
    precision="relative 1e-7 (float32)",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(Param("factor", float, "the multiplier", camera_ok=True, nonzero=True),),
    decode=_scale_decode,
    encode=_scale_encode,
))


def _irradiance_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    e = np.asarray(x, dtype=np.float64)
    return _f32(np.maximum(2.0 ** (16.0 * e - 8.0) - 2.0 ** -8, 0.0) / p["pre_exposure"])


def _irradiance_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    lum = np.asarray(x, dtype=np.float64) * p["pre_exposure"]
    return _f32(np.log2(lum + 2.0 ** -8) / 16.0 + 0.5)


_register(OpSpec(
    name="decode_indirect_irradiance",
    doc="Unreal's log encoding of indirect irradiance in GBufferC.a (static lighting allowed): "
        "L = (2^(16e - 8) - 2^-8) / pre_exposure.",
    source="Unreal DeferredShadingCommon.ush EncodeIndirectIrradiance / DecodeIndirectIrradiance",
    precision="an 8-bit code spans 2.2 % of (L + 2^-8) (16 stops over 255 codes); Unreal "
              "adds a +-0.5/255 dither on write, so captures are +-1 code noisy",
    in_kind=("float",), out_kind="float", in_components=1, out_components=1,
    params=(Param("pre_exposure", float, "the view's pre-exposure", required=False, default=1.0,
                  camera_ok=True, positive=True),),
    decode=_irradiance_decode,
    encode=_irradiance_encode,
))


def _far_to_inf_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x, dtype=np.float32)
    # +inf means no geometry; NaN and -inf mean nothing and would otherwise pass for it,
    # since the pixel's validity is read from this very channel.
    bad = np.isnan(v) | (v == -np.inf)
    if bad.any():
        _refuse_far_depth(v, p)
    return _f32(np.where(v >= np.float32(p["threshold"]), np.inf, v))


def _refuse_far_depth(v: AnyArray, p: Mapping[str, Any]) -> None:
    bad = np.isnan(v) | (v == -np.inf)
    raise OpInputError(f"far_to_inf: {int(bad.sum())} depth value(s) are NaN or -inf "
                       f"(e.g. {float(v[bad].flat[0])!r}); only +inf or values >= "
                       f"{p['threshold']:g} mean no geometry")


def _far_to_inf_bounds(p: Mapping[str, Any]) -> KeepBounds:
    return _far_to_inf_bounds_at(float(np.float32(p["threshold"])))


@functools.lru_cache(maxsize=64)
def _far_to_inf_bounds_at(threshold: float) -> KeepBounds:
    # Finite output exactly below the threshold, where the output is the input; only NaN and
    # -inf are refused. The fine bounds leave out 0 and below, which no depth may hold.
    smallest = float(np.nextafter(np.float32(0), np.float32(1)))
    return KeepBounds(-np.inf, threshold, smallest, np.inf, smallest, threshold)


def _far_to_inf_keep(x: AnyArray, p: Mapping[str, Any], valid: AnyArray) -> tuple[float, float]:
    from gbuftools.kernels import interval_keep

    v = np.ascontiguousarray(x, dtype=np.float32)
    bounds = _far_to_inf_bounds(p)
    n_bad, lo, hi = interval_keep(v, valid, keep=(bounds.lo, bounds.hi), ok=(-float(np.finfo(np.float32).max), np.inf))
    if n_bad:
        _refuse_far_depth(v, p)
    return lo, hi


def _far_to_inf_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return _f32(x)


_register(OpSpec(
    name="far_to_inf",
    doc="Treat depths at or beyond `threshold` as no geometry (inf): exports clamp the "
        "background to a large finite value (e.g. the half-float maximum 65504).",
    source="Unreal SceneDepthWorldUnits visualisation of pixels with DeviceZ = 0",
    precision="exact below the threshold",
    in_kind=("float",), out_kind="float", in_components=1, out_components=1,
    params=(Param("threshold", float, "smallest depth that means no geometry", positive=True),),
    decode=_far_to_inf_decode,
    domain=lambda x, _: ~(np.isnan(x) | (x == -np.inf)),
    keep_finite=_far_to_inf_keep,
    keep_bounds=_far_to_inf_bounds,
    encode=_far_to_inf_encode,
))


def _unpack_888_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    _check_unorm(x, "unpack_888_to_1212")
    # Unity's Unpack888ToFloat2 recovers bytes as uint(x * 255.5), a truncation
    # that tolerates a texel slightly below its code.
    b = np.floor(np.asarray(x, dtype=np.float32) * np.float32(255.5)).astype(np.uint32)
    b = np.minimum(b, 255)
    ix = b[..., 0] | ((b[..., 2] & 15) << 8)
    iy = b[..., 1] | ((b[..., 2] >> 4) << 8)
    return _f32(np.stack([ix, iy], axis=-1).astype(np.float32) / np.float32(4095.0))


def _unpack_888_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    f = np.clip(np.asarray(x, dtype=np.float32), 0, 1)
    # PackFloat2To888: uint(f * 4095.5) in float32, i.e. floor, not round.
    i = np.floor(f * np.float32(4095.5)).astype(np.uint32)
    hi = i >> 8
    lo = i & 255
    b = np.stack([lo[..., 0], lo[..., 1], hi[..., 0] | (hi[..., 1] << 4)], axis=-1)
    return _f32(b.astype(np.float32) / np.float32(255.0))


_register(OpSpec(
    name="unpack_888_to_1212",
    doc="Two 12-bit values packed into three 8-bit channels (low bytes in R and G, the two "
        "high nibbles in B), as Unity packs octahedral normals. Output in [0, 1]^2.",
    source="Unity Graphics, com.unity.render-pipelines.core/ShaderLibrary/Packing.hlsl: "
           "PackFloat2To888 (i = uint(f * 4095.5)), Unpack888ToFloat2 (b = uint(x * 255.5))",
    precision="bit-exact with Unity's packing; the pack floors, so a value reads up to one "
              "12-bit code (1/4095) low",
    in_kind=("float",), out_kind="float", in_components=3, out_components=2,
    params=(),
    decode=_unpack_888_decode,
    domain=_unorm_domain,
    encode=_unpack_888_encode,
))


def _oct_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    # One parallel pass (tests/reference.py holds the numpy version); imported here so
    # that loading profiles does not load numba.
    from gbuftools.kernels import octahedral_decode

    return octahedral_decode(np.asarray(x, dtype=np.float32))


def _oct_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    n = np.asarray(x, dtype=np.float64)
    n = n / np.maximum(np.abs(n).sum(axis=-1, keepdims=True), 1e-6)
    px, py, pz = n[..., 0], n[..., 1], n[..., 2]
    fx = np.where(pz < 0, (1 - np.abs(py)) * np.where(px >= 0, 1, -1), px)
    fy = np.where(pz < 0, (1 - np.abs(px)) * np.where(py >= 0, 1, -1), py)
    return _f32(np.stack([fx, fy], axis=-1))


_register(OpSpec(
    name="octahedral_decode",
    doc="Octahedral (L1-projection) unit-vector decode from [-1, 1]^2, renormalised. Unreal "
        "and Unity use the same mapping; they differ only on the equator, where both agree.",
    source="Unity Packing.hlsl PackNormalOctQuadEncode / UnpackNormalOctQuadEncode; Unreal "
           "Common.ush UnitVectorToOctahedron / OctahedronToUnitVector",
    precision="exact up to float32; the stored resolution (e.g. 12:12) sets the angle error",
    in_kind=("float",), out_kind="float", in_components=2, out_components=3,
    params=(),
    decode=_oct_decode,
    encode=_oct_encode,
))


def _square_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x, dtype=np.float32)
    return _f32(v * v)


def _square_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return _f32(np.sqrt(np.maximum(np.asarray(x, dtype=np.float32), 0)))


_register(OpSpec(
    name="square",
    doc="x^2: undo a gamma-2 (square-root) storage, as CryEngine stores sqrt(albedo) and "
        "sqrt(F0), and as Frostbite's f0 = 0.16 * reflectance^2 needs.",
    source="CRYENGINE Engine/Shaders/HWScripts/CryFX/Common.cfi EncodeGBuffer / DecodeGBuffer",
    precision="relative 2 * (stored step) near 0; an 8-bit sqrt code keeps dark values finely",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(),
    decode=_square_decode,
    encode=_square_encode,
))


_YCC = np.array([[0.299, 0.587, 0.114], [-0.1687, -0.3312, 0.5], [0.5, -0.4186, -0.0813]])
_YCC_INV = np.array([[1.0, 0.0, 1.402], [1.0, -0.3441, -0.7141], [1.0, 1.772, 0.0]])


def _ycbcr_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x, dtype=np.float64).copy()
    v[..., 1:] = (v[..., 1:] - p["chroma_bias"]) / p["chroma_scale"]
    return _f32(v @ _YCC_INV.T)


def _ycbcr_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x, dtype=np.float64) @ _YCC.T
    v[..., 1:] = v[..., 1:] * p["chroma_scale"] + p["chroma_bias"]
    return _f32(v)


_register(OpSpec(
    name="ycbcr_to_rgb",
    doc="Y'CbCr (BT.601 weights) to RGB, chroma stored as c * chroma_scale + chroma_bias. "
        "CryEngine packs its reflectance colour this way with scale = bias = 127/255.",
    source="CRYENGINE Common.cfi EncodeColorYCC / DecodeColorYCC",
    precision="the engine's 4-digit matrices are not exact inverses: ~3e-4 round trip",
    in_kind=("float",), out_kind="float", in_components=3, out_components=3,
    params=(Param("chroma_scale", float, "scale of the stored chroma", required=False,
                  default=127 / 255, nonzero=True),
            Param("chroma_bias", float, "offset of the stored chroma", required=False,
                  default=127 / 255)),
    decode=_ycbcr_decode,
    encode=_ycbcr_encode,
))


def _fast_srgb_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    c = np.asarray(x, dtype=np.float32)
    return _f32(c * (c * (c * np.float32(0.305306011) + np.float32(0.682171111))
                     + np.float32(0.012522878)))


def _fast_srgb_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    v = np.maximum(np.asarray(x, dtype=np.float32), 0)
    return _f32(np.clip(np.float32(1.055) * v ** np.float32(0.416666667) - np.float32(0.055), 0, 1))


_register(OpSpec(
    name="fast_srgb_to_linear",
    doc="Unity's polynomial sRGB approximation (FastSRGBToLinear); its encoder is Unity's "
        "FastLinearToSRGB, as HDRP writes F0. The pair is not an exact inverse, in the engine too.",
    source="Unity Graphics com.unity.render-pipelines.core/ShaderLibrary/Color.hlsl "
           "FastSRGBToLinear / FastLinearToSRGB; HDRP Lit.hlsl EncodeIntoGBuffer",
    precision="the engine's own decode of its encode is off by up to 0.0017 absolute, 7 % "
              "relative above 0.02 (0.04 -> 0.0394 before 8-bit storage); gbuftools "
              "reproduces the engine, not the ideal value",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(),
    decode=_fast_srgb_decode,
    encode=_fast_srgb_encode,
))


def _rz_finite_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    d = np.asarray(x, dtype=np.float64)
    if not np.isfinite(d).all() or (d < 0).any() or (d > 1).any():
        raise OpInputError("reversed_z_finite_to_view_depth: device depth must lie in [0, 1]")
    n, f = float(p["near"]), float(p["far"])
    z = n * f / (n + d * (f - n))
    return _f32(np.where(d > 0, z, np.inf))


def _rz_finite_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    z = np.asarray(x, dtype=np.float64)
    n, f = float(p["near"]), float(p["far"])
    fin = np.isfinite(z)
    return _f32(np.where(fin, (n * f / np.where(fin, z, 1) - n) / (f - n), 0))


_register(OpSpec(
    name="reversed_z_finite_to_view_depth",
    doc="Reversed-Z device depth with a finite far plane to planar view depth: "
        "n f / (n + d (f - n)). d = 0 (cleared, the far plane) becomes inf.",
    source="Unity UnityCG.cginc LinearEyeDepth with _ZBufferParams for reversed Z "
           "(x = f/n - 1, y = 1, z = x/f, w = 1/f)",
    precision="relative 1e-6 near the camera; float32 device depth loses precision towards far",
    in_kind=("float",), out_kind="float", in_components=1, out_components=1,
    params=(Param("near", float, "near clip plane", camera_ok=True, positive=True),
            Param("far", float, "far clip plane", camera_ok=True, positive=True)),
    decode=_rz_finite_decode,
    domain=lambda x, _: np.isfinite(x) & (x >= 0) & (x <= 1),
    encode=_rz_finite_encode,
))


def _z_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    d = np.asarray(x, dtype=np.float64)
    if not np.isfinite(d).all() or (d < 0).any() or (d > 1).any():
        raise OpInputError("z_to_view_depth: device depth must lie in [0, 1]")
    n, f = float(p["near"]), float(p["far"])
    return _f32(np.where(d < 1, n * f / (f - d * (f - n)), np.inf))


def _z_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    z = np.asarray(x, dtype=np.float64)
    n, f = float(p["near"]), float(p["far"])
    fin = np.isfinite(z)
    return _f32(np.where(fin, (f - n * f / np.where(fin, z, 1)) / (f - n), 1))


_register(OpSpec(
    name="z_to_view_depth",
    doc="Conventional device depth (near 0, far 1) to planar view depth: n f / (f - d (f - n)). "
        "d = 1 (cleared) becomes inf.",
    source="standard D3D perspective projection; Unity on OpenGL-like platforms",
    precision="relative error about z / near * 6e-8 with float32 device depth (1e-6 near the "
              "camera, 6e-5 at 1000 near-plane distances)",
    in_kind=("float",), out_kind="float", in_components=1, out_components=1,
    params=(Param("near", float, "near clip plane", camera_ok=True, positive=True),
            Param("far", float, "far clip plane", camera_ok=True, positive=True)),
    decode=_z_decode,
    domain=lambda x, _: np.isfinite(x) & (x >= 0) & (x <= 1),
    encode=_z_encode,
))


def _scale_bias_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return _f32(np.asarray(x, dtype=np.float64) * p["scale"] + p["bias"])


def _scale_bias_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return _f32((np.asarray(x, dtype=np.float64) - p["bias"]) / p["scale"])


_register(OpSpec(
    name="scale_bias",
    doc="x * scale + bias: a linear remap, e.g. URP's reflectivity r = 0.04 + 0.96 m back to "
        "metallic (scale = 1/0.96, bias = -0.04/0.96).",
    source="generic; Unity URP BRDF.hlsl MetallicFromReflectivity",
    precision="relative 1e-7 (float64 arithmetic, float32 result)",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(Param("scale", float, "the multiplier", nonzero=True), Param("bias", float, "the offset")),
    decode=_scale_bias_decode,
    encode=_scale_bias_encode,
))


def _clamp_decode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    return _f32(np.clip(np.asarray(x, dtype=np.float32), p["lo"], p["hi"]))


def _clamp_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return _f32(x)


_register(OpSpec(
    name="clamp",
    doc="Clip to [lo, hi], where an engine's own decode does (URP clamps the metallic it "
        "recovers from reflectivity at 0: a dielectric's byte decodes to -0.0008).",
    source="Unity URP UnityGBuffer.hlsl (saturate on decode)",
    precision="exact inside [lo, hi]",
    in_kind=("float",), out_kind="float", in_components=None, out_components=None,
    params=(Param("lo", float, "lower limit"), Param("hi", float, "upper limit")),
    decode=_clamp_decode,
    encode=_clamp_encode,
))


# Values from here up do not fit uint32: casting them would wrap silently.
_UINT32_END = 2.0**32


def _floor_to_uint_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x, dtype=np.float64)
    if not np.isfinite(v).all() or (v < 0).any() or (v >= _UINT32_END).any():
        raise OpInputError("floor_to_uint: values must be finite, >= 0 and < 2^32")
    # The 1e-6 absorbs float error of a code stored as (k + 0) / K.
    return np.floor(v + 1e-6).astype(np.uint32)


def _floor_to_uint_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return _f32(np.asarray(x, dtype=np.float64))


_register(OpSpec(
    name="floor_to_uint",
    doc="The integer part of a value that packs an integer with a fraction, as CryEngine's "
        "GBuffer A.w = (lighting model + fraction * 255/256) / (3 + 255/256).",
    source="CRYENGINE Common.cfi EncodeGBuffer / DecodeGBuffer (TWO_BITS_EXTRACTION_FACTOR)",
    precision="exact for the stored integer",
    in_kind=("float",), out_kind="uint", in_components=None, out_components=None,
    params=(),
    decode=_floor_to_uint_decode,
    domain=lambda x, _: np.isfinite(x) & (x >= 0) & (np.asarray(x, dtype=np.float64) < _UINT32_END),
    encode=_floor_to_uint_encode,
))


def _float_to_uint_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    v = np.asarray(x, dtype=np.float64)
    bad = ~np.isfinite(v) | (v < 0) | (v != np.round(v)) | (v >= _UINT32_END)
    if bad.any():
        raise OpInputError(f"float_to_uint: {int(bad.sum())} value(s) are not integers in "
                           f"[0, 2^32) (e.g. {float(v[bad].flat[0])!r})")
    return v.astype(np.uint32)


_register(OpSpec(
    name="float_to_uint",
    doc="Integers stored as floats (Blender's IndexOB / IndexMA passes) to uint.",
    source="Blender Cycles film passes (object and material index written as float)",
    precision="exact up to 2^24",
    in_kind=("float",), out_kind="uint", in_components=None, out_components=None,
    params=(),
    decode=_float_to_uint_decode,
    domain=lambda x, _: (np.isfinite(x) & (x >= 0) & (x == np.round(x))
                         & (np.asarray(x, dtype=np.float64) < _UINT32_END)),
    encode=_floor_to_uint_encode,
))


def _float_bits_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return np.ascontiguousarray(np.asarray(x, dtype=np.float32)).view(np.uint32).copy()


def _float_bits_encode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return np.ascontiguousarray(np.asarray(x, dtype=np.uint32)).view(np.float32).copy()


_register(OpSpec(
    name="float_bits_to_uint",
    doc="Reinterpret float32 bits as uint32: Cryptomatte ids are MurmurHash3 values stored "
        "bit for bit in float channels.",
    source="Psyop Cryptomatte specification 1.1 (conversion = uint32_to_float32)",
    precision="exact; needs float32 storage (a half copy destroys the id)",
    in_kind=("float",), out_kind="uint", in_components=None, out_components=None,
    params=(),
    decode=_float_bits_decode,
    encode=_float_bits_encode,
))


def _seam_clamp_z_decode(x: AnyArray, _: Mapping[str, Any]) -> AnyArray:
    return _f32(x)


def _seam_clamp_z_encode(x: AnyArray, p: Mapping[str, Any]) -> AnyArray:
    v = np.array(x, dtype=np.float32)
    z = v[..., 2]
    # Unity's CopySign(x, s) returns +|x| for s >= 0, so z = -0 goes up too.
    mag = np.maximum(np.abs(z), np.float32(p["threshold"]))
    v[..., 2] = np.where(z >= 0, mag, -mag)
    return v


_register(OpSpec(
    name="seam_clamp_z",
    doc="HDRP's normal-buffer seam guard. Before the octahedral encode HDRP pushes z away from "
        "0, z = CopySign(max(threshold, |z|), z), without renormalising, so that the sign of z "
        "survives the 12:12 quantisation. HDRP's decode does not undo it: decode is the "
        "identity, encode applies the clamp (place it after octahedral_decode).",
    source="Unity Graphics com.unity.render-pipelines.high-definition/Runtime/Material/"
           "NormalBuffer.hlsl EncodeIntoNormalBuffer (seamThreshold = 1.0 / 1024.0); "
           "core ShaderLibrary/Common.hlsl CopySign",
    precision="decode exact (identity); the encode moves z by at most the threshold "
              "(1/1024: 0.056 degrees)",
    in_kind=("float",), out_kind="float", in_components=3, out_components=3,
    params=(Param("threshold", float, "smallest |z| written", required=False, default=1.0 / 1024.0,
                  lo=0.0, hi=1.0),),
    decode=_seam_clamp_z_decode,
    encode=_seam_clamp_z_encode,
))


def describe_ops() -> list[dict[str, Any]]:
    """The vocabulary as plain data, for ``gbuf profiles ops`` and the docs."""
    return [
        {
            "op": s.name,
            "doc": s.doc,
            "params": {p.name: {"type": p.type.__name__, "doc": p.doc, "required": p.required,
                                "default": p.default, "camera": p.camera_ok} for p in s.params},
            "input": {"kind": list(s.in_kind), "components": s.in_components or "any"},
            "output": {"kind": s.out_kind, "components": s.out_components or "same"},
            "precision": s.precision,
            "source": s.source,
        }
        for s in OPS.values()
    ]
