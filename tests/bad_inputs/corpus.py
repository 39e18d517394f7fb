"""The bad-input corpus: each case breaks fresh copies of the sample captures, profile or rules.

A case is a function that writes its inputs under a scratch folder and returns the runs to
make through the CLI: the arguments, the documented exit code and the phrases the message
must hold. Nothing here is a committed blob: every broken file is made from a sample dump
(or from bytes written here) when the test runs. ``tests/cli/test_bad_input.py`` holds the
first cases of this kind; the corpus does not repeat them.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import OpenEXR

from gbuftools.cli import ExitCode
from gbuftools.io import read_raw, write_exr, write_image

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
BUFFERVIZ = ROOT / "sample_dumps" / "unreal-bufferviz"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
PROFILE = ROOT / "engine_profiles" / "unreal-gbuffer.toml"
FRAMES = ("frame0000", "frame0012", "frame0024")
VIZ_FRAMES = ("HighresScreenshot00000", "HighresScreenshot00012", "HighresScreenshot00024")
# The middle frame is broken, so that a message naming the first frame by habit is caught.
BROKEN = "frame0012"
VIZ = "HighresScreenshot00012"


@dataclass(frozen=True)
class Run:
    """One CLI invocation and what it must give.

    ``frame`` names the broken frame of a multi-frame run: the run exits 5 naming it and
    the other frames are processed; the same run with ``--fail-fast`` exits 3. ``out``
    is the output folder of a ``decode`` run, whose files are then checked.
    """

    args: list[str]
    code: int
    phrases: tuple[str, ...] = ()
    frame: str | None = None
    out: Path | None = None
    stdout: tuple[str, ...] = ()
    # Phrases that must NOT appear on stderr (a warning that must not fire, for one).
    absent: tuple[str, ...] = ()
    # When set, this run's stdout must equal that of the same command on the unbroken copy.
    same_as: list[str] | None = None
    # An output folder and the visible files it must hold after the run (a --fail-fast run
    # keeps the frames finished before the failure, and their manifest).
    leaves: tuple[Path, tuple[str, ...]] | None = None


@dataclass
class Space:
    """A case's scratch folder, with sample captures copied in on first use."""

    tmp: Path
    _copies: dict[str, Path] = field(default_factory=dict)

    @property
    def cap(self) -> Path:
        return self._copy("unreal-gbuffer", GBUFFER)

    @property
    def viz(self) -> Path:
        return self._copy("unreal-bufferviz", BUFFERVIZ)

    def _copy(self, name: str, src: Path) -> Path:
        if name not in self._copies:
            dst = self.tmp / name
            shutil.copytree(src, dst)
            self._copies[name] = dst
        return self._copies[name]

    def pristine(self, name: str) -> Path:
        """An unbroken copy (for runs whose output must equal the original's)."""
        return self._copy(f"{name}-pristine", GBUFFER if name == "unreal-gbuffer" else BUFFERVIZ)

    def text_copy(self, src: Path, name: str, old: str, new: str) -> Path:
        text = src.read_text(encoding="utf-8")
        if old not in text:
            raise AssertionError(f"{old!r} not in {src}: the corpus needs updating")
        path = self.tmp / name
        path.write_text(text.replace(old, new, 1), encoding="utf-8")
        return path

    def evaluate(self, capture: Path | None = None, *, profile: str = "unreal-gbuffer",
                 rules: Path = RULES) -> list[str]:
        return ["evaluate", str(capture or self.cap), "--profile", profile, "--rules", str(rules)]

    def decode(self, capture: Path | None = None, *, profile: str = "unreal-gbuffer",
               name: str = "out") -> tuple[list[str], Path]:
        out = self.tmp / name
        return ["decode", str(capture or self.cap), "--profile", profile, "--output", str(out)], out


Case = Callable[[Space], list[Run]]
CASES: dict[str, Case] = {}
# Cases that exercise a known bug in a file this corpus may not fix: name -> reason.
XFAIL: dict[str, str] = {}
# Cases that cannot run here: name -> a function returning why (or None to run).
SKIP: dict[str, Callable[[], str | None]] = {}


def case(group: str, *, xfail: str | None = None,
         skip: Callable[[], str | None] | None = None) -> Callable[[Case], Case]:
    def register(fn: Case) -> Case:
        name = f"{group}/{fn.__name__}"
        CASES[name] = fn
        if xfail:
            XFAIL[name] = xfail
        if skip:
            SKIP[name] = skip
        return fn
    return register


# ------------------------------------------------------------------ helpers


def _channels(path: Path) -> dict[str, np.ndarray]:
    data, _ = read_raw(path)
    return {k: v.copy() for k, v in data.items()}


def _cut(path: Path, keep: int) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:keep])


def _as_tiff(path: Path) -> Path:
    """Replace a PNG target by a TIFF of the same pixels; returns the TIFF's path."""
    data = _channels(path)
    tif = path.with_suffix(".tif")
    write_image(tif, np.stack([data[c] for c in "RGBA"], axis=-1))
    path.unlink()
    return tif


def _exr_parts(path: Path, parts: list[tuple[dict[str, object], dict[str, np.ndarray]]]) -> None:
    OpenEXR.File([OpenEXR.Part(h, c) for h, c in parts]).write(str(path))


def _header(**extra: object) -> dict[str, object]:
    return {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **extra}


def _valid_pixel_viz(viz: Path) -> tuple[int, int]:
    depth = read_raw(viz / f"{VIZ}_SceneDepthWorldUnits.exr")[0]["R"]
    hits = np.argwhere(np.isfinite(depth) & (depth < 65504))
    return int(hits[0][0]), int(hits[0][1])


