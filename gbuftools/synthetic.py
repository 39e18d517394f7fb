"""Synthetic G-buffer scenes: a deterministic numpy ray caster writing canonical channels directly.

No engine runs in this project's test environment, so sample captures are rendered
here. The scene is built to exercise the same difficulties as a real Unreal capture:
several objects including two plants made of many thin leaves, world-space procedural
material noise (so values are textured, not constant, and stick to surfaces when the
camera moves), and supersampled silhouettes whose material channels are blended the
way a resolved/antialiased capture blends them.

World axes follow Unreal: left-handed, +X forward, +Y right, +Z up, units cm.
Objects (object_id, stencil, per_object): ground (1, 0, 1), metal sphere (2, 3, 1),
crate (3, 4, 3), rock (4, 5, 1), plant 1 (5, 1, 0), plant 2 (6, 2, 0). per_object bit 0
is "casts contact shadows"; the second plant's leaves use TwoSidedFoliage (6).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from gbuftools.channels import CHANNELS

__all__ = ["STENCIL_CLASSES", "SyntheticFrame", "render_scene"]

STENCIL_CLASSES: Mapping[int, str] = MappingProxyType(
    {0: "none", 1: "plant", 2: "plant", 3: "metal_sphere", 4: "crate", 5: "rock"}
)

NEAR_CM = 10.0
FOV_DEG = 75.0
# Ground beyond this distance is treated as sky: past it the plane is within a
# fraction of a pixel of the horizon and only contributes aliasing.
_FAR_CM = 20000.0

_SM_UNLIT = 0
_SM_DEFAULT_LIT = 1
_SM_TWO_SIDED_FOLIAGE = 6

_SUN_DIR = np.array([-0.45, 0.55, 0.70])
_SUN_DIR = _SUN_DIR / np.linalg.norm(_SUN_DIR)
_SUN_RADIANCE = np.array([3.2, 3.0, 2.7])
_SKY_ZENITH = np.array([0.22, 0.42, 0.95])
_SKY_HORIZON = np.array([0.75, 0.85, 1.00])


@dataclass(frozen=True, slots=True)
class SyntheticFrame:
    """One rendered synthetic frame: canonical channels plus the shaded image."""

    channels: dict[str, np.ndarray]
    final_image: np.ndarray
    camera: dict[str, float]


# ----------------------------------------------------------------------------- noise

_M32 = np.uint32


def _lattice(h: np.ndarray) -> np.ndarray:
    """Finalise 32-bit lattice hashes into three raw 10-bit values each: (3, N) float32 0..1023."""
    h ^= h >> _M32(15)
    h *= _M32(0x2C1B3C6D)
    h ^= h >> _M32(12)
    h *= _M32(0x297A2D39)
    h ^= h >> _M32(15)
    out = np.empty((3, h.size), np.float32)
    np.bitwise_and(h, _M32(1023), out=out[0], casting="unsafe")
    h >>= _M32(10)
    np.bitwise_and(h, _M32(1023), out=out[1], casting="unsafe")
    h >>= _M32(10)
    np.bitwise_and(h, _M32(1023), out=out[2], casting="unsafe")
    return out


def _lerp_into(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``a + (b - a) * w``, reusing ``b``'s storage."""
    b -= a
    b *= w
    b += a
    return b


def _value_noise_raw(q: np.ndarray, seed: int) -> np.ndarray:
    """Trilinear value noise with smoothstep fade at float32 points ``q`` (3, N).

    Returns (3, N) in the raw lattice range 0..1023; the affine map to [-1, 1] is
    applied once by the caller, since interpolation commutes with it.
    """
    fl = np.floor(q)
    f = q - fl
    f = f * f * (np.float32(3.0) - np.float32(2.0) * f)
    il = fl.astype(np.int32).view(np.uint32)
    # Large odd multipliers decorrelate the axes before the hash is finalised.
    sd = _M32(seed & 0xFFFFFFFF)
    mx = ((il[0] * _M32(0x9E3779B1)) ^ sd, ((il[0] + _M32(1)) * _M32(0x9E3779B1)) ^ sd)
    my = (il[1] * _M32(0x85EBCA77), (il[1] + _M32(1)) * _M32(0x85EBCA77))
    mz = (il[2] * _M32(0xC2B2AE3D), (il[2] + _M32(1)) * _M32(0xC2B2AE3D))
    fx, fy, fz = f[0], f[1], f[2]
    yz = []
    for dz in (0, 1):
        myz = (my[0] ^ mz[dz], my[1] ^ mz[dz])
        for dy in (0, 1):
            c0 = _lattice(mx[0] ^ myz[dy])
            c1 = _lattice(mx[1] ^ myz[dy])
            yz.append(_lerp_into(c0, c1, fx))
    z0 = _lerp_into(yz[0], yz[1], fy)
    z1 = _lerp_into(yz[2], yz[3], fy)
    return _lerp_into(z0, z1, fz)


def _fbm(p: np.ndarray, scale: float, seed: int, octaves: int = 4) -> np.ndarray:
    """Fractal value noise of world points ``p`` (3, N) with base feature size ``scale`` cm.

    Returns three independent fields, (3, N) float32, with roughly zero mean, a
    standard deviation near 1/4 and values within ``±1``.
    """
    total = np.zeros((3, p.shape[1]), np.float32)
    amp, norm = 1.0, 0.0
    q = (p / scale).astype(np.float32)
    for octave in range(octaves):
        # A per-octave offset keeps the lattices of successive octaves from lining up.
        raw = _value_noise_raw(q + np.float32(17.31 * (octave + 1)), seed + 7919 * octave)
        raw *= np.float32(amp)
        total += raw
        norm += amp
        amp *= 0.5
        if octave + 1 < octaves:
            q *= np.float32(2.03)
    gain = 2.0 / 1023.0 / (norm * 0.9)
    total *= np.float32(gain)
    total -= np.float32(1.0 / 0.9)
    return total


