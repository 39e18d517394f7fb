"""End-to-end cost of a frame against the bare EXR read of the same files, side by side in one run.

Run as ``python benchmarks/bench_end_to_end.py [--frames N] [--folder DIR]``. It writes
1920x1080 Unreal G-buffer frames (GBufferA/B/C as RGBA half, SceneDepth and
CustomStencil as float) from the synthetic scene, ZIP-compressed and uncompressed,
then times per frame, medians over the frames:
- the bare read: OpenEXR reading the same files gbuftools opens, with the same threads
  (several for compressed files, one for uncompressed ones);
- gbuftools end to end (read, decode, classify, score) through the library: the confusion
  metrics (pixel accuracy, IoU, Dice, precision, recall), and also with the boundary F-score,
  which evaluate computes by default;
- a naive single-process numpy pipeline (all targets, numpy decode, numpy masks);
and prints the ratios; the "+n +bc" rows also read the normal and base colour (GBufferA and C,
what a dataset export or a decode reads besides the rules' channels). Absolute times vary on
shared machines; ratios are measured in one run.

The synthetic scene's materials vary smoothly, so its targets compress far better than a real
capture's (the "MB on disk" column, against 16.6 MB per uncompressed RGBA half target), which
makes the bare read cheap and the ratio harsh. The "textured" rows add to every geometry pixel's
roughness, base colour and normal a grain of up to +-2 stored codes (8-bit, sRGB-encoded for the
base colour, and 10-bit for the normal), the detail a material texture sampled at about a texel
per pixel carries; metallic, specular and the ids stay flat, as they mostly are in real captures.
"""


from __future__ import annotations

import argparse
import pathlib
import statistics
import tempfile

import numpy as np
import OpenEXR
from _common import ROOT, side_by_side_ms

from gbuftools.encode import encode
from gbuftools.io.exr import _threads_for
from gbuftools.pipeline import open_capture, score_frame, warm_up
from gbuftools.profiles import load_profile
from gbuftools.profiles.ops import OPS
from gbuftools.rules import load_rules
from gbuftools.sample_dumps import scene_channels
from gbuftools.synthetic import render_scene

RULES = ROOT / "examples" / "rules" / "sample_scene.toml"


def textured(channels: dict[str, np.ndarray], seed: int) -> dict[str, np.ndarray]:
    """The channels with per-pixel texture grain on geometry: roughness and base colour moved by
    up to 2 of their stored 8-bit codes (base colour's sRGB codes, so dark colours move as little
    as bright ones), the normal by up to 2 of its 10-bit codes (then renormalised)."""
    rng = np.random.default_rng(seed)
    out = dict(channels)
    geometry = channels["shading_model"] != 0
    srgb = OPS["srgb_to_linear"]
    for name in ("roughness", "base_color"):
        v = channels[name]
        stored = srgb.encode(v, {}) if name == "base_color" else v
        step = rng.integers(-2, 3, v.shape).astype(np.float32) / 255
        grain = np.where(geometry if v.ndim == 2 else geometry[..., None], step, 0)
        moved = np.clip(stored + grain, 0, 1)
        out[name] = (srgb.decode(moved, {}) if name == "base_color" else moved).astype(v.dtype)
    normal = channels["normal"]
    moved = normal[geometry] + rng.integers(-2, 3, (int(geometry.sum()), 3)) / 511.5
    out["normal"] = normal.copy()
    out["normal"][geometry] = moved / np.linalg.norm(moved, axis=-1, keepdims=True)
    return out


def write_frames(folder: pathlib.Path, n: int, compression: OpenEXR.Compression, *, scale: int = 1,
                 grain: bool = False) -> None:
    """``n`` Unreal frames of 1920x1080 times ``scale`` (a 1080p render repeated per pixel), with
    :func:`textured`'s grain when ``grain``."""
    profile = load_profile("unreal-gbuffer")
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        frame = render_scene(1920, 1080, frame_index=i * 7, supersample=1)
        channels = {k: np.repeat(np.repeat(v, scale, 0), scale, 1) for k, v in scene_channels(frame).items()}
        if grain:
            channels = textured(channels, seed=i)
        stored = encode(profile, channels, camera={"near": 10.0})
        for target, comps in stored.items():
            dtype = np.float32 if target in ("SceneDepth", "CustomStencil") else np.float16
            OpenEXR.File({"compression": compression, "type": OpenEXR.scanlineimage},
                         {c: a.astype(dtype) for c, a in comps.items()}).write(
                str(folder / f"f{i:03d}_{target}.exr"))
    (folder / "camera.json").write_text('{"near": 10.0}')