def _valid_pixel_gbuffer(cap: Path) -> tuple[int, int]:
    z = read_raw(cap / BROKEN / "SceneDepth.exr")[0]["R"]
    hits = np.argwhere(z > 0)
    return int(hits[0][0]), int(hits[0][1])


def _poke_exr(path: Path, channel: str, pixel: tuple[int, int], value: float) -> None:
    data = _channels(path)
    data[channel][pixel] = value
    write_exr(path, data)


def _fail_frame(args: list[str], frame: str, *phrases: str, out: Path | None = None) -> list[Run]:
    """A broken frame: exit 5 with the others processed, and exit 3 with --fail-fast."""
    fast, fast_out = [*args, "--fail-fast"], None
    if out is not None:
        fast_out = out.with_name(f"{out.name}-fail-fast")
        fast[fast.index(str(out))] = str(fast_out)
    return [Run(args, ExitCode.FRAMES_FAILED, (f"frame {frame}", *phrases), frame=frame, out=out),
            Run(fast, ExitCode.BAD_INPUT, phrases, out=fast_out)]


def _ok(args: list[str], *stderr: str, same_as: list[str] | None = None,
        absent: tuple[str, ...] = ()) -> list[Run]:
    return [Run(args, ExitCode.OK, stderr, same_as=same_as, absent=absent)]


def _bad(args: list[str], *phrases: str) -> list[Run]:
    return [Run(args, ExitCode.BAD_INPUT, phrases)]


# ------------------------------------------------------------ broken files