# ------------------------------------------------------------------------- camera


@dataclass(frozen=True, slots=True)
class _Camera:
    origin: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    tan_h: float
    tan_v: float
    yaw_deg: float
    pitch_deg: float


def _make_camera(frame_index: int, width: int, height: int) -> _Camera:
    phase = 2.0 * math.pi * frame_index
    yaw = math.radians(12.0) * math.sin(phase / 48.0)
    dist = 310.0 + 20.0 * math.sin(phase / 31.0)
    cam_h = 150.0 + 10.0 * math.sin(phase / 23.0)
    target = np.array([10.0, 0.0, 40.0])
    origin = target + np.array([-dist * math.cos(yaw), -dist * math.sin(yaw), 0.0])
    origin[2] = cam_h
    forward = target - origin
    forward /= np.linalg.norm(forward)
    right = np.cross(np.array([0.0, 0.0, 1.0]), forward)
    right /= np.linalg.norm(right)
    up = np.cross(forward, right)
    tan_h = math.tan(math.radians(FOV_DEG) / 2.0)
    return _Camera(
        origin=origin, forward=forward, right=right, up=up,
        tan_h=tan_h, tan_v=tan_h * height / width,
        yaw_deg=math.degrees(math.atan2(forward[1], forward[0])),
        pitch_deg=math.degrees(math.asin(forward[2])),
    )


# ---------------------------------------------------------------------- hit buffer