def naive(folder: pathlib.Path, frame: str, rules) -> None:
    """What a first script does: read every target, decode everything in numpy, mask in numpy."""
    data = {}
    for target in ("GBufferA", "GBufferB", "GBufferC", "SceneDepth", "CustomStencil"):
        f = OpenEXR.File(str(folder / f"{frame}_{target}.exr"), separate_channels=True)
        data[target] = {k: v.pixels.astype(np.float32) for k, v in f.parts[0].channels.items()}
    b = data["GBufferB"]
    chan = {"metallic": np.round(b["R"] * 255) / 255, "specular": np.round(b["G"] * 255) / 255,
            "roughness": np.round(b["B"] * 255) / 255}
    a = data["GBufferA"]
    n = np.stack([a["R"], a["G"], a["B"]], -1) * 2 - 1
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    c = data["GBufferC"]
    np.where(np.stack([c["R"], c["G"], c["B"]], -1) <= 0.04045, 0, 1)
    stencil = np.round(data["CustomStencil"]["R"] * 255).astype(np.int64)
    pred = np.zeros(stencil.shape, np.int64)
    for k, cls in enumerate(rules.classes, 1):
        for box in cls.boxes:
            m = pred == 0
            for ref, lo, hi in box.bounds:
                m &= (chan[ref] >= lo) & (chan[ref] <= hi)
            pred[m] = k
    truth = np.zeros_like(stencil)
    for name, values in rules.ground_truth.values:
        truth[np.isin(stencil, values)] = [c.name for c in rules.classes].index(name) + 1
    np.bincount(truth.ravel() * 4 + pred.ravel(), minlength=16)




def read_extra(scored: tuple, extra: tuple[str, ...]) -> None:
    """Read the channels a job asks for beside the rules' (a dataset's base colour, its normals)."""
    for name in extra:
        scored[0].channels[name]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--folder", type=pathlib.Path, default=None)
    args = parser.parse_args()
    rules = load_rules(RULES)
    profile = load_profile("unreal-gbuffer")
    warm_up()
    base = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-e2e-"))
    print(f"1920x1080 Unreal frames, rules {rules.id}; medians over {args.frames} frames x {args.reps}")
    print(f"{'files':>18} {'bare read ms':>13} {'gbuftools ms':>13} {'ratio':>7} {'+ boundary F':>13} "
          f"{'ratio':>7} {'naive ms':>9} {'naive/gbuf':>11} {'MB on disk':>11}")
    both = ("normal", "base_color")
    zip_, none = OpenEXR.ZIP_COMPRESSION, OpenEXR.NO_COMPRESSION
    runs = [("ZIP", zip_, (), False), ("uncompressed", none, (), False),
            ("ZIP +n +bc", zip_, both, False), ("unc. +n +bc", none, both, False),
            ("ZIP textured", zip_, (), True), ("ZIP textured +n +bc", zip_, both, True)]
    for label, compression, extra, grain in runs:
        folder = base / (("ZIP" if compression == zip_ else "uncompressed") + ("-textured" if grain else ""))
        if not folder.is_dir():
            write_frames(folder, args.frames, compression, grain=grain)
        capture = open_capture(folder, profile, channels=[*rules.channels, "stencil", *extra])
        needed = capture.targets
        on_disk = sum(capture.frames[0].files[t].stat().st_size for t in needed) / 1e6
        per_frame = []
        for frame in capture.frames:
            paths = [str(frame.files[t]) for t in needed]
            # The same reader with the same thread policy gbuftools applies to each file; the four
            # are timed in turns, so that a slow spell of a shared machine falls on all of them.
            per_frame.append(side_by_side_ms([
                lambda: [OpenEXR.File(p, separate_channels=True, num_threads=_threads_for(
                    pathlib.Path(p))).parts[0].channels for p in paths],
                lambda: read_extra(score_frame(capture, frame, rules, boundary_tolerance=None), extra),
                lambda: read_extra(score_frame(capture, frame, rules), extra),
                lambda: naive(folder, frame.frame_id, rules)], args.reps))
        b, o, f, s = (statistics.median(v) for v in zip(*per_frame, strict=True))
        print(f"{label:>18} {b:>13.1f} {o:>13.1f} {o / b:>7.2f} {f:>13.1f} {f / b:>7.2f} {s:>9.1f} {s / o:>11.2f} "
              f"{on_disk:>11.1f}")
        print(f"{'':>18} targets opened: {', '.join(needed)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
