"""A long capture through the CLI: frames per second with --jobs 1 and --jobs 2, peak memory, and the
ratio to bare EXR reads of the same files, in one run.

Run as ``python benchmarks/bench_scale.py [--frames 200] [--folder DIR]``. It renders 3 distinct
1920x1080 Unreal frames (ZIP; the same writer as bench_end_to_end.py) and links them under
``--frames`` frame names, so the files are real and distinct to the reader while the page cache
stays warm, then times, each in a fresh process:
- the bare read: OpenEXR reading every file ``gbuf evaluate`` opens, with the same thread policy;
- ``gbuf evaluate --jobs 1`` and ``--jobs 2`` (start-up included), checking both give one report.
Peak memory is the largest resident set of any one process of the run (getrusage of children).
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
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
TARGETS = ("GBufferB", "SceneDepth", "CustomStencil")

BARE = r"""
import pathlib, sys
import OpenEXR
from gbuftools.io.exr import _global_pool, _threads_for, io_threads
_global_pool(io_threads())
for p in sorted(pathlib.Path(sys.argv[1]).glob("*.exr")):
    if p.name.split("_", 1)[1][:-4] in {targets!r}:
        OpenEXR.File(str(p), separate_channels=True, num_threads=_threads_for(p)).parts[0].channels
"""

MEASURE = r"""
import resource, subprocess, sys, time
t = time.perf_counter()
done = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL)
print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, done.returncode)
"""


def build(folder: pathlib.Path, frames: int) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import OpenEXR
    from bench_end_to_end import write_frames

    source = folder.parent / "source"
    if not source.is_dir():
        write_frames(source, 3, OpenEXR.ZIP_COMPRESSION)
    folder.mkdir(parents=True)
    for i in range(frames):
        for target in ("GBufferA", "GBufferB", "GBufferC", "SceneDepth", "CustomStencil"):
            os.link(source / f"f{i % 3:03d}_{target}.exr", folder / f"f{i:04d}_{target}.exr")
    (folder / "camera.json").write_text('{"near": 10.0}')


def measure(cmd: list[str]) -> tuple[float, float]:
    out = subprocess.run([sys.executable, "-c", MEASURE, *cmd], capture_output=True, text=True, check=True)
    seconds, kb, rc = out.stdout.split()
    if rc not in ("0", "1"):
        raise SystemExit(f"{' '.join(cmd)} exited {rc}")
    return float(seconds), float(kb) / 1024


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--folder", type=pathlib.Path, default=None)
    args = parser.parse_args()
    base = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-scale-"))
    folder = base / f"x{args.frames}"
    if not folder.is_dir():
        build(folder, args.frames)
    gbuf = str(pathlib.Path(sys.executable).parent / "gbuf")
    bare, bare_mb = measure([sys.executable, "-c", BARE.format(targets=TARGETS), str(folder)])
    rows, reports = [], []
    for jobs in (1, 2):
        report = base / f"report-{jobs}.json"
        # --overwrite: a folder kept from an earlier run holds its report and manifest.
        seconds, mb = measure([gbuf, "-q", "evaluate", str(folder), "-p", "unreal-gbuffer", "-r", str(RULES),
                               "--jobs", str(jobs), "-o", str(report), "--overwrite"])
        rows.append((jobs, seconds, mb))
        doc = json.loads(report.read_text())
        reports.append([f["confusion"] for f in doc["frames"]])
    assert reports[0] == reports[1], "--jobs 1 and --jobs 2 scored differently"
    print(f"{args.frames} frames of 1920x1080 (ZIP), rules {RULES.name}, {os.cpu_count()} cores; each run a "
          "fresh process, start-up included")
    print(f"{'run':>24} {'seconds':>8} {'frames/s':>9} {'x bare read':>12} {'peak RSS MB':>12}")
    print(f"{'bare EXR reads':>24} {bare:>8.2f} {args.frames / bare:>9.2f} {1.0:>12.2f} {bare_mb:>12.0f}")
    for jobs, seconds, mb in rows:
        print(f"{f'gbuf evaluate --jobs {jobs}':>24} {seconds:>8.2f} {args.frames / seconds:>9.2f} "
              f"{seconds / bare:>12.2f} {mb:>12.0f}")
    print("the two evaluate runs gave the same per-frame confusions")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
