"""Slow, obviously correct NumPy oracles for the gbuftools kernels, which tests compare against."""

from __future__ import annotations

import math

import numpy as np


def classify_confusion_reference(
    planes: np.ndarray,
    valid: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    box_class: np.ndarray,
    class_ids: np.ndarray,
    gt: np.ndarray | None,
    *,
    overlaps: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Oracle for :func:`gbuftools.kernels.classify_confusion`.

    Returns ``(labels, confusion, overlap)`` with the same meaning, dtypes and
    shapes as the fields of ``ClassifyResult``.  Inputs are assumed valid.
    """
    n_boxes = lo.shape[0]
    n_classes = class_ids.shape[0]
    height, width = valid.shape

    box_masks = []
    for b in range(n_boxes):
        mask = valid.copy()
        for c in range(planes.shape[0]):
            if lo[b, c] == -np.inf and hi[b, c] == np.inf:
                continue  # the box does not bound this channel
            # Elementwise >= and <= are False for NaN, so NaN is inside no bounded interval.
            mask &= (planes[c] >= lo[b, c]) & (planes[c] <= hi[b, c])
        box_masks.append(mask)

    pred = np.zeros((height, width), np.int64)
    claimed = np.zeros((height, width), bool)
    for b in range(n_boxes):
        newly = box_masks[b] & ~claimed
        pred[newly] = box_class[b]
        claimed |= box_masks[b]

    labels = class_ids[pred].astype(np.uint16)

    confusion = None
    if gt is not None:
        kept = gt != -1
        truth = gt[kept].astype(np.int64)
        counts = np.bincount(truth * n_classes + pred[kept], minlength=n_classes * n_classes)
        confusion = counts.reshape(n_classes, n_classes).astype(np.int64)

    overlap = None
    if overlaps:
        class_masks = np.zeros((n_classes, height, width), bool)
        for b in range(n_boxes):
            class_masks[box_class[b]] |= box_masks[b]
        overlap = np.zeros((n_classes, n_classes), np.int64)
        for a in range(1, n_classes):
            for other in range(n_classes):
                if other != a:
                    overlap[a, other] = np.count_nonzero((pred == a) & class_masks[other])

    return labels, confusion, overlap


# ---------------------------------------------------------------------------- Unity oracles
# Scalar transcriptions of Unity's shader formulas, one value at a time, rounding to
# float32 after every operation as a GPU's fp32 ALU does. They are slow on purpose:
# each line maps to a line of the cited HLSL.


def _f32(x: float) -> float:
    return float(np.float32(x))


def unity_pack_normal_oct_quad(n: tuple[float, float, float]) -> tuple[float, float]:
    """core Packing.hlsl PackNormalOctQuadEncode (the optimised form Unity ships)."""
    x, y, z = (_f32(c) for c in n)
    l1 = _f32(_f32(abs(x) + abs(y)) + abs(z))
    r = _f32(1.0 / max(l1, _f32(1e-6)))
    x, y, z = _f32(x * r), _f32(y * r), _f32(z * r)
    t = min(max(-z, 0.0), 1.0)
    return _f32(x + (t if x >= 0 else -t)), _f32(y + (t if y >= 0 else -t))


def unity_unpack_normal_oct_quad(f: tuple[float, float]) -> tuple[float, float, float]:
    """core Packing.hlsl UnpackNormalOctQuadEncode, then normalize."""
    x, y = _f32(f[0]), _f32(f[1])
    z = _f32(_f32(1.0 - abs(x)) - abs(y))
    t = max(-z, 0.0)
    x = _f32(x + (-t if x >= 0 else t))
    y = _f32(y + (-t if y >= 0 else t))
    length = math.sqrt(x * x + y * y + z * z)
    return x / length, y / length, z / length


def unity_pack_float2_to_888(f: tuple[float, float]) -> tuple[int, int, int]:
    """core Packing.hlsl PackFloat2To888UInt: i = uint(f * 4095.5), 8 low bits + 4 high bits."""
    ix, iy = (int(_f32(_f32(c) * _f32(4095.5))) for c in f)
    return ix & 255, iy & 255, (ix >> 8) | ((iy >> 8) << 4)


def unity_unpack_888_to_float2(x: tuple[float, float, float]) -> tuple[float, float]:
    """core Packing.hlsl Unpack888ToFloat2 on texel values x (byte / 255)."""
    b0, b1, b2 = (int(_f32(_f32(c) * _f32(255.5))) for c in x)
    return _f32((b0 | ((b2 & 15) << 8)) / 4095.0), _f32((b1 | ((b2 >> 4) << 8)) / 4095.0)


def _saturate(v: float) -> float:
    return min(max(v, 0.0), 1.0)


def unity_oct_normal_bytes(n: tuple[float, float, float], *, seam: bool) -> tuple[int, int, int]:
    """The three bytes URP's PackGBufferNormal (seam=False, _GBUFFER_NORMALS_OCT) or HDRP's
    EncodeIntoNormalBuffer (seam=True: z = CopySign(max(1/1024, |z|), z) first) write."""
    x, y, z = n
    if seam:
        mag = max(1.0 / 1024.0, abs(z))
        z = mag if z >= 0 else -mag  # CopySign with ignoreNegZero: s >= 0 gives +|x|
    ox, oy = unity_pack_normal_oct_quad((x, y, z))
    return unity_pack_float2_to_888((_saturate(_f32(_f32(ox * 0.5) + 0.5)),
                                     _saturate(_f32(_f32(oy * 0.5) + 0.5))))


def unity_oct_normal_from_bytes(b: tuple[int, int, int]) -> tuple[float, float, float]:
    """URP UnpackGBufferNormal / HDRP DecodeFromNormalBuffer on stored bytes."""
    fx, fy = unity_unpack_888_to_float2(tuple(v / 255.0 for v in b))
    return unity_unpack_normal_oct_quad((_f32(_f32(fx * 2.0) - 1.0), _f32(_f32(fy * 2.0) - 1.0)))


def d3d_unorm8(v: float) -> int:
    """D3D FLOAT -> UNORM8: saturate, scale, round half up."""
    return math.floor(_saturate(v) * 255.0 + 0.5)


def d3d_snorm8(v: float) -> int:
    """D3D FLOAT -> SNORM8: clamp to [-1, 1], scale by 127, round to nearest."""
    return math.floor(min(max(v, -1.0), 1.0) * 127.0 + 0.5)


def srgb8(v: float) -> int:
    """The byte an R8G8B8A8_SRGB target stores for linear v (exact piecewise OETF)."""
    v = _saturate(v)
    s = v * 12.92 if v <= 0.0031308 else 1.055 * v ** (1 / 2.4) - 0.055
    return d3d_unorm8(s)


def unity_fast_linear_to_srgb(c: float) -> float:
    """core Color.hlsl FastLinearToSRGB: saturate(1.055 PositivePow(c, 0.416666667) - 0.055)."""
    p = _f32(max(abs(c), 5.960464478e-8) ** 0.416666667)  # PositivePow clamps to FLT_EPS
    return _saturate(_f32(_f32(1.055 * p) - 0.055))


def unity_fast_srgb_to_linear(c: float) -> float:
    """core Color.hlsl FastSRGBToLinear: c (c (c 0.305306011 + 0.682171111) + 0.012522878)."""
    c = _f32(c)
    return _f32(c * _f32(_f32(c * _f32(_f32(c * 0.305306011) + 0.682171111)) + 0.012522878))


def unity_pack_float_int_8bit(f: float, i: int, maxi: float) -> float:
    """core Packing.hlsl PackFloatInt8bit (precision 256)."""
    t1 = ((256.0 / maxi) - 1.0) / 255.0
    t2 = (256.0 / maxi) / 255.0
    return _f32(t1 * f + t2 * i)


def unity_unpack_float_int_8bit(val: float, maxi: float) -> tuple[float, int]:
    """core Packing.hlsl UnpackFloatInt8bit: i = int(val / t2 + 1/255), f = saturate(...)."""
    t1 = ((256.0 / maxi) - 1.0) / 255.0
    t2 = (256.0 / maxi) / 255.0
    i = int(val / t2 + 1.0 / 255.0)
    return _saturate((val - t2 * i) / t1), i


def hdrp_gbuffer2_alpha_byte(feature_id: int, coat: float, *, layout: str) -> int:
    """HDRP Lit.hlsl EncodeIntoGBuffer, GBuffer2.a as stored: 'high' PackFloatInt8bit(coat,
    id, 8); 'low' PackByte(PackFloatToUInt(coat, 3, 5) | id) (no colored transmission)."""
    if layout == "high":
        return d3d_unorm8(unity_pack_float_int_8bit(coat, feature_id, 8))
    return ((int(coat * 31 + 0.5)) << 3) | feature_id


def unity_linear_eye_depth(d: float, near: float, far: float, *, reversed_z: bool) -> float:
    """LinearEyeDepth(d) = 1 / (_ZBufferParams.z d + _ZBufferParams.w) with Unity's
    _ZBufferParams: reversed x = -1 + f/n, y = 1; conventional x = 1 - f/n, y = f/n; z = x/f, w = y/f."""
    if reversed_z:
        x, y = -1.0 + far / near, 1.0
    else:
        x, y = 1.0 - far / near, far / near
    return 1.0 / ((x / far) * d + y / far)


def builtin_diffuse_and_specular_from_metallic(albedo: tuple[float, float, float], m: float
                                                ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """UnityStandardUtils.cginc DiffuseAndSpecularFromMetallic in a Linear project."""
    one_minus_reflectivity = 0.96 - m * 0.96
    diffuse = tuple(a * one_minus_reflectivity for a in albedo)
    spec = tuple(0.04 + (a - 0.04) * m for a in albedo)
    return diffuse, spec


def urp_reflectivity_byte(m: float) -> int:
    """URP BRDF.hlsl: reflectivity = 1 - (0.96 - m 0.96), stored in UNorm8 GBuffer1.r."""
    one_minus = _f32(_f32(0.96) - _f32(m * _f32(0.96)))
    return d3d_unorm8(_f32(1.0 - one_minus))


def seam_clamp_z_reference(n: tuple[float, float, float], threshold: float = 1.0 / 1024.0
                           ) -> tuple[float, float, float]:
    """Oracle of op seam_clamp_z's encode: HDRP's z = CopySign(max(threshold, |z|), z)."""
    x, y, z = n
    mag = max(threshold, abs(z))
    return x, y, (mag if z >= 0 else -mag)


def unity_oct_normal_bytes_np(n: np.ndarray, *, seam: bool) -> np.ndarray:
    """Vectorised :func:`unity_oct_normal_bytes` (same float32 operations), (..., 3) uint8."""
    n = np.asarray(n, dtype=np.float32).copy()
    if seam:
        mag = np.maximum(np.float32(1.0 / 1024.0), np.abs(n[..., 2]))
        n[..., 2] = np.where(n[..., 2] >= 0, mag, -mag)
    l1 = (np.abs(n[..., 0]) + np.abs(n[..., 1])) + np.abs(n[..., 2])
    n = n * (np.float32(1.0) / np.maximum(l1, np.float32(1e-6)))[..., None]
    t = np.clip(-n[..., 2], 0, 1)
    o = np.stack([n[..., 0] + np.where(n[..., 0] >= 0, t, -t),
                  n[..., 1] + np.where(n[..., 1] >= 0, t, -t)], axis=-1)
    f = np.clip(o * np.float32(0.5) + np.float32(0.5), 0, 1)
    i = (f * np.float32(4095.5)).astype(np.uint32)
    lo, hi = i & 255, i >> 8
    return np.stack([lo[..., 0], lo[..., 1], hi[..., 0] | (hi[..., 1] << 4)], axis=-1).astype(np.uint8)


def unity_oct_normal_from_bytes_np(b: np.ndarray) -> np.ndarray:
    """Vectorised :func:`unity_oct_normal_from_bytes`: unit normals (..., 3) float64."""
    x = np.asarray(b, dtype=np.float32) / np.float32(255.0)
    i = (x * np.float32(255.5)).astype(np.uint32)
    f = np.stack([i[..., 0] | ((i[..., 2] & 15) << 8), i[..., 1] | ((i[..., 2] >> 4) << 8)],
                 axis=-1).astype(np.float32) / np.float32(4095.0)
    o = f * np.float32(2.0) - np.float32(1.0)
    z = np.float32(1.0) - np.abs(o[..., 0]) - np.abs(o[..., 1])
    t = np.maximum(-z, 0)
    v = np.stack([o[..., 0] + np.where(o[..., 0] >= 0, -t, t),
                  o[..., 1] + np.where(o[..., 1] >= 0, -t, t), z], axis=-1).astype(np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def classify_confusion_lut_reference(codes, values, lo, hi, box_class, class_ids, gt, valid):
    """Oracle for :func:`gbuftools.kernels.classify_confusion_lut`: decode every code through
    its channel's value table, then classify the floats with the compare oracle."""
    planes = np.stack([np.asarray(values[c], np.float32)[codes[c]] for c in range(codes.shape[0])]) \
        if codes.shape[0] else np.zeros((0, *valid.shape), np.float32)
    labels, confusion, _ = classify_confusion_reference(planes, valid, lo, hi, box_class, class_ids, gt)
    return labels, confusion


def octahedral_decode_reference(p: np.ndarray) -> np.ndarray:
    """Oracle for :func:`gbuftools.kernels.octahedral_decode`: the fold and normalise in numpy."""
    p = np.asarray(p, dtype=np.float32)
    px, py = p[..., 0], p[..., 1]
    z = np.float32(1.0) - np.abs(px) - np.abs(py)
    t = np.maximum(-z, np.float32(0.0))
    v = np.stack([px + np.where(px >= 0, -t, t), py + np.where(py >= 0, -t, t), z], axis=-1)
    length = np.sqrt((v.astype(np.float64) ** 2).sum(-1, keepdims=True))
    return np.where(length > 0, v / np.where(length > 0, length, 1), 0).astype(np.float32)


def normalize3_reference(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Oracle for :func:`gbuftools.kernels.normalize3`: each vector over its float32 length
    (x*x + y*y + z*z summed in that order); zero stays zero, a NaN component makes it NaN."""
    v = np.asarray(v, dtype=np.float32)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    length = np.sqrt(x * x + y * y + z * z)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(length[..., None] > 0, v / length[..., None], 0).astype(np.float32)
    out[np.isnan(length)] = np.nan
    return out, length


def gather_normalize3_reference(tables: list[np.ndarray], codes: list[np.ndarray], sample_step: int
                                ) -> tuple[np.ndarray, bool, np.ndarray, np.ndarray]:
    """Oracle for :func:`gbuftools.kernels.gather_normalize3`: each component indexed out of its
    table and stacked, normalize3_reference of that, and every sample_step-th vector and length."""
    v = np.stack([np.asarray(t, np.float32)[c] for t, c in zip(tables, codes, strict=True)], axis=-1)
    with np.errstate(over="ignore", invalid="ignore"):  # tables may hold inf, huge values and NaN
        out, length = normalize3_reference(v)
    rows = v.reshape(-1, 3)[::sample_step] if sample_step else np.zeros((0, 3), np.float32)
    lengths = length.reshape(-1)[::sample_step] if sample_step else np.zeros(0, np.float32)
    return out, bool(np.isnan(v).any()), np.ascontiguousarray(rows.T), lengths


def vector_stats_reference(x: np.ndarray, valid: np.ndarray) -> tuple[int, float, float, int]:
    """Oracle for :func:`gbuftools.kernels.vector_stats`, on the valid pixels copied out."""
    sel = np.asarray(x, np.float32)[valid]
    nan = np.isnan(sel).any(-1)
    numbers = sel[~np.isnan(sel)]
    squares = np.zeros(sel.shape[0], np.float32)
    for c in range(sel.shape[1]):
        squares = squares + np.where(np.isnan(sel[:, c]), np.float32(0), sel[:, c] * sel[:, c])
    lo, hi = (float(numbers.min()), float(numbers.max())) if numbers.size else (np.inf, -np.inf)
    return int(nan.sum()), lo, hi, int((~nan & (squares < np.float32(0.25))).sum())


def unorm_codes_reference(x: np.ndarray, bits: int) -> tuple[np.ndarray, int]:
    """Oracle for :func:`gbuftools.kernels.unorm_codes`: floor(x * scale + 0.5) in float32,
    clipped, and the count of values outside [-1e-3, 1 + 1e-3] (NaN included)."""
    x = np.asarray(x, np.float32)
    scale = np.float32(2**bits - 1)
    with np.errstate(invalid="ignore"):
        v = np.floor(x * scale + np.float32(0.5))
        v = np.clip(v, np.float32(0), scale)
        codes = np.where(np.isnan(v), 0, v).astype(np.uint32)
    inside = (x >= np.float32(-1e-3)) & (x <= np.float32(1.0 + 1e-3))
    return codes, int((~inside).sum())


def reversed_z_reference(d: np.ndarray, near: float) -> tuple[np.ndarray, int]:
    """Oracle for :func:`gbuftools.kernels.reversed_z_depth`: near / d in float32, inf at d == 0."""
    d = np.asarray(d, np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        out = np.where(d > 0, np.float32(near) / np.where(d > 0, d, 1), np.float32(np.inf)).astype(np.float32)
    bad = ~np.isfinite(d) | (d < 0)
    return out, int(bad.sum())


def masked_stats_reference(x: np.ndarray, valid: np.ndarray) -> tuple[int, float, float]:
    """Oracle for :func:`gbuftools.kernels.masked_stats`."""
    sel = np.asarray(x, np.float32)[valid]
    nums = sel[~np.isnan(sel)]
    return int(np.isnan(sel).sum()), float(nums.min()) if nums.size else np.inf, \
        float(nums.max()) if nums.size else -np.inf


def keep_finite_stats_reference(x: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Oracle for :func:`gbuftools.kernels.interval_keep` keeping finite values: the new mask, then min and max."""
    x = np.asarray(x, np.float32)
    kept = valid & np.isfinite(x)
    sel = x[kept]
    return kept, float(sel.min()) if sel.size else np.inf, float(sel.max()) if sel.size else -np.inf


def interval_keep_reference(x: np.ndarray, valid: np.ndarray, keep: tuple[float, float],
                            ok: tuple[float, float]) -> tuple[np.ndarray, int, float, float]:
    """Oracle for :func:`gbuftools.kernels.interval_keep`: the new mask, the count outside
    ``ok``, then min and max over the new mask."""
    x = np.asarray(x, np.float32)
    k0, k1, o0, o1 = (np.float32(v) for v in (*keep, *ok))
    with np.errstate(invalid="ignore"):
        kept = valid & (x > k0) & (x < k1)
        outside = int((~((x >= o0) & (x <= o1))).sum())
    sel = x[kept]
    return kept, outside, float(sel.min()) if sel.size else np.inf, float(sel.max()) if sel.size else -np.inf


def boundary_counts_reference(pred: np.ndarray, class_ids: np.ndarray, truth: np.ndarray, tolerance: int,
                              ignore: tuple[int, ...] = ()) -> np.ndarray:
    """Oracle for :func:`gbuftools.kernels.boundary_counts`: (K, 4) int64 of matched predicted,
    predicted, matched true and true boundary pixels per class index, by brute-force distances."""
    n_classes = class_ids.shape[0]
    index = {int(c): k for k, c in enumerate(class_ids)}
    p = np.vectorize(lambda v: index[int(v)], otypes=[np.int64])(pred) if pred.size else pred.astype(np.int64)
    t = truth.astype(np.int64).copy()
    t[np.isin(t, ignore)] = -1
    kept = t != -1
    height, width = t.shape

    def edges(labels: np.ndarray, k: int) -> np.ndarray:
        mask = (labels == k) & kept
        edge = np.zeros_like(mask)
        for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            for y in range(height):
                for x in range(width):
                    yy, xx = y + dy, x + dx
                    if mask[y, x] and 0 <= yy < height and 0 <= xx < width and kept[yy, xx] \
                            and labels[yy, xx] != k:
                        edge[y, x] = True
        return edge

    def matched(a: np.ndarray, b: np.ndarray) -> int:
        pa, pb = np.argwhere(a), np.argwhere(b)
        if len(pa) == 0 or len(pb) == 0:
            return 0
        d2 = ((pa[:, None, :] - pb[None, :, :]) ** 2).sum(axis=2)
        return int((d2.min(axis=1) <= tolerance * tolerance).sum())

    out = np.zeros((n_classes, 4), np.int64)
    for k in range(n_classes):
        pe, te = edges(p, k), edges(t, k)
        out[k] = (matched(pe, te), pe.sum(), matched(te, pe), te.sum())
    return out


def blend_reference(base: np.ndarray | None, labels: np.ndarray, classes: list[tuple[int, tuple[int, int, int]]],
                    alpha: float) -> np.ndarray:
    """Oracle for :func:`gbuftools.overlay.blend`: each pixel's sRGB-encoded base colour (the IEC
    61966-2-1 formula in float64, then float32), blended with its class colour in float32 and
    rounded to a byte, pixel by pixel through numpy."""
    h, w = labels.shape
    linear = np.full((h, w, 3), 0.5, np.float32) if base is None else base.astype(np.float32)
    v = np.clip(np.where(np.isnan(linear), np.float32(0), linear), 0, 1).astype(np.float64)
    shown = np.where(v <= 0.0031308, v * 12.92, 1.055 * np.maximum(v, 0.0031308) ** (1 / 2.4) - 0.055)
    shown = shown.astype(np.float32)
    out = shown.copy()
    for class_id, color in classes:
        hit = labels == class_id
        paint = np.array(color, np.float32) / np.float32(255)
        out[hit] = np.float32(1 - alpha) * shown[hit] + np.float32(alpha) * paint
    return np.floor(np.clip(out, 0, 1) * np.float32(255) + np.float32(0.5)).astype(np.uint8)