class _Hits:
    """Nearest-hit record over the supersample grid.

    Directions are not normalised: their forward component is 1, so the ray
    parameter ``t`` is directly the planar view depth.
    """

    def __init__(self, cam: _Camera, hs: int, ws: int) -> None:
        self.cam = cam
        self.hs, self.ws = hs, ws
        sx = ((np.arange(ws) + 0.5) / ws * 2.0 - 1.0) * cam.tan_h
        sy = (1.0 - (np.arange(hs) + 0.5) / hs * 2.0) * cam.tan_v
        self.d = [
            cam.forward[k] + sx[None, :] * cam.right[k] + sy[:, None] * cam.up[k]
            for k in range(3)
        ]
        self.t = np.full((hs, ws), np.inf)
        self.prim = np.full((hs, ws), -1, np.int32)
        self.n = [np.zeros((hs, ws), np.float32) for _ in range(3)]
        self.uv = [np.zeros((hs, ws), np.float32) for _ in range(2)]

    def rect(self, centre: np.ndarray, radius: float) -> tuple[slice, slice] | None:
        """Conservative sample-grid rectangle covering a bounding sphere, or None if unseen."""
        cam = self.cam
        rel = centre - cam.origin
        z = float(rel @ cam.forward)
        if z + radius < NEAR_CM:
            return None
        if z - radius <= NEAR_CM:
            return (slice(0, self.hs), slice(0, self.ws))
        x = float(rel @ cam.right)
        y = float(rel @ cam.up)
        # x/z over the box enclosing the sphere is extremal at the box corners.
        xs = [(x + a) / (z + b) for a in (-radius, radius) for b in (-radius, radius)]
        ys = [(y + a) / (z + b) for a in (-radius, radius) for b in (-radius, radius)]
        c0 = (min(xs) / cam.tan_h + 1.0) / 2.0 * self.ws - 0.5
        c1 = (max(xs) / cam.tan_h + 1.0) / 2.0 * self.ws - 0.5
        r0 = (1.0 - max(ys) / cam.tan_v) / 2.0 * self.hs - 0.5
        r1 = (1.0 - min(ys) / cam.tan_v) / 2.0 * self.hs - 0.5
        c0, c1 = max(math.floor(c0) - 1, 0), min(math.ceil(c1) + 2, self.ws)
        r0, r1 = max(math.floor(r0) - 1, 0), min(math.ceil(r1) + 2, self.hs)
        if c0 >= c1 or r0 >= r1:
            return None
        return (slice(r0, r1), slice(c0, c1))

    def rays(self, rs: tuple[slice, slice]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.d[0][rs], self.d[1][rs], self.d[2][rs]

    def commit(self, rs: tuple[slice, slice], t: np.ndarray, prim: int,
               n: tuple, uv: tuple | None = None) -> None:
        """Keep ``t`` where it is nearer than the current hit and beyond the near plane."""
        closer = (t < self.t[rs]) & (t > NEAR_CM)
        if not closer.any():
            return
        self.t[rs][closer] = t[closer]
        self.prim[rs][closer] = prim
        for k in range(3):
            comp = n[k]
            self.n[k][rs][closer] = comp[closer] if np.ndim(comp) else comp
        for k in range(2):
            if uv is None:
                self.uv[k][rs][closer] = 0.0
            else:
                self.uv[k][rs][closer] = uv[k][closer]


# ------------------------------------------------------------------------ primitives


def _hit_plane_z(h: _Hits, prim: int) -> None:
    rs = (slice(0, h.hs), slice(0, h.ws))
    dz = h.d[2]
    oz = h.cam.origin[2]
    with np.errstate(divide="ignore"):
        t = np.where(dz < 0.0, -oz / np.where(dz < 0.0, dz, -1.0), np.inf)
    t[t > _FAR_CM] = np.inf
    h.commit(rs, t, prim, (0.0, 0.0, 1.0))


def _hit_ellipsoid(h: _Hits, prim: int, centre: np.ndarray, radii: np.ndarray,
                   yaw: float = 0.0) -> None:
    rs = h.rect(centre, float(radii.max()))
    if rs is None:
        return
    dx, dy, dz = h.rays(rs)
    c, s = math.cos(yaw), math.sin(yaw)
    o = h.cam.origin - centre
    # Into the ellipsoid's local frame, scaled to a unit sphere.
    ox = (c * o[0] + s * o[1]) / radii[0]
    oy = (-s * o[0] + c * o[1]) / radii[1]
    oz = o[2] / radii[2]
    lx, ly, lz = (c * dx + s * dy) / radii[0], (-s * dx + c * dy) / radii[1], dz / radii[2]
    a = lx * lx + ly * ly + lz * lz
    b = ox * lx + oy * ly + oz * lz
    cc = ox * ox + oy * oy + oz * oz - 1.0
    disc = b * b - a * cc
    hit = disc >= 0.0
    t = np.where(hit, (-b - np.sqrt(np.where(hit, disc, 0.0))) / a, np.inf)
    tt = np.where(hit, t, 0.0)
    px, py, pz = ox + tt * lx, oy + tt * ly, oz + tt * lz
    # Gradient of the implicit surface, back to world axes.
    gx, gy, gz = px / radii[0], py / radii[1], pz / radii[2]
    wx, wy = c * gx - s * gy, s * gx + c * gy
    inv = 1.0 / np.maximum(np.sqrt(wx * wx + wy * wy + gz * gz), 1e-12)
    h.commit(rs, t, prim, (wx * inv, wy * inv, gz * inv))


def _hit_box(h: _Hits, prim: int, centre: np.ndarray, half: np.ndarray, yaw: float) -> None:
    rs = h.rect(centre, float(np.linalg.norm(half)))
    if rs is None:
        return
    dx, dy, dz = h.rays(rs)
    c, s = math.cos(yaw), math.sin(yaw)
    o = h.cam.origin - centre
    lo = (c * o[0] + s * o[1], -s * o[0] + c * o[1], o[2])
    ld = (c * dx + s * dy, -s * dx + c * dy, dz)
    tn = np.full(dx.shape, -np.inf)
    tf = np.full(dx.shape, np.inf)
    axis = np.zeros(dx.shape, np.int8)
    sign = np.zeros(dx.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            inv = 1.0 / ld[k]
            t0 = (-half[k] - lo[k]) * inv
            t1 = (half[k] - lo[k]) * inv
            near = np.minimum(t0, t1)
            far = np.maximum(t0, t1)
            better = near > tn
            axis[better] = k
            sign[better] = -np.sign(ld[k][better])
            tn = np.maximum(tn, near)
            tf = np.minimum(tf, far)
    hit = (tn <= tf) & (tn > 0.0)
    t = np.where(hit, tn, np.inf)
    lnx = np.where(axis == 0, sign, 0.0)
    lny = np.where(axis == 1, sign, 0.0)
    lnz = np.where(axis == 2, sign, 0.0)
    # Local face coordinates for the material: position on the face in units of half size.
    lp = [lo[k] + np.where(hit, t, 0.0) * ld[k] for k in range(3)]
    u = np.where(axis == 0, lp[1] / half[1], lp[0] / half[0])
    v = np.where(axis == 2, lp[1] / half[1], lp[2] / half[2])
    h.commit(rs, t, prim, (c * lnx - s * lny, s * lnx + c * lny, lnz), (u, v))


def _hit_cylinder(h: _Hits, prim: int, base: np.ndarray, axis: np.ndarray,
                  length: float, radius: float) -> None:
    rs = h.rect(base + axis * length / 2.0, length / 2.0 + radius)
    if rs is None:
        return
    dx, dy, dz = h.rays(rs)
    o = h.cam.origin - base
    da = dx * axis[0] + dy * axis[1] + dz * axis[2]
    oa = float(o @ axis)
    # Only the parts perpendicular to the axis matter for the infinite-cylinder test.
    px, py, pz = dx - da * axis[0], dy - da * axis[1], dz - da * axis[2]
    qo = o - oa * axis
    a = px * px + py * py + pz * pz
    b = px * qo[0] + py * qo[1] + pz * qo[2]
    cc = float(qo @ qo) - radius * radius
    disc = b * b - a * cc
    hit = (disc >= 0.0) & (a > 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.where(hit, disc, 0.0))) / np.where(hit, a, 1.0)
    s_ax = oa + t * da
    hit &= (s_ax >= 0.0) & (s_ax <= length)
    t = np.where(hit, t, np.inf)
    tt = np.where(hit, t, 0.0)
    nx = qo[0] + tt * px
    ny = qo[1] + tt * py
    nz = qo[2] + tt * pz
    inv = 1.0 / np.maximum(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
    h.commit(rs, t, prim, (nx * inv, ny * inv, nz * inv),
             (np.clip(s_ax / length, 0.0, 1.0), np.zeros_like(t)))


def _hit_leaf(h: _Hits, prim: int, base: np.ndarray, along: np.ndarray,
              normal: np.ndarray, length: float, width: float) -> None:
    rs = h.rect(base + along * length / 2.0, length / 2.0 + 0.5)
    if rs is None:
        return
    dx, dy, dz = h.rays(rs)
    o = h.cam.origin - base
    dn = dx * normal[0] + dy * normal[1] + dz * normal[2]
    on = float(o @ normal)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -on / dn
    side = np.cross(normal, along)
    t = np.where(np.isfinite(t) & (t > 0.0), t, np.inf)
    tt = np.where(np.isfinite(t), t, 0.0)
    rx, ry, rz = o[0] + tt * dx, o[1] + tt * dy, o[2] + tt * dz
    lu = (rx * along[0] + ry * along[1] + rz * along[2]) / length
    lw = (rx * side[0] + ry * side[1] + rz * side[2]) / width
    # Almond outline: widest just below the middle, pointed tip, narrow petiole end.
    prof = np.sin(np.pi * np.clip(lu, 0.0, 1.0) ** 0.8) ** 0.9
    inside = (lu >= 0.0) & (lu <= 1.0) & (np.abs(lw) <= prof)
    t = np.where(inside, t, np.inf)
    # Two-sided: the G-buffer normal of a thin leaf faces the viewer.
    face = normal if on > 0.0 else -normal
    h.commit(rs, t, prim, (face[0], face[1], face[2]), (lu, lw))


# ---------------------------------------------------------------------------- scene


@dataclass(frozen=True, slots=True)
class _Object:
    name: str
    stencil: int
    object_id: int
    per_object: int
    footprint: tuple[float, float, float]  # x, y, radius on the ground, for contact AO


@dataclass(slots=True)
class _Scene:
    objects: list[_Object]
    prim_object: list[int]
    prim_kind: list[str]
    prim_data: list[dict]
    builders: list[Callable[[_Hits, int], None]]
    foliage_overlap: bool = False


def _place(rng: np.random.Generator, placed: list[tuple[float, float, float]],
           xr: tuple[float, float], yr: tuple[float, float], radius: float) -> tuple[float, float]:
    for _ in range(200):
        x, y = rng.uniform(*xr), rng.uniform(*yr)
        if all(math.hypot(x - px, y - py) > radius + pr + 15.0 for px, py, pr in placed):
            placed.append((x, y, radius))
            return x, y
    x, y = rng.uniform(*xr), rng.uniform(*yr)
    placed.append((x, y, radius))
    return x, y


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _build_scene(seed: int, foliage_overlap: bool = False) -> _Scene:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x6B7566]))
    sc = _Scene(objects=[], prim_object=[], prim_kind=[], prim_data=[], builders=[],
                foliage_overlap=foliage_overlap)

    def add_object(name: str, stencil: int, per_object: int,
                   footprint: tuple[float, float, float]) -> int:
        sc.objects.append(_Object(name, stencil, len(sc.objects) + 1, per_object, footprint))
        return len(sc.objects) - 1

    def add_prim(obj: int, kind: str, builder: Callable[[_Hits, int], None], **data) -> None:
        sc.prim_object.append(obj)
        sc.prim_kind.append(kind)
        sc.prim_data.append(data)
        sc.builders.append(builder)

    placed: list[tuple[float, float, float]] = []

    ground = add_object("ground", 0, 1, (0.0, 0.0, 0.0))
    add_prim(ground, "ground", lambda h, p: _hit_plane_z(h, p))

    r_sph = rng.uniform(38.0, 48.0)
    sx, sy = _place(rng, placed, (0.0, 80.0), (-40.0, 40.0), r_sph)
    sph = add_object("metal_sphere", 3, 1, (sx, sy, r_sph * 0.35))
    c_sph = np.array([sx, sy, r_sph])
    add_prim(sph, "sphere", lambda h, p, c=c_sph, r=r_sph:
             _hit_ellipsoid(h, p, c, np.array([r, r, r])))

    half = np.array([rng.uniform(28, 38), rng.uniform(28, 38), rng.uniform(25, 35)])
    bx, by = _place(rng, placed, (40.0, 140.0), (-170.0, -80.0), float(half[:2].max()) * 1.2)
    byaw = rng.uniform(0.2, 1.2)
    crate = add_object("crate", 4, 3, (bx, by, float(half[:2].min())))
    c_box = np.array([bx, by, half[2]])
    add_prim(crate, "box", lambda h, p, c=c_box, hf=half, yw=byaw: _hit_box(h, p, c, hf, yw),
             centre=c_box, half=half, yaw=byaw)

    rx, ry = _place(rng, placed, (50.0, 110.0), (185.0, 225.0), 55.0)
    rock = add_object("rock", 5, 1, (rx, ry, 40.0))
    for k in range(3):
        radii = np.array([rng.uniform(28, 45), rng.uniform(22, 35), rng.uniform(16, 28)])
        off = np.array([rng.uniform(-22, 22), rng.uniform(-18, 18), 0.0]) * (k > 0)
        c_rock = np.array([rx + off[0], ry + off[1], radii[2] * rng.uniform(0.35, 0.6)])
        yaw = rng.uniform(0.0, math.pi)
        add_prim(rock, "rock",
                 lambda h, p, c=c_rock, r=radii, yw=yaw: _hit_ellipsoid(h, p, c, r, yw))

    plant_slots = [((-100.0, -40.0), (-140.0, -70.0)), ((-90.0, -30.0), (45.0, 100.0))]
    for pi, (xr, yr) in enumerate(plant_slots):
        px, py = _place(rng, placed, xr, yr, 45.0)
        plant = add_object(f"plant_{pi + 1}", pi + 1, 0, (px, py, 6.0))
        _add_plant(rng, plant, np.array([px, py, 0.0]), foliage=(pi == 1), add_prim=add_prim,
                   overlap=foliage_overlap)
    return sc


