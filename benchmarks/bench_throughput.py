"""Frames per second on this machine: one process with all numba threads, N processes with one
thread each, and a naive single-process numpy pipeline, side by side; plus peak memory per frame.

Run as ``python benchmarks/bench_throughput.py [--folder DIR]`` after (or instead of)
bench_end_to_end.py, which writes the same 1080p frames. Each layout runs in fresh
subprocesses so thread settings and peak RSS are their own; RSS is compared with the
decoded size of the targets the rules need (float32 per stored channel).
"""


from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"

# Peak RSS is read from VmHWM, the high-water mark of this process's own address space:
# getrusage's ru_maxrss survives exec and so can report the parent's peak (a parent that
# just rendered the frames) instead of the worker's.
WORKER = r"""
import json, resource, sys, time
def peak_kb():
    try:
        with open("/proc/self/status") as fh:
            return next(int(l.split()[1]) for l in fh if l.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
sys.path.insert(0, {root!r})
from gbuftools.pipeline import open_capture, score_frame, warm_up
from gbuftools.rules import load_rules
from gbuftools.profiles import load_profile
rules = load_rules({rules!r})
cap = open_capture({folder!r}, load_profile("unreal-gbuffer"), channels=[*rules.channels, "stencil"])
frames = [f for i, f in enumerate(cap.frames) if i % {stride} == {offset}] * {repeat}
warm_up()
base = peak_kb()
t0 = time.perf_counter()
for f in frames:
    score_frame(cap, f, rules)
print(json.dumps({{"seconds": time.perf_counter() - t0, "frames": len(frames),
                  "peak_kb": peak_kb(), "base_kb": base,
                  "targets": cap.targets}}))
"""


def run(folder: pathlib.Path, processes: int, threads: int, repeat: int) -> dict[str, float]:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), GBUFTOOLS_IO_THREADS=str(threads))
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", WORKER.format(root=str(ROOT), rules=str(RULES),
                                                                 folder=str(folder), stride=processes,
                                                                 offset=k, repeat=repeat)],
                              stdout=subprocess.PIPE, env=env, text=True) for k in range(processes)]
    outs = [json.loads(p.communicate()[0]) for p in procs]
    wall = time.perf_counter() - t0
    frames = sum(o["frames"] for o in outs)
    busy = max(o["seconds"] for o in outs)
    return {"fps": frames / busy, "wall": wall, "peak_mb": max(o["peak_kb"] for o in outs) / 1024,
            "frame_mb": max(o["peak_kb"] - o["base_kb"] for o in outs) / 1024, "targets": outs[0]["targets"]}


def naive_fps(folder: pathlib.Path, repeat: int) -> float:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_end_to_end import naive

    from gbuftools.rules import load_rules

    rules = load_rules(RULES)
    frames = sorted({p.name.split("_")[0] for p in folder.glob("f*_GBufferB.exr")}) * repeat
    t0 = time.perf_counter()
    for frame in frames:
        naive(folder, frame, rules)
    return len(frames) / (time.perf_counter() - t0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--folder", type=pathlib.Path, default=None)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    base = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-e2e-"))
    folder = base / "ZIP"
    if not folder.is_dir():
        sys.path.insert(0, str(ROOT / "benchmarks"))
        import OpenEXR
        from bench_end_to_end import write_frames

        write_frames(folder, 4, OpenEXR.ZIP_COMPRESSION)
    cores = os.cpu_count() or 1
    one = run(folder, 1, cores, args.repeat)
    many = run(folder, cores, 1, args.repeat)
    naive = naive_fps(folder, args.repeat)
    # Decoded size of what the rules need: float32 per stored channel of the targets read.
    decoded_mb = 1920 * 1080 * 4 * (4 + 1 + 1) / 2**20
    print(f"1920x1080 ZIP Unreal frames, rules {RULES.name}, {cores} cores")
    print(f"{'layout':>28} {'frames/s':>9} {'x naive':>8} {'peak RSS MB':>12} {'frame MB':>9}")
    for label, r in ((f"1 process x {cores} threads", one), (f"{cores} processes x 1 thread", many)):
        print(f"{label:>28} {r['fps']:>9.2f} {r['fps'] / naive:>8.2f} {r['peak_mb']:>12.0f} "
              f"{r['frame_mb']:>9.0f}")
    print(f"{'naive numpy, 1 process':>28} {naive:>9.2f} {1.0:>8.2f}")
    print(f"decoded size of the targets read ({', '.join(one['targets'])}): {decoded_mb:.0f} MB; "
          "peak RSS includes the interpreter, numpy, numba and OpenEXR; frame MB is the peak "
          "above the process after warm-up")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
