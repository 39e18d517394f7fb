"""gbuf fit on 10 frames at 1920x1080: seconds, pixels sampled and peak memory, against one evaluate pass.

Run as ``python benchmarks/bench_fit.py [--folder DIR] [--frames 10]``. The overlap scene is
rendered once (supersample 1, about a minute) into DIR (default: a folder under the system
temp dir, reused by later runs). The fit and a plain ``evaluate_dir`` over the same frames
each run in a fresh subprocess, so peak RSS (VmHWM) is their own; the ratio says what a fit
costs in units of one read-decode-classify pass over the capture.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

from _common import ROOT

WORKER = r"""
import json, sys, time, tracemalloc
def peak_kb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return -1
mode, folder = sys.argv[1], sys.argv[2]
import gbuftools
from gbuftools.fit import fit_rules
from gbuftools.fit.scenes import SCENE_CLASSES
from gbuftools.pipeline import evaluate_dir, warm_up
from gbuftools.rules import load_rules
warm_up()
import sklearn.tree  # imported before timing: a one-off per process
base_kb = peak_kb()
tracemalloc.start()
t0 = time.perf_counter()
if mode == "fit":
    r = fit_rules(folder, profile="unreal-gbuffer", classes=SCENE_CLASSES, gt="stencil", holdout=0.2)
    extra = {"sampled": sum(v["sampled"] for v in r.samples.values()),
             "pixels": sum(v["pixels"] for v in r.samples.values()), "stages": dict(r.seconds),
             "held_out_foliage_iou": r.scores["held_out"].iou(1),
             "frames": len(r.train_frames) + len(r.held_out_frames)}
else:
    rep = evaluate_dir(folder, profile="unreal-gbuffer", rules=load_rules(sys.argv[3]))
    extra = {"frames": len(rep.frames)}
seconds = time.perf_counter() - t0
_, traced = tracemalloc.get_traced_memory()
print(json.dumps({"seconds": seconds, "peak_rss_mb": peak_kb() / 1024, "rss_before_mb": base_kb / 1024,
                  "traced_peak_mb": traced / 2**20, **extra}))
"""


def _run(*args: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", WORKER, *args], capture_output=True, text=True, check=True,
                          cwd=ROOT)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--folder", type=pathlib.Path,
                        default=pathlib.Path(tempfile.gettempdir()) / "gbuf-bench-fit-1080p")
    parser.add_argument("--frames", type=int, default=10)
    args = parser.parse_args()
    frames = tuple(range(0, 5 * args.frames, 5))
    capture = args.folder / "unreal-gbuffer"
    if not capture.is_dir() or len([p for p in capture.iterdir() if p.is_dir()]) != len(frames):
        t0 = time.perf_counter()
        from gbuftools.fit.scenes import write_overlap_capture

        write_overlap_capture(capture, frames=frames, width=1920, height=1080, supersample=1)
        print(f"rendered {len(frames)} frames at 1920x1080 into {capture} in {time.perf_counter() - t0:.1f} s")
    fit = _run("fit", str(capture))
    rules = ROOT / "examples" / "rules" / "sample_scene.toml"
    evaluate = _run("evaluate", str(capture), str(rules))
    print(f"capture: {capture} ({fit['frames']} frames of 1920x1080)")
    print(f"gbuf fit:      {fit['seconds']:.2f} s (sample {fit['stages']['sample']:.2f}, fit "
          f"{fit['stages']['fit']:.2f}, score {fit['stages']['score']:.2f}); {fit['sampled']} pixels sampled of "
          f"{fit['pixels']} in the training frames; peak RSS {fit['peak_rss_mb']:.0f} MB "
          f"({fit['rss_before_mb']:.0f} MB after imports), Python/numpy allocations peak "
          f"{fit['traced_peak_mb']:.0f} MB")
    print(f"gbuf evaluate: {evaluate['seconds']:.2f} s over the same frames; peak RSS "
          f"{evaluate['peak_rss_mb']:.0f} MB, allocations peak {evaluate['traced_peak_mb']:.0f} MB")
    print(f"fit / evaluate: {fit['seconds'] / evaluate['seconds']:.2f}x; held-out foliage IoU "
          f"{fit['held_out_foliage_iou']:.3f}")


if __name__ == "__main__":
    main()