def _add_plant(rng: np.random.Generator, obj: int, root: np.ndarray, foliage: bool,
               add_prim: Callable[..., None], overlap: bool = False) -> None:
    """One plant: a main stem, angled branch stems, and dozens of almond-shaped leaves."""
    height = rng.uniform(85.0, 110.0)
    z_axis = np.array([0.0, 0.0, 1.0])
    add_prim(obj, "stem", lambda h, p, b=root, ln=height: _hit_cylinder(h, p, b, z_axis, ln, 1.1),
             plant_root=root, plant_height=height)
    tips: list[tuple[np.ndarray, np.ndarray, float]] = []
    n_branch = 7
    az0 = rng.uniform(0.0, 2.0 * math.pi)
    for k in range(n_branch):
        z = height * (0.3 + 0.6 * k / (n_branch - 1) + rng.uniform(-0.04, 0.04))
        az = az0 + k * 2.4 + rng.uniform(-0.3, 0.3)
        elev = rng.uniform(0.35, 0.9)
        direction = np.array([math.cos(az) * math.cos(elev), math.sin(az) * math.cos(elev),
                              math.sin(elev)])
        length = rng.uniform(26.0, 42.0) * (1.15 - 0.4 * k / n_branch)
        start = root + z_axis * z
        add_prim(obj, "stem", lambda h, p, b=start, a=direction, ln=length:
                 _hit_cylinder(h, p, b, a, ln, 0.6), plant_root=root, plant_height=height)
        for j in range(6):
            f = 0.3 + 0.7 * j / 5
            tips.append((start + direction * length * f, direction, float(f)))
    top = root + z_axis * height
    for j in range(6):
        tips.append((top, _unit(np.array([math.cos(j * 1.05), math.sin(j * 1.05), 1.2])), 1.0))
    for j, (at, branch_dir, f) in enumerate(tips):
        side = 1.0 if j % 2 else -1.0
        perp = _unit(np.cross(branch_dir, z_axis) + 1e-6)
        along = _unit(branch_dir * 0.6 + perp * side * rng.uniform(0.5, 1.1)
                      + z_axis * rng.uniform(-0.1, 0.6) + rng.normal(0.0, 0.25, 3))
        # Leaves mostly face the sky; roll them randomly about their own axis.
        up_hint = _unit(z_axis + rng.normal(0.0, 0.55, 3))
        normal = up_hint - along * float(up_hint @ along)
        if np.linalg.norm(normal) < 1e-3:
            normal = np.cross(along, perp)
        normal = _unit(normal)
        length = rng.uniform(15.0, 24.0) * (0.75 + 0.35 * f)
        width = length * rng.uniform(0.24, 0.34)
        spec = rng.normal(0.35, 0.012)
        # A few leaves far from the mean give the specular distribution real outlier tails.
        if rng.random() < 0.06:
            spec += rng.choice([-1.0, 1.0]) * rng.uniform(0.06, 0.12)
        # Drawn in the order the default scene always drew them, so it stays bit-identical.
        tint = rng.uniform(0.75, 1.2, 3) * np.array([1.0, 1.0, 0.9])
        rough = rng.uniform(0.57, 0.68)
        if overlap:
            # Two leaf populations, as real foliage mixes glossy young leaves with dull old
            # ones: one as rough as the crate but with the leaves' low specular, the other
            # with the masonry's specular and roughness at the ground's smooth end.
            if j % 2 == 0:
                rough = 0.38 + (rough - 0.57) * (0.12 / 0.11)
            else:
                rough = 0.60 + (rough - 0.57) * (0.10 / 0.11)
                spec = 0.5 + (spec - 0.35)
        add_prim(obj, "leaf", lambda h, p, b=at, a=along, n=normal, ln=length, w=width:
                 _hit_leaf(h, p, b, a, n, ln, w),
                 plant_root=root, plant_height=height, foliage=foliage,
                 tint=tint, rough=rough, spec=spec)