@case("files")
def zero_byte_exr(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    path.write_bytes(b"")
    return _fail_frame(s.evaluate(), BROKEN, str(path), "file is empty (0 bytes)")


@case("files")
def zero_byte_tiff(s: Space) -> list[Run]:
    tif = _as_tiff(s.cap / BROKEN / "GBufferB.png")
    tif.write_bytes(b"")
    return _fail_frame(s.evaluate(), BROKEN, str(tif), "file is empty (0 bytes)")


@case("files")
def truncated_tiff(s: Space) -> list[Run]:
    tif = _as_tiff(s.cap / BROKEN / "GBufferB.png")
    _cut(tif, tif.stat().st_size // 2)
    return _fail_frame(s.evaluate(), BROKEN, str(tif), "corrupt or truncated")


@case("files")
def exr_cut_inside_the_header(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    _cut(path, 40)
    return _fail_frame(s.evaluate(), BROKEN, str(path), "corrupt or truncated EXR")


@case("files")
def exr_one_byte_short(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    _cut(path, -1)
    return _fail_frame(s.evaluate(), BROKEN, str(path), "corrupt or truncated EXR")


@case("files")
def exr_magic_only(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    _cut(path, 4)
    return _fail_frame(s.evaluate(), BROKEN, str(path), "corrupt or truncated EXR")


@case("files")
def png_cut_inside_the_header(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferB.png"
    _cut(path, 20)
    return _fail_frame(s.evaluate(), BROKEN, str(path), "cannot open image", "end of file")


@case("files")
def exr_holding_png_bytes(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    path.write_bytes((s.cap / BROKEN / "GBufferB.png").read_bytes())
    return _fail_frame(s.evaluate(), BROKEN, str(path), "not an OpenEXR file", r"starts with b'\x89PNG'")


@case("files")
def png_holding_exr_bytes(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferB.png"
    path.write_bytes((s.cap / BROKEN / "GBufferA.exr").read_bytes())
    return _fail_frame(s.evaluate(), BROKEN, str(path), "Not a PNG file", r"starts with b'v/1\x01")


@case("files")
def png_holding_text(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferB.png"
    path.write_text("GBufferB exported by a tool that failed\n")
    return _fail_frame(s.evaluate(), BROKEN, str(path), "Not a PNG file", "starts with b'GBuf")


@case("files")
def tiff_holding_png_bytes(s: Space) -> list[Run]:
    png = s.cap / BROKEN / "GBufferB.png"
    tif = png.with_suffix(".tif")
    png.rename(tif)
    return _fail_frame(s.evaluate(), BROKEN, str(tif), "Not a TIFF file", r"starts with b'\x89PNG",
                       "expected b'II*\\x00'")


@case("files")
def exr_holding_random_bytes_after_the_magic(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    path.write_bytes(b"\x76\x2f\x31\x01" + np.random.default_rng(3).bytes(4096))
    return _fail_frame(s.evaluate(), BROKEN, str(path), "corrupt or truncated EXR")


@case("files")
def target_that_is_a_folder(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferB.png"
    path.unlink()
    path.mkdir()
    # A folder is not a file: the frame lacks the target, as if it were absent.
    return _fail_frame(s.evaluate(), BROKEN, "missing target(s) GBufferB")


# ------------------------------------------------------------ EXR structure


def _gbuffer_a(s: Space) -> tuple[Path, dict[str, np.ndarray]]:
    path = s.cap / BROKEN / "GBufferA.exr"
    return path, _channels(path)


@case("exr")
def exr_missing_a_channel(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    del data["A"]
    write_exr(path, data)
    args, out = s.decode()
    return _fail_frame(args, BROKEN, str(path), "target GBufferA has no channel 'A'",
                       "the file has: B, G, R", out=out)


@case("exr")
def exr_unexpected_channel_names(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    write_exr(path, {n: data[c] for n, c in zip("XYZW", "RGBA", strict=True)})
    args, out = s.decode()
    return _fail_frame(args, BROKEN, str(path), "has no channel 'R'", "the file has: W, X, Y, Z", out=out)


@case("exr")
def exr_two_layers_with_the_same_channels(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    write_exr(path, {f"{layer}.{c}": v for layer in ("left", "right") for c, v in data.items()})
    args, out = s.decode()
    return _fail_frame(args, BROKEN, str(path), "channel 'R' is ambiguous", "left.R, right.R", out=out)


@case("exr")
def exr_channels_inside_a_layer_work(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    write_exr(path, {f"ViewLayer.{c}": v for c, v in data.items()})
    args, _ = s.decode()
    return _ok(args)


@case("exr")
def exr_tiled_works(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    tiles = OpenEXR.TileDescription()
    tiles.xSize, tiles.ySize = 32, 32
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.tiledimage, "tiles": tiles}
    OpenEXR.File(header, data).write(str(path))
    return _ok(_timing_free(s.evaluate()), same_as=_timing_free(s.evaluate(s.pristine("unreal-gbuffer"))))


def _timing_free(args: list[str]) -> list[str]:
    # The table's last line holds timings; --json's document holds them too, under "timing".
    return [*args, "--json"]


@case("exr")
def exr_multipart_named_by_target_works(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    extra = {"R": np.zeros_like(data["R"])}
    _exr_parts(path, [(_header(name="GBufferA"), data), (_header(name="Extra"), extra)])
    return _ok(s.decode()[0])


@case("exr")
def exr_multipart_with_two_unnamed_candidates(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    _exr_parts(path, [(_header(name="first"), data), (_header(name="second"), dict(data))])
    args, out = s.decode()
    return _fail_frame(args, BROKEN, str(path), "channel 'R' is ambiguous", "first.R, second.R", out=out)


@case("exr")
def exr_deep_part(s: Space) -> list[Run]:
    # OpenEXR's binding writes deep parts from object arrays of per-pixel sample arrays.
    path, data = _gbuffer_a(s)
    deep = {}
    for c, flat in data.items():
        samples = np.empty(flat.shape, dtype=object)
        for i, value in np.ndenumerate(flat):
            samples[i] = np.array([value, value], np.float32)[: 1 + (i[1] % 2)]
        deep[c] = samples
    OpenEXR.File({"type": OpenEXR.deepscanline, "compression": OpenEXR.ZIPS_COMPRESSION}, deep).write(str(path))
    args, out = s.decode()
    return _fail_frame(args, BROKEN, str(path), "part 0 is a deep image (deepscanline)", out=out)


@case("exr")
def exr_mixed_half_and_float_channels_work(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    data["G"] = data["G"].astype(np.float32)
    data["A"] = data["A"].astype(np.float32)
    write_exr(path, data)
    return _ok(_timing_free(s.evaluate()), same_as=_timing_free(s.evaluate(s.pristine("unreal-gbuffer"))))


@case("exr")
def exr_uint_channel_in_a_float_chain(s: Space) -> list[Run]:
    path, data = _gbuffer_a(s)
    data["R"] = np.round(data["R"].astype(np.float32) * 1023).astype(np.uint32)
    write_exr(path, data)
    args, out = s.decode()
    return _fail_frame(args, BROKEN, str(path), "channels R, G, B mix integer and float storage", out=out)


@case("exr")
def stencil_as_a_uint_exr_works(s: Space) -> list[Run]:
    # The profile allows the stencil as UNORM8 or as UINT codes: both give the same truth.
    png = s.cap / BROKEN / "CustomStencil.png"
    (codes,) = _channels(png).values()
    png.unlink()
    write_exr(png.with_suffix(".exr"), {"R": codes.astype(np.uint32)})
    return _ok(_timing_free(s.evaluate()), same_as=_timing_free(s.evaluate(s.pristine("unreal-gbuffer"))))


@case("exr")
def exr_data_window_smaller_than_display_window(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    z = _channels(path)["R"]
    h, w = z.shape
    header = _header(dataWindow=(np.array([1, 1], np.int32), np.array([w - 2, h - 2], np.int32)),
                     displayWindow=(np.array([0, 0], np.int32), np.array([w - 1, h - 1], np.int32)))
    OpenEXR.File(header, {"R": np.ascontiguousarray(z[1:-1, 1:-1])}).write(str(path))
    return _fail_frame(s.evaluate(), BROKEN, str(path), "data window", "differs from display window",
                       "[[1, 1], [318, 178]]", "[[0, 0], [319, 179]]")


@case("exr")
def exr_lossy_codec_warns(s: Space) -> list[Run]:
    path = s.viz / f"{VIZ}_Roughness.exr"
    OpenEXR.File(_header(compression=OpenEXR.DWAA_COMPRESSION), _channels(path)).write(str(path))
    return _ok(s.evaluate(s.viz, profile="unreal-bufferviz"), str(path), "lossy EXR compression (DWAA)")


@case("exr")
def exr_lossy_warning_is_one_line(s: Space) -> list[Run]:
    path = s.viz / f"{VIZ}_Roughness.exr"
    OpenEXR.File(_header(compression=OpenEXR.B44_COMPRESSION), _channels(path)).write(str(path))
    return _ok(s.evaluate(s.viz, profile="unreal-bufferviz"), "lossy EXR compression (B44)",
               absent=("pipeline.py:", "capture.read("))


@case("exr")
def exr_lossless_piz_does_not_warn(s: Space) -> list[Run]:
    path = s.viz / f"{VIZ}_Roughness.exr"
    OpenEXR.File(_header(compression=OpenEXR.PIZ_COMPRESSION), _channels(path)).write(str(path))
    args = _timing_free(s.evaluate(s.viz, profile="unreal-bufferviz"))
    return _ok(args, absent=("lossy",),
               same_as=_timing_free(s.evaluate(s.pristine("unreal-bufferviz"), profile="unreal-bufferviz")))


# ------------------------------------------------------------ frames


@case("frames")
def target_one_row_short(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    z = _channels(path)["R"]
    write_exr(path, {"R": np.ascontiguousarray(z[:-1])})
    return _fail_frame(s.evaluate(), BROKEN, "differ in size", "SceneDepth.exr 179x320", "GBufferB.png 180x320")


@case("frames")
def depth_missing_in_one_frame(s: Space) -> list[Run]:
    (s.cap / BROKEN / "SceneDepth.exr").unlink()
    return _fail_frame(s.evaluate(), BROKEN, str(s.cap / BROKEN), "missing target(s) SceneDepth")


@case("frames")
def decode_fail_fast_keeps_the_frames_before(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferB.png"
    path.write_bytes(b"")
    args, out = s.decode()
    return [Run([*args, "--fail-fast"], ExitCode.BAD_INPUT, (str(path), "file is empty"),
                leaves=(out, (f"{FRAMES[0]}.exr", "gbuf-manifest.json")))]


@case("frames")
def optional_target_missing_is_fine(s: Space) -> list[Run]:
    (s.cap / BROKEN / "CustomStencil.png").unlink()
    # Without the stencil there is no ground truth for that frame: evaluate needs it, decode not.
    return _ok(s.decode()[0])


# ------------------------------------------------------------ values


SPECIAL = {"nan": np.nan, "posinf": np.inf, "neginf": -np.inf, "denormal": 1e-7}
# (file suffix, channel, canonical channel) of every float channel of the buffer-visualisation sample.
VIZ_FLOAT = [("BaseColor", "R", "base_color"), ("BaseColor", "G", "base_color"),
             ("BaseColor", "B", "base_color"), ("Metallic", "R", "metallic"),
             ("Specular", "R", "specular"), ("Roughness", "R", "roughness"),
             ("WorldNormal", "R", "normal"), ("WorldNormal", "G", "normal"),
             ("WorldNormal", "B", "normal"), ("SceneDepthWorldUnits", "R", "depth")]


def _viz_value_case(target: str, channel: str, canonical: str, kind: str) -> Case:
    def build(s: Space) -> list[Run]:
        path = s.viz / f"{VIZ}_{target}.exr"
        _poke_exr(path, channel, _valid_pixel_viz(s.viz), SPECIAL[kind])
        args, out = s.decode(s.viz, profile="unreal-bufferviz")
        expect = _VIZ_EXPECT[(canonical, kind)]
        if expect is None:
            return _ok(args)
        return _fail_frame(args, VIZ, f"channel {canonical}", str(path), *expect, out=out)
    build.__name__ = f"{kind}_in_{target}_{channel}"
    return build


# What each special value in each canonical channel must give: None = valid data, else the
# phrases of the error. Inf depth is "no geometry" by the profile (far_to_inf), which makes
# the pixel invalid: valid data. A denormal is a tiny number, valid wherever 0 is.
_RANGE = ("values must lie in [0.0, 1.0], found",)
_VIZ_EXPECT: dict[tuple[str, str], tuple[str, ...] | None] = {}
for _c in ("base_color", "metallic", "specular", "roughness"):
    _VIZ_EXPECT[(_c, "nan")] = ("hold NaN",)
    _VIZ_EXPECT[(_c, "posinf")] = _RANGE
    _VIZ_EXPECT[(_c, "neginf")] = _RANGE
    _VIZ_EXPECT[(_c, "denormal")] = None
_VIZ_EXPECT[("normal", "nan")] = ("hold NaN",)
_VIZ_EXPECT[("normal", "posinf")] = ("hold NaN",)
_VIZ_EXPECT[("normal", "neginf")] = ("hold NaN",)
_VIZ_EXPECT[("normal", "denormal")] = None
_VIZ_EXPECT[("depth", "nan")] = ("far_to_inf", "NaN or -inf", "nan")
_VIZ_EXPECT[("depth", "posinf")] = None
_VIZ_EXPECT[("depth", "neginf")] = ("far_to_inf", "NaN or -inf", "-inf")
_VIZ_EXPECT[("depth", "denormal")] = None

for _t, _ch, _canon in VIZ_FLOAT:
    for _kind in SPECIAL:
        _fn = _viz_value_case(_t, _ch, _canon, _kind)
        case("values")(_fn)


# GBufferA (half, UNORM10 data) and SceneDepth (float32 reversed-Z device depth) of the raw capture.
GB_FLOAT = [("GBufferA", "R", "normal"), ("GBufferA", "G", "normal"), ("GBufferA", "B", "normal"),
            ("GBufferA", "A", "per_object"), ("SceneDepth", "R", "depth")]
_GB_EXPECT: dict[tuple[str, str], tuple[str, ...] | None] = {}
for _c in ("normal", "per_object"):
    _GB_EXPECT[(_c, "nan")] = ("non-finite value(s) in a UNORM channel",)
    _GB_EXPECT[(_c, "posinf")] = ("non-finite value(s) in a UNORM channel",)
    _GB_EXPECT[(_c, "neginf")] = ("non-finite value(s) in a UNORM channel",)
    _GB_EXPECT[(_c, "denormal")] = None
_GB_EXPECT[("depth", "nan")] = ("device depth must be finite and >= 0", "nan")
_GB_EXPECT[("depth", "posinf")] = ("device depth must be finite and >= 0", "inf")
_GB_EXPECT[("depth", "neginf")] = ("device depth must be finite and >= 0", "-inf")
# near / 1e-45 overflows float32 to inf: no geometry, as device depth 0 is.
_GB_EXPECT[("depth", "denormal")] = None


def _gb_value_case(target: str, channel: str, canonical: str, kind: str) -> Case:
    def build(s: Space) -> list[Run]:
        path = s.cap / BROKEN / f"{target}.exr"
        value = 1e-45 if (kind == "denormal" and target == "SceneDepth") else SPECIAL[kind]
        _poke_exr(path, channel, _valid_pixel_gbuffer(s.cap), value)
        args, out = s.decode()
        expect = _GB_EXPECT[(canonical, kind)]
        if expect is None:
            return _ok(args)
        return _fail_frame(args, BROKEN, f"channel {canonical}", str(path), *expect, out=out)
    build.__name__ = f"{kind}_in_{target}_{channel}"
    return build


for _t, _ch, _canon in GB_FLOAT:
    for _kind in SPECIAL:
        case("values")(_gb_value_case(_t, _ch, _canon, _kind))


@case("values")
def zero_length_normal(s: Space) -> list[Run]:
    path = s.viz / f"{VIZ}_WorldNormal.exr"
    data = _channels(path)
    pixel = _valid_pixel_viz(s.viz)
    for c in "RGB":
        data[c][pixel] = 0.0
    write_exr(path, data)
    args, out = s.decode(s.viz, profile="unreal-bufferviz")
    return _fail_frame(args, VIZ, "channel normal", str(path), "shorter than 0.5 (zero normals?)", out=out)


@case("values")
def depth_zero_in_world_units(s: Space) -> list[Run]:
    path = s.viz / f"{VIZ}_SceneDepthWorldUnits.exr"
    _poke_exr(path, "R", _valid_pixel_viz(s.viz), 0.0)
    args, out = s.decode(s.viz, profile="unreal-bufferviz")
    return _fail_frame(args, VIZ, "channel depth", str(path), "depth must be > 0 on valid pixels",
                       "minimum 0.0", out=out)


@case("values")
def negative_depth_in_world_units(s: Space) -> list[Run]:
    path = s.viz / f"{VIZ}_SceneDepthWorldUnits.exr"
    _poke_exr(path, "R", _valid_pixel_viz(s.viz), -5.0)
    args, out = s.decode(s.viz, profile="unreal-bufferviz")
    return _fail_frame(args, VIZ, "channel depth", str(path), "depth must be > 0", "minimum -5.0", out=out)


@case("values")
def device_depth_zero_is_no_geometry(s: Space) -> list[Run]:
    # Reversed Z with an infinite far plane: device depth 0 is the far plane, nothing drawn.
    path = s.cap / BROKEN / "SceneDepth.exr"
    _poke_exr(path, "R", _valid_pixel_gbuffer(s.cap), 0.0)
    return _ok(s.decode()[0])


# ------------------------------------------------------------ bit depths


def _png_channels(path: Path) -> np.ndarray:
    data = _channels(path)
    names = [c for c in "RGBA" if c in data] or list(data)
    return np.stack([data[c] for c in names], axis=-1)




@case("bits")
def unorm8_target_saved_as_16_bit_png(s: Space) -> list[Run]:
    # k/255 == 257k/65535: the same UNORM values, so the same results.
    path = s.cap / BROKEN / "GBufferB.png"
    write_image(path, _png_channels(path).astype(np.uint16) * 257)
    return _ok(_timing_free(s.evaluate()), same_as=_timing_free(s.evaluate(s.pristine("unreal-gbuffer"))))


@case("bits")
def unorm8_target_saved_as_16_bit_png_off_grid(s: Space) -> list[Run]:
    # A 16-bit resave with a little noise snaps back onto the target's 8-bit grid (quantize).
    path = s.cap / BROKEN / "GBufferB.png"
    write_image(path, np.minimum(_png_channels(path).astype(np.int32) * 257 + 100, 65535).astype(np.uint16))
    return _ok(_timing_free(s.evaluate()), same_as=_timing_free(s.evaluate(s.pristine("unreal-gbuffer"))))


@case("bits")
def stencil_saved_as_raw_16_bit_codes(s: Space) -> list[Run]:
    # Stencil values 1..4 written into a 16-bit PNG without the UNORM scale read as
    # 1/65535..4/65535, which round to code 0: every label would vanish without a word.
    path = s.cap / BROKEN / "CustomStencil.png"
    write_image(path, _png_channels(path).astype(np.uint16))
    return _fail_frame(s.evaluate(), BROKEN, str(path), "CustomStencil", "16-bit", "unorm8")


@case("bits")
def unorm8_target_saved_as_16_bit_shifted_codes(s: Space) -> list[Run]:
    # v << 8 instead of v x 257: half of the codes would decode one code low, without a word.
    path = s.cap / BROKEN / "GBufferB.png"
    write_image(path, (_png_channels(path).astype(np.uint16) << 8).astype(np.uint16))
    return _fail_frame(s.evaluate(), BROKEN, str(path), "GBufferB", "multiples of 256", "unorm8")


@case("bits")
def unorm10_target_saved_as_8_bit_png(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferA.exr"
    data = _channels(path)
    codes = np.stack([np.round(data[c].astype(np.float32) * 255) for c in "RGBA"], axis=-1).astype(np.uint8)
    path.unlink()
    png = path.with_suffix(".png")
    write_image(png, codes)
    args, out = s.decode()
    return _fail_frame(args, BROKEN, str(png), "8-bit", "unorm10", out=out)


@case("bits")
def float32_depth_saved_as_16_bit_png(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "SceneDepth.exr"
    z = _channels(path)["R"]
    path.unlink()
    png = path.with_suffix(".png")
    write_image(png, np.round(np.clip(z, 0, 1) * 65535).astype(np.uint16))
    return _fail_frame(s.evaluate(), BROKEN, str(png), "float32", "uint16")


# ------------------------------------------------------------ profiles


def _profile_case(old: str, new: str, *phrases: str) -> Case:
    def build(s: Space) -> list[Run]:
        path = s.text_copy(PROFILE, "profile.toml", old, new)
        return _bad(s.evaluate(profile=str(path)), str(path), *phrases)
    return build


def _register_profile(name: str, old: str, new: str, *phrases: str) -> None:
    fn = _profile_case(old, new, *phrases)
    fn.__name__ = name
    case("profiles")(fn)


_register_profile("wrong_type_of_a_top_level_key", 'depth_units = "cm"', "depth_units = 5",
                  "depth_units: expected string, found integer 5")
_register_profile("wrong_type_of_an_op_parameter", '[{ op = "quantize", bits = 8 }]\n\n[channels.specular]',
                  '[{ op = "quantize", bits = "8" }]\n\n[channels.specular]',
                  "channels.metallic.decode[0].bits: expected integer, found string '8'")
_register_profile("op_parameter_out_of_range", '[{ op = "quantize", bits = 8 }]\n\n[channels.specular]',
                  '[{ op = "quantize", bits = 33 }]\n\n[channels.specular]',
                  "channels.metallic.decode[0].bits", "must be <= 32, found 33")
_register_profile("op_parameter_infinite", 'decode = [{ op = "unorm_to_uint", bits = 2 }]',
                  'decode = [{ op = "unorm_to_uint", bits = 2 }, { op = "scale", factor = inf }]',
                  "channels.per_object.decode[1].factor", "must be finite, found inf")
_register_profile("unknown_storage", 'storage = "unorm8"\nformat = "PF_B8G8R8A8 (UNORM)"',
                  'storage = "unorm11"\nformat = "PF_B8G8R8A8 (UNORM)"',
                  "targets.GBufferB.storage", "unknown storage 'unorm11'")
_register_profile("storage_list_of_the_wrong_length", 'storage = ["unorm10", "unorm10", "unorm10", "unorm2"]',
                  'storage = ["unorm10", "unorm10", "unorm2"]',
                  "targets.GBufferA.storage", "gives 3 entries for 4 channels")
_register_profile("unknown_canonical_channel", "[channels.metallic]", "[channels.metalness]",
                  "channels.metalness: unknown canonical channel", "did you mean 'metallic'")
_register_profile("source_in_an_unknown_target", 'from = "GBufferB.R"', 'from = "GBufferZ.R"',
                  "channels.metallic.from: unknown render target 'GBufferZ'")
_register_profile("source_channel_the_target_lacks", 'from = "GBufferB.R"', 'from = "GBufferB.Q"',
                  "channels.metallic.from: target 'GBufferB' has channels R, G, B, A; cannot read 'Q'")
_register_profile("unsupported_format_version", "format_version = 1", "format_version = 99",
                  "format_version: supported versions: (1,), found 99")
_register_profile("channels_not_a_table", "[channels.metallic]\nfrom = \"GBufferB.R\"",
                  "[channels.metallic]\nfrom = [[1, 2], [3]]", "channels.metallic.from: item 0: expected a string",
                  "found [1, 2]")
_register_profile("duplicate_key_in_toml", 'depth_units = "cm"', 'depth_units = "cm"\ndepth_units = "m"',
                  "profile is not valid TOML: Cannot overwrite a value", "line 14")


@case("profiles")
def profile_not_utf8(s: Space) -> list[Run]:
    path = s.tmp / "profile.toml"
    text = PROFILE.read_text(encoding="utf-8").replace("# Unreal Engine", "# Unr\u00e9al Engine", 1)
    path.write_bytes(text.encode("latin-1", errors="replace"))
    return _bad(s.evaluate(profile=str(path)), str(path), "not UTF-8", r"b'\xe9'")


@case("profiles")
def profile_not_toml_at_all(s: Space) -> list[Run]:
    path = s.tmp / "profile.toml"
    path.write_bytes((GBUFFER / BROKEN / "GBufferB.png").read_bytes()[:512])
    return _bad(s.evaluate(profile=str(path)), str(path), r"profile is not UTF-8 text (byte 0: b'\x89')")


@case("profiles")
def profile_that_is_json(s: Space) -> list[Run]:
    path = s.tmp / "profile.toml"
    path.write_text('{"format": "gbuftools-profile", "id": "x"}\n')
    return _bad(s.evaluate(profile=str(path)), str(path), "not valid TOML")


@case("profiles")
def profile_empty_file(s: Space) -> list[Run]:
    path = s.tmp / "profile.toml"
    path.write_text("")
    return _bad(s.evaluate(profile=str(path)), str(path), "format: required key is missing")


@case("profiles")
def profile_deeply_nested_array(s: Space) -> list[Run]:
    path = s.text_copy(PROFILE, "profile.toml", 'depth_units = "cm"',
                       'depth_units = "cm"\nnest = ' + "[" * 5000 + "]" * 5000)
    return _bad(s.evaluate(profile=str(path)), str(path), "nests arrays or tables too deeply")


@case("profiles")
def profile_nested_past_the_limit(s: Space) -> list[Run]:
    path = s.text_copy(PROFILE, "profile.toml", 'depth_units = "cm"',
                       'depth_units = "cm"\nnest = ' + "[" * 40 + "]" * 40)
    return _bad(s.evaluate(profile=str(path)), str(path), "nest[0][0][0]", "nested more than 32 levels deep")


@case("profiles")
def profile_deeply_nested_tables(s: Space) -> list[Run]:
    path = s.text_copy(PROFILE, "profile.toml", 'depth_units = "cm"',
                       'depth_units = "cm"\nnest = ' + "{ a = " * 3000 + "1" + " }" * 3000)
    return _bad(s.evaluate(profile=str(path)), str(path), "nests arrays or tables too deeply")


@case("profiles")
def profile_deep_dotted_key(s: Space) -> list[Run]:
    path = s.text_copy(PROFILE, "profile.toml", 'depth_units = "cm"',
                       'depth_units = "cm"\n' + ".".join(["k"] * 3000) + " = 1")
    return _bad(s.evaluate(profile=str(path)), str(path), "line 14: a dotted key of more than 256 parts")


@case("profiles")
def profile_path_is_a_folder(s: Space) -> list[Run]:
    return _bad(s.evaluate(profile=str(s.tmp)), str(s.tmp), "cannot read profile: Is a directory")


# ------------------------------------------------------------ rules


def _rules_case(old: str, new: str, *phrases: str) -> Case:
    def build(s: Space) -> list[Run]:
        path = s.text_copy(RULES, "rules.toml", old, new)
        return _bad(s.evaluate(rules=path), str(path), *phrases)
    return build


def _register_rules(name: str, old: str, new: str, *phrases: str) -> None:
    fn = _rules_case(old, new, *phrases)
    fn.__name__ = name
    case("rules")(fn)


_register_rules("unknown_key_in_a_class", 'name = "metal"\nid = 2', 'name = "metal"\nid = 2\ncolour = [1, 2, 3]',
                "classes[1].colour", "unknown key", "color")
_register_rules("unknown_top_level_key", 'id = "sample-scene"', 'id = "sample-scene"\nclasess = []',
                "clasess: unknown key (did you mean 'classes'?)")
_register_rules("class_id_of_the_wrong_type", 'name = "metal"\nid = 2', 'name = "metal"\nid = "two"',
                "classes[1].id: expected integer, found string 'two'")
_register_rules("class_id_too_large", 'name = "metal"\nid = 2', 'name = "metal"\nid = 70000',
                "classes[1].id: class ids are 1-65535 (0 means unlabelled), found 70000")
_register_rules("class_id_negative", 'name = "metal"\nid = 2', 'name = "metal"\nid = -2',
                "classes[1].id: class ids are 1-65535 (0 means unlabelled), found -2")
_register_rules("class_id_zero", 'name = "metal"\nid = 2', 'name = "metal"\nid = 0',
                "classes[1].id: class ids are 1-65535 (0 means unlabelled), found 0")
_register_rules("duplicate_class_id_far_apart", 'name = "crate"\nid = 3', 'name = "crate"\nid = 1',
                "classes[2].id: duplicate class id 1 (already used by 'foliage')")
_register_rules("duplicate_class_name", 'name = "crate"\nid = 3', 'name = "metal"\nid = 3',
                "classes[2].name: duplicate class name 'metal'")
_register_rules("interval_bounds_of_the_wrong_type", "{ metallic = [0.50, 1.0] }", '{ metallic = ["0.5", "1"] }',
                "classes[1].boxes[0].metallic", "bounds must be numbers, found '0.5'")
_register_rules("interval_with_three_bounds", "{ metallic = [0.50, 1.0] }", "{ metallic = [0.5, 0.7, 1.0] }",
                "classes[1].boxes[0].metallic", "exactly two bounds [lo, hi], found 3")
_register_rules("interval_with_a_nan_bound", "{ metallic = [0.50, 1.0] }", "{ metallic = [nan, 1.0] }",
                "classes[1].boxes[0].metallic", "a bound is NaN")
_register_rules("interval_that_is_a_number", "{ metallic = [0.50, 1.0] }", "{ metallic = 0.5 }",
                "classes[1].boxes[0].metallic: expected an interval [lo, hi], found 0.5")
_register_rules("interval_inverted_by_a_hair", "{ metallic = [0.50, 1.0] }", "{ metallic = [0.5000001, 0.5] }",
                "classes[1].boxes[0].metallic", "inverted interval")
_register_rules("unknown_component", "{ metallic = [0.50, 1.0] }", "{ base_color.w = [0.5, 1.0] }",
                "classes[1].boxes[0].base_color.w", "channel 'base_color' has components r, g, b")
_register_rules("component_of_a_scalar_channel", "{ metallic = [0.50, 1.0] }", "{ metallic.r = [0.5, 1.0] }",
                "classes[1].boxes[0].metallic.r", "channel 'metallic' has no components")
_register_rules("vector_channel_without_a_component", "{ metallic = [0.50, 1.0] }",
                "{ emissive = [0.5, 1.0] }", "classes[1].boxes[0].emissive",
                "'emissive' is a 3-component channel; name one component, e.g. emissive.r")


@case("rules")
def channel_the_profile_cannot_decode(s: Space) -> list[Run]:
    path = s.text_copy(RULES, "rules.toml", "{ metallic = [0.50, 1.0] }", "{ emissive.r = [0.5, 1.0] }")
    return _bad(s.evaluate(rules=path), "profile unreal-gbuffer does not decode channel 'emissive'",
                "it decodes: normal, per_object")


@case("rules")
def channel_the_profile_cannot_decode_names_the_rules_file(s: Space) -> list[Run]:
    path = s.text_copy(RULES, "rules.toml", "{ metallic = [0.50, 1.0] }", "{ emissive.r = [0.5, 1.0] }")
    return _bad(s.evaluate(rules=path), str(path), "classes[1].boxes[0].emissive.r")
_register_rules("boxes_not_a_list", "boxes = [\n  { metallic = [0.50, 1.0] },\n]", 'boxes = "metal"',
                "classes[1].boxes: expected array, found string 'metal'")
_register_rules("truth_for_an_unknown_class", "metal = [3]", "metall = [3]",
                "ground_truth.classes.metall: not a class of this file (did you mean 'metal'?)")
_register_rules("truth_value_in_two_classes", "metal = [3]", "metal = [3, 4]",
                "ground_truth.classes.crate: value 4 already belongs to class 'metal'")


@case("rules")
def huge_box_count(s: Space) -> list[Run]:
    # 100 000 boxes: refused with the limit, or run in bounded time; this asks for the refusal.
    box = "  { metallic = [0.50, 1.0] },\n"
    path = s.text_copy(RULES, "rules.toml", "boxes = [\n  { metallic = [0.50, 1.0] },\n]",
                       "boxes = [\n" + box * 100_000 + "]")
    return _bad(s.evaluate(rules=path), str(path), "classes[1].boxes", "more than 4096 boxes in all",
                "100000 boxes here, 100001 with the classes before")


@case("rules")
def rules_deeply_nested(s: Space) -> list[Run]:
    path = s.text_copy(RULES, "rules.toml", "{ metallic = [0.50, 1.0] }",
                       "{ metallic = " + "[" * 5000 + "]" * 5000 + " }")
    return _bad(s.evaluate(rules=path), str(path), "rules file nests arrays or tables too deeply")


@case("rules")
def rules_deeply_nested_inline_tables(s: Space) -> list[Run]:
    path = s.text_copy(RULES, "rules.toml", "{ metallic = [0.50, 1.0] }", "{ a = " * 3000 + "1" + " }" * 3000)
    return _bad(s.evaluate(rules=path), str(path), "rules file nests arrays or tables too deeply")


@case("rules")
def rules_with_an_invalid_byte_in_a_comment(s: Space) -> list[Run]:
    path = s.tmp / "rules.toml"
    path.write_bytes(RULES.read_bytes().replace(b"# Rules", b"# Rules \xff\xfe", 1))
    return _bad(s.evaluate(rules=path), str(path), "not UTF-8", r"b'\xff'")


@case("rules")
def rules_that_are_an_image(s: Space) -> list[Run]:
    path = s.tmp / "rules.toml"
    path.write_bytes((GBUFFER / BROKEN / "GBufferB.png").read_bytes())
    return _bad(s.evaluate(rules=path), str(path), "not UTF-8")


@case("rules")
def rules_empty_file(s: Space) -> list[Run]:
    path = s.tmp / "rules.toml"
    path.write_text("")
    return _bad(s.evaluate(rules=path), str(path), "classes: required key is missing")


@case("rules")
def rules_with_a_nul_byte(s: Space) -> list[Run]:
    path = s.tmp / "rules.toml"
    path.write_bytes(RULES.read_bytes().replace(b'"foliage"', b'"fol\x00iage"', 1))
    return _bad(s.evaluate(rules=path), str(path), "not valid TOML")


# ------------------------------------------------------------ folders


def _root_reads_everything() -> str | None:
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        return "running as root: chmod cannot make a file unreadable"
    return None


@case("folders")
def thousands_of_unrelated_files(s: Space) -> list[Run]:
    for i in range(3000):
        (s.cap / f"notes_{i:04d}.txt").write_bytes(b"")
    junk = s.cap / BROKEN / "extra"
    junk.mkdir()
    for i in range(500):
        (junk / f"GBufferB_{i}.png").write_bytes(b"")
    return _ok(_timing_free(s.evaluate()), same_as=_timing_free(s.evaluate(s.pristine("unreal-gbuffer"))))


@case("folders")
def symlink_loops(s: Space) -> list[Run]:
    (s.cap / "loop").symlink_to(s.cap / "loop")
    (s.cap / "frame0000" / "GBufferD.png").symlink_to(s.cap / "frame0000" / "GBufferD.png")
    (s.cap / "up").symlink_to(s.cap)
    (s.cap / "frame0000" / "again").symlink_to(s.cap / "frame0000")
    return _ok(_timing_free(s.evaluate()), same_as=_timing_free(s.evaluate(s.pristine("unreal-gbuffer"))))


@case("folders")
def needed_target_is_a_symlink_loop(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferB.png"
    path.unlink()
    path.symlink_to(path)
    return _fail_frame(s.evaluate(), BROKEN, str(path), "a symlink loop")


@case("folders")
def needed_target_is_a_dangling_symlink(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferB.png"
    path.unlink()
    path.symlink_to(s.cap / BROKEN / "gone.png")
    return _fail_frame(s.evaluate(), BROKEN, str(path),
                       f"a symlink to {s.cap / BROKEN / 'gone.png'}, which does not exist")


@case("folders", skip=_root_reads_everything)
def unreadable_target(s: Space) -> list[Run]:
    path = s.cap / BROKEN / "GBufferB.png"
    path.chmod(0)
    return _fail_frame(s.evaluate(), BROKEN, str(path), "permission denied")


@case("folders", skip=_root_reads_everything)
def unreadable_frame_folder(s: Space) -> list[Run]:
    folder = s.cap / BROKEN
    folder.chmod(0)
    return _ok(s.evaluate())


@case("folders")
def names_with_spaces_and_non_ascii(s: Space) -> list[Run]:
    cap = s.tmp / "Aufnahme Straße ü 東京"
    cap.mkdir()
    for old, new in zip(FRAMES, ("shot 01", "Bild ä 02", "кадр 03"), strict=True):
        shutil.copytree(GBUFFER / old, cap / new)
    args, _ = s.decode(cap, name="Ausgabe ö")
    return [Run(args, ExitCode.OK, stdout=()),
            Run(_timing_free(s.evaluate(cap)), ExitCode.OK,
                stdout=tuple(json.dumps(n) for n in ("shot 01", "Bild ä 02", "кадр 03")))]


@case("folders")
def flat_names_with_spaces_and_non_ascii(s: Space) -> list[Run]:
    cap = s.tmp / "viz ü"
    cap.mkdir()
    for path in BUFFERVIZ.iterdir():
        shutil.copy(path, cap / path.name.replace("HighresScreenshot", "Écran n° "))
    return _ok(s.decode(cap, profile="unreal-bufferviz", name="out é")[0])
