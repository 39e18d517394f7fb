"""Why gbuftools sets OMP_WAIT_POLICY=PASSIVE: kernel start-up after an idle gap, and a frame
end to end against its bare read, under each OpenMP wait policy, side by side in one run.

Run as ``python benchmarks/bench_wait_policy.py [--folder DIR]`` (DIR as for
bench_end_to_end.py, whose 1080p ZIP and uncompressed frames it reuses or writes). Each policy
runs in its own subprocess, since libgomp reads the variable once: PASSIVE (the gbuftools
default), libgomp's default spin-then-sleep (an empty value, which libgomp ignores with a
warning on stderr, discarded here) and ACTIVE (spin for ever). Between kernels a frame's files
are read, 10-40 ms in which the kernel threads have nothing to do.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]

WORKER = r"""
import json, pathlib, statistics, sys, time
import numpy as np
sys.path.insert(0, {root!r}); sys.path.insert(0, {bench!r})
import OpenEXR
from gbuftools.io.exr import _threads_for
from gbuftools.kernels._gather import and_keep
from gbuftools.pipeline import open_capture, score_frame, warm_up
from gbuftools.profiles import load_profile
from gbuftools.rules import load_rules
warm_up()
codes = np.zeros(1000, np.uint16); valid = np.ones(1000, bool); table = np.ones(65536, np.uint8)
marked = np.zeros(2, np.int64)
and_keep(valid, codes, table, marked)
launch = {{}}
for gap in (0.001, 0.01, 0.03, 0.1):
    times = []
    for _ in range(15):
        time.sleep(gap)
        t = time.perf_counter(); and_keep(valid, codes, table, marked); times.append(time.perf_counter() - t)
    launch[gap] = statistics.median(times)
rules = load_rules({rules!r}); profile = load_profile("unreal-gbuffer")
frames = {{}}
for kind in ("ZIP", "uncompressed"):
    cap = open_capture(pathlib.Path({folder!r}) / kind, profile, channels=[*rules.channels, "stencil"])
    bare, ours = [], []
    for _ in range(3):
        for f in cap.frames:
            paths = [str(f.files[t]) for t in cap.targets]
            t = time.perf_counter()
            for p in paths:
                OpenEXR.File(p, separate_channels=True, num_threads=_threads_for(pathlib.Path(p))).parts[0].channels
            bare.append(time.perf_counter() - t)
            t = time.perf_counter(); score_frame(cap, f, rules, boundary_tolerance=None)
            ours.append(time.perf_counter() - t)
    frames[kind] = (statistics.median(bare), statistics.median(ours))
print(json.dumps({{"launch": launch, "frames": frames}}))
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--folder", type=pathlib.Path, default=None)
    args = parser.parse_args()
    folder = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-wait-"))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import OpenEXR
    from bench_end_to_end import write_frames

    for label, compression in (("ZIP", OpenEXR.ZIP_COMPRESSION), ("uncompressed", OpenEXR.NO_COMPRESSION)):
        if not (folder / label).is_dir():
            write_frames(folder / label, 3, compression)
    script = WORKER.format(root=str(ROOT), bench=str(ROOT / "benchmarks"), folder=str(folder),
                           rules=str(ROOT / "examples" / "rules" / "sample_scene.toml"))
    print("medians; kernel start-up of a tiny parallel kernel after sleeping for the gap; "
          "frames: 1920x1080 Unreal, bare OpenEXR read vs gbuftools read+decode+classify+score")
    print(f"{'policy':>16} {'1 ms':>8} {'10 ms':>8} {'30 ms':>8} {'100 ms':>8}   "
          f"{'ZIP ratio':>9} {'uncompr. ratio':>14}")
    for label, value in (("PASSIVE", "PASSIVE"), ("libgomp default", ""), ("ACTIVE", "ACTIVE")):
        env = dict(os.environ, OMP_WAIT_POLICY=value)
        out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
        doc = json.loads(out.stdout.strip().splitlines()[-1])
        starts = " ".join(f"{1e3 * doc['launch'][str(g)]:>6.2f}ms" for g in (0.001, 0.01, 0.03, 0.1))
        ratios = {k: ours / bare for k, (bare, ours) in doc["frames"].items()}
        print(f"{label:>16} {starts}   {ratios['ZIP']:>9.2f} {ratios['uncompressed']:>14.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