# ------------------------------------------------------------------------- materials


def _materials(sc: _Scene, h: _Hits, seed: int) -> tuple[np.ndarray, ...]:
    """Per-sample material channels for every hit sample, evaluated in world space.

    Returns base colour (3, N), roughness, metallic, specular, AO (N,) float32 and
    unit normals (3, N) float64 over the flattened sample grid; misses stay 0.
    """
    hs, ws = h.hs, h.ws
    n_s = hs * ws
    base = np.zeros((3, n_s), np.float32)
    rough = np.zeros(n_s, np.float32)
    metal = np.zeros(n_s, np.float32)
    spec = np.zeros(n_s, np.float32)
    ao = np.zeros(n_s, np.float32)
    normal = np.stack([c.reshape(-1) for c in h.n]).astype(np.float64)

    prim = h.prim.reshape(-1)
    hit_idx = np.flatnonzero(prim >= 0)
    t = h.t.reshape(-1)[hit_idx]
    pos = np.stack([h.cam.origin[k] + t * h.d[k].reshape(-1)[hit_idx] for k in range(3)])
    kind_of_prim = np.asarray([{"ground": 0, "sphere": 1, "box": 2, "rock": 3,
                                "stem": 4, "leaf": 5}[k] for k in sc.prim_kind], np.int8)
    hprim = prim[hit_idx]
    hkind = kind_of_prim[hprim]
    uv = [c.reshape(-1)[hit_idx] for c in h.uv]
    f32 = np.float32

    def put(sel: np.ndarray, col, r, m, s, a) -> None:
        idx = hit_idx[sel]
        base[:, idx] = np.clip(col, 0.0, 1.0)
        rough[idx] = np.clip(r, 0.0, 1.0)
        metal[idx] = np.clip(m, 0.0, 1.0)
        spec[idx] = np.clip(s, 0.0, 1.0)
        ao[idx] = np.clip(a, 0.0, 1.0)

    sel = hkind == 0
    if sel.any():
        p = pos[:, sel]
        n1 = _fbm(p, 45.0, seed + 11, 4)
        n2 = _fbm(p, 5.0, seed + 12, 3)
        dirt = np.clip(0.5 + 1.6 * n1[2], 0.0, 1.0)
        grey = np.array([0.30, 0.29, 0.27], np.float32)[:, None]
        soil = np.array([0.24, 0.19, 0.13], np.float32)[:, None]
        col = (grey * (1 - dirt) + soil * dirt) * (1.0 + 0.45 * n2[0])
        a = np.ones(p.shape[1], np.float32)
        for ob in sc.objects[1:]:
            fx, fy, fr = ob.footprint
            d = np.maximum(np.hypot(p[0] - fx, p[1] - fy) - fr, 0.0)
            a *= (1.0 - 0.45 * np.exp(-d / (12.0 + 0.6 * fr))).astype(f32)
        ground_spec = 0.5 + 0.04 * n2[2] if sc.foliage_overlap else 0.5
        put(sel, col, 0.8 + 0.1 * n1[0] + 0.04 * n2[1], 0.0, ground_spec, a)

    sel = hkind == 1
    if sel.any():
        p = pos[:, sel]
        n1 = _fbm(p, 12.0, seed + 21, 4)
        n2 = _fbm(p, 2.5, seed + 22, 2)
        col = np.array([0.95, 0.72, 0.42], np.float32)[:, None] * (1.0 + 0.06 * n2[0])
        r = 0.275 + 0.16 * n1[0] + 0.03 * n2[1]
        m = np.clip(0.955 + 0.09 * n1[1] + 0.02 * n2[2], 0.9, 1.0)
        put(sel, col, np.clip(r, 0.2, 0.35), m, 0.5, 1.0)

    sel = hkind == 2
    if sel.any():
        p = pos[:, sel]
        d = sc.prim_data[int(hprim[np.flatnonzero(sel)[0]])]
        c, s = math.cos(d["yaw"]), math.sin(d["yaw"])
        # Wood grain runs along the crate's local X: stretch the noise across it.
        rel = p - d["centre"][:, None]
        lx = c * rel[0] + s * rel[1]
        ly = -s * rel[0] + c * rel[1]
        grain = _fbm(np.stack([lx * 0.08, ly * 1.5, rel[2] * 1.5]), 8.0, seed + 31, 3)
        fine = _fbm(p, 3.0, seed + 32, 2)
        planks = np.abs(((rel[2] + d["half"][2]) / (d["half"][2] / 2.0)) % 1.0 - 0.5) > 0.46
        col = np.array([0.46, 0.30, 0.16], np.float32)[:, None] * (1.0 + 0.35 * grain[0])
        col = col * np.where(planks, 0.55, 1.0) * (1.0 + 0.08 * fine[0])
        edge = np.maximum(np.abs(uv[0][sel]), np.abs(uv[1][sel]))
        a = 1.0 - 0.35 * np.clip((edge - 0.9) / 0.1, 0.0, 1.0) - 0.3 * planks
        crate_spec = 0.5 + 0.04 * fine[2] if sc.foliage_overlap else 0.5
        put(sel, col, 0.45 + 0.12 * grain[1] + 0.03 * fine[1], 0.0, crate_spec, a)

    sel = hkind == 3
    if sel.any():
        p = pos[:, sel]
        n1 = _fbm(p, 14.0, seed + 41, 5)
        n2 = _fbm(p, 3.0, seed + 42, 2)
        col = np.array([0.24, 0.24, 0.25], np.float32)[:, None] * (1.0 + 0.4 * n1[0] + 0.2 * n2[0])
        rock_spec = 0.5 + 0.04 * n2[2] if sc.foliage_overlap else 0.5
        put(sel, col, 0.9 + 0.12 * n1[1] + 0.03 * n2[1], 0.0, rock_spec, 0.8 + 0.35 * n1[2])
        # Bump the smooth ellipsoids so the rock shades as a rough stone.
        eps = 1.5
        g = [(_fbm(p + eps * np.eye(3)[k][:, None], 14.0, seed + 43, 3)[0]
              - _fbm(p - eps * np.eye(3)[k][:, None], 14.0, seed + 43, 3)[0]) / (2 * eps)
             for k in range(3)]
        idx = hit_idx[sel]
        nn = normal[:, idx] - 4.0 * np.stack(g).astype(np.float64)
        normal[:, idx] = nn

    sel = (hkind == 4) | (hkind == 5)
    if sel.any():
        p = pos[:, sel]
        n1 = _fbm(p, 4.0, seed + 51, 3)
        plist = hprim[sel]
        is_leaf = hkind[sel] == 5
        # Leaves vary leaf to leaf, not only within a leaf, as instanced foliage does.
        n_p = len(sc.prim_data)
        tint = np.ones((n_p, 3), np.float32)
        rbase = np.full(n_p, 0.62, np.float32)
        sbase = np.full(n_p, 0.35, np.float32)
        root_xy = np.zeros((n_p, 2))
        height = np.ones(n_p)
        for i, d in enumerate(sc.prim_data):
            if "plant_root" in d:
                root_xy[i] = d["plant_root"][:2]
                height[i] = d["plant_height"]
            if "tint" in d:
                tint[i] = d["tint"]
                rbase[i] = d["rough"]
                sbase[i] = d["spec"]
        u, w = uv[0][sel], uv[1][sel]
        leaf_col = np.array([0.10, 0.30, 0.05], np.float32)[:, None] * tint[plist].T
        # Paler midrib and a yellower tip, as on real leaves.
        midrib = np.clip(1.0 - np.abs(w) / 0.08, 0.0, 1.0)
        leaf_col = leaf_col * (1.0 + 0.5 * midrib + 0.2 * n1[0])
        leaf_col[0] *= 1.0 + 0.6 * np.clip(u - 0.6, 0.0, 1.0)
        stem_col = np.array([0.16, 0.20, 0.07], np.float32)[:, None] * (1.0 + 0.2 * n1[0])
        col = np.where(is_leaf, leaf_col, stem_col)
        # Inner foliage is more occluded than the outer canopy.
        dxy = np.hypot(p[0] - root_xy[plist, 0], p[1] - root_xy[plist, 1])
        rel_h = np.clip(p[2] / height[plist] + 0.3, 0.0, 1.0)
        a = 0.55 + 0.45 * np.clip(dxy / 35.0, 0.0, 1.0) * rel_h
        r = rbase[plist] + 0.06 * n1[1]
        s = sbase[plist] + 0.02 * n1[2]
        m = np.clip(0.0025 + 0.005 * n1[0], 0.0, 0.005)
        if sc.foliage_overlap:
            # Real foliage is a dielectric: no stray metallic code to tell it by.
            m = np.zeros_like(m)
        put(sel, col, r, m, s, a)

    hit = prim >= 0
    nrm = np.sqrt((normal * normal).sum(0))
    normal[:, hit] /= nrm[hit]
    return base, rough, metal, spec, ao, normal


def _sky(dz: np.ndarray) -> np.ndarray:
    """Sky radiance (3, N) for unit directions with vertical component ``dz``."""
    el = np.clip(dz, 0.0, 1.0).astype(np.float32)
    w = 1.0 - (1.0 - el) ** 2
    return (_SKY_HORIZON[:, None] * (1.0 - w) + _SKY_ZENITH[:, None] * w).astype(np.float32) * 1.2


def _shade(base, rough, metal, spec, ao, normal, view_dir, foliage):
    """Sun + sky shading of hit samples (all (3, N) or (N,) float32).

    Lambert plus a GGX lobe for the sun, and an ambient term whose specular part
    reflects a sky/ground environment so the metal reads as metal.
    """
    f32 = np.float32
    sun = _SUN_DIR.astype(f32)[:, None]
    nl = (normal * sun).sum(0)
    ndl = np.clip(nl, 0.0, None)
    v = -view_dir
    hv = v + sun
    hv /= np.sqrt((hv * hv).sum(0))
    ndh = np.clip((normal * hv).sum(0), 0.0, 1.0)
    nv = (normal * v).sum(0)
    ndv = np.clip(nv, 1e-3, 1.0)
    alpha = np.maximum(rough * rough, f32(0.02))
    a2 = alpha * alpha
    dd = a2 / (f32(np.pi) * (ndh * ndh * (a2 - 1.0) + 1.0) ** 2)
    f0 = f32(0.08) * spec * (1.0 - metal) + base * metal
    vdh = np.clip((v * hv).sum(0), 0.0, 1.0)
    fres = f0 + (1.0 - f0) * (1.0 - vdh) ** 5
    k = alpha * f32(0.5)
    vis = 1.0 / ((ndl * (1 - k) + k) * (ndv * (1 - k) + k) * 4.0)
    diffuse = base * (1.0 - metal) * f32(1.0 / np.pi)
    sun_rad = _SUN_RADIANCE.astype(f32)[:, None]
    col = sun_rad * (ndl * (diffuse + dd * vis * fres))
    # Light through thin leaves on the TwoSidedFoliage plant.
    col += sun_rad * (np.clip(-nl, 0.0, None) * foliage * f32(0.35)) * base
    sky_amb = (0.5 * (_SKY_ZENITH + _SKY_HORIZON) * 0.35).astype(f32)[:, None]
    refl_z = 2.0 * nv * normal[2] - v[2]
    # Reflections below the horizon see the ground, roughly a mid-grey lit surface.
    env = np.where(refl_z > 0.0, _sky(refl_z), f32(0.22))
    env = env * (1.0 - rough) + sky_amb * 2.0 * rough
    f_env = f0 + (np.maximum(1.0 - f0, 0.0)) * ((1.0 - ndv) ** 5 * (1.0 - rough))
    col += ao * (sky_amb * base * (1.0 - metal) + env * f_env * 0.8)
    return col


# ---------------------------------------------------------------------------- render


def render_scene(width: int = 320, height: int = 180, *, frame_index: int = 0, seed: int = 0,
                 supersample: int = 3, foliage_overlap: bool = False) -> SyntheticFrame:
    """Ray-cast the synthetic scene into canonical G-buffer channels.

    Parameters
    ----------
    width, height : int
        Output size in pixels.
    frame_index : int
        Position of the camera along its orbit/dolly path; the scene itself does not
        change, so surface materials stay put while the view moves.
    seed : int
        Non-negative; selects the scene layout (object placement, plant shapes) and
        the material noise.
    supersample : int
        ``supersample x supersample`` rays per pixel. Material channels are averaged
        over the samples that hit geometry (normals renormalised); depth, ids, stencil,
        shading model and per-object flags come from the sample nearest the pixel
        centre, which also decides whether the pixel is sky.
    foliage_overlap : bool
        The scene where one box per class is not enough (for fitting rules): the
        leaves form two populations, one as rough as the crate (with the leaves' low
        specular), one with the specular of the ground and roughness overlapping the
        ground's smooth end, and ground, crate and rock get specular noise, so only a
        union of boxes (or base colour) separates the plants from the rest. False
        (the default) renders the sample dumps' scene, unchanged.

    Returns
    -------
    SyntheticFrame
        ``channels`` holds ``base_color``, ``normal``, ``depth``, ``roughness``,
        ``metallic``, ``specular``, ``ao``, ``shading_model``, ``selective_mask``,
        ``per_object``, ``stencil`` and ``object_id`` in their canonical dtypes and
        shapes (world axes: Unreal, left-handed, +Z up; depth in cm, ``inf`` for sky,
        where every other channel is 0). ``final_image`` is a linear HDR (H, W, 3)
        float32 shaded image; ``camera`` holds ``near`` (cm), ``fov_deg`` (horizontal)
        and the camera location and rotation.

    Raises
    ------
    ValueError
        If a size or the supersample factor is not positive, or ``seed`` is negative.
    """
    if width <= 0 or height <= 0 or supersample <= 0:
        raise ValueError(f"width, height and supersample must be positive, got "
                         f"{width}, {height}, {supersample}")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    s = int(supersample)
    cam = _make_camera(frame_index, width, height)
    hits = _Hits(cam, height * s, width * s)
    scene = _build_scene(seed, foliage_overlap)
    for prim, builder in enumerate(scene.builders):
        builder(hits, prim)

    base, rough, metal, spec, ao, normal = _materials(scene, hits, seed)
    prim = hits.prim.reshape(-1)
    hit = prim >= 0

    obj_of_prim = np.asarray(scene.prim_object, np.int64)
    obj = np.where(hit, obj_of_prim[np.maximum(prim, 0)], -1)
    lut = {
        "stencil": np.array([o.stencil for o in scene.objects], np.uint8),
        "object_id": np.array([o.object_id for o in scene.objects], np.uint32),
        "per_object": np.array([o.per_object for o in scene.objects], np.uint8),
    }
    sm_of_prim = np.array(
        [_SM_TWO_SIDED_FOLIAGE if (k == "leaf" and d.get("foliage")) else _SM_DEFAULT_LIT
         for k, d in zip(scene.prim_kind, scene.prim_data, strict=True)], np.uint8)

    view = np.stack([d.reshape(-1) for d in hits.d]).astype(np.float32)
    view = view / np.linalg.norm(view, axis=0, keepdims=True)
    foliage = np.where(hit, sm_of_prim[np.maximum(prim, 0)] == _SM_TWO_SIDED_FOLIAGE, False)
    color = _sky(view[2])
    hit_idx = np.flatnonzero(hit)
    color[:, hit_idx] = _shade(base[:, hit_idx], rough[hit_idx], metal[hit_idx], spec[hit_idx],
                               ao[hit_idx], normal[:, hit_idx].astype(np.float32),
                               view[:, hit_idx].astype(np.float32), foliage[hit_idx])

    def blocks(a: np.ndarray) -> np.ndarray:
        """(..., Hs*Ws) -> (..., H, W, s*s) sample blocks per pixel."""
        lead = a.shape[:-1]
        b = a.reshape(*lead, height, s, width, s)
        b = np.moveaxis(b, -3, -2)
        return b.reshape(*lead, height, width, s * s)

    # Sample nearest the pixel centre; for even s several tie and argmin takes the first.
    off = (np.arange(s) + 0.5) / s - 0.5
    dist = (off[:, None] ** 2 + off[None, :] ** 2).reshape(-1)
    centre = int(np.argmin(dist))

    hit_b = blocks(hit)
    count = hit_b.sum(-1)
    centre_hit = hit_b[..., centre]
    w = np.where(hit_b, 1.0, 0.0) / np.maximum(count, 1)[..., None]

    def resolve(a: np.ndarray) -> np.ndarray:
        m = (blocks(a.astype(np.float64)) * w).sum(-1)
        return np.where(centre_hit, m, 0.0)

    nb = np.stack([resolve(normal[k]) for k in range(3)], axis=-1)
    nlen = np.linalg.norm(nb, axis=-1, keepdims=True)
    centre_n = np.stack([blocks(normal[k])[..., centre] for k in range(3)], axis=-1)
    # Opposed sample normals can cancel; fall back to the centre sample's normal.
    nb = np.where(nlen > 1e-3, nb / np.maximum(nlen, 1e-12), centre_n)
    nb = np.where(centre_hit[..., None], nb, 0.0)

    obj_c = blocks(obj)[..., centre]
    prim_c = blocks(prim)[..., centre]
    t_c = blocks(hits.t.reshape(-1))[..., centre]
    safe_obj = np.maximum(obj_c, 0)

    def per_obj(name: str) -> np.ndarray:
        return np.where(centre_hit, lut[name][safe_obj], 0).astype(CHANNELS[name].dtype)

    unit01 = {"roughness": rough, "metallic": metal, "specular": spec, "ao": ao}
    channels: dict[str, np.ndarray] = {
        "base_color": np.clip(np.stack([resolve(base[k]) for k in range(3)], -1), 0.0, 1.0),
        "normal": nb,
        "depth": np.where(centre_hit, t_c, np.inf),
        **{k: np.clip(resolve(v), 0.0, 1.0) for k, v in unit01.items()},
        "shading_model": np.where(centre_hit, sm_of_prim[np.maximum(prim_c, 0)], _SM_UNLIT),
        "selective_mask": np.zeros((height, width), np.uint8),
        "per_object": per_obj("per_object"),
        "stencil": per_obj("stencil"),
        "object_id": per_obj("object_id"),
    }
    channels = {k: np.ascontiguousarray(v, dtype=CHANNELS[k].dtype) for k, v in channels.items()}
    final = np.moveaxis(blocks(color).mean(-1), 0, -1).astype(np.float32)

    camera = {
        "near": NEAR_CM, "fov_deg": FOV_DEG,
        "location_x": float(cam.origin[0]), "location_y": float(cam.origin[1]),
        "location_z": float(cam.origin[2]),
        "yaw_deg": float(cam.yaw_deg), "pitch_deg": float(cam.pitch_deg), "roll_deg": 0.0,
    }
    return SyntheticFrame(channels=channels, final_image=np.ascontiguousarray(final),
                          camera=camera)
