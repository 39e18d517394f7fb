"""A long capture through the CLI: frames per second with --jobs 1 and --jobs 2, peak memory, and the
ratio to bare EXR reads of the same files, in one run.

Run as ``python benchmarks/bench_scale.py [--frames 200] [--folder DIR]``. It renders 3 distinct
1920x1080 Unreal frames (ZIP; the same writer as bench_end_to_end.py) and links them under
``--frames`` frame names, so the files are real and distinct to the reader while the page cache
stays warm, then times, each in a fresh process:
- the bare read: OpenEXR reading every file ``gbuf evaluate`` opens, with the same thread policy;
- ``gbuf evaluate --jobs 1`` and ``--jobs 2`` (start-up included), checking both give one report.
Peak memory is the largest resident set of any one process of the run (getrusage of children).
Each command also runs on a one-frame capture of the same files, so that the last columns give
what a frame costs after start-up, (seconds on N frames - seconds on 1) / (N - 1), and its ratio
to the bare read's: read, decode, classify and score without the fixed cost of a process
(imports, loading the cached kernels), which bench_startup.py measures.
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
    if args.frames < 2:
        parser.error("--frames: at least 2, so that a frame after start-up can be timed")
    base = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-scale-"))
    folder, one = base / f"x{args.frames}", base / "x1"
    for path, n in ((folder, args.frames), (one, 1)):
        if not path.is_dir():
            build(path, n)
    gbuf = str(pathlib.Path(sys.executable).parent / "gbuf")

    def bare_read(path: pathlib.Path) -> tuple[float, float]:
        return measure([sys.executable, "-c", BARE.format(targets=TARGETS), str(path)])

    def evaluate(path: pathlib.Path, jobs: int, report: pathlib.Path) -> tuple[float, float]:
        # --overwrite: a folder kept from an earlier run holds its report and manifest.
        return measure([gbuf, "-q", "evaluate", str(path), "-p", "unreal-gbuffer", "-r", str(RULES),
                        "--jobs", str(jobs), "-o", str(report), "--overwrite"])

    (bare, bare_mb), (bare_one, _) = bare_read(folder), bare_read(one)
    rows, reports = [], []
    for jobs in (1, 2):
        report = base / f"report-{jobs}.json"
        seconds, mb = evaluate(folder, jobs, report)
        alone, _ = evaluate(one, jobs, base / f"report-{jobs}-one.json")
        rows.append((jobs, seconds, mb, alone))
        doc = json.loads(report.read_text())
        reports.append([f["confusion"] for f in doc["frames"]])
    assert reports[0] == reports[1], "--jobs 1 and --jobs 2 scored differently"
    per_bare = (bare - bare_one) / (args.frames - 1)
    print(f"{args.frames} frames of 1920x1080 (ZIP), rules {RULES.name}, {os.cpu_count()} cores; each run a "
          "fresh process, start-up included; per frame after start-up from the same command on 1 frame")
    print(f"{'run':>24} {'seconds':>8} {'frames/s':>9} {'x bare read':>12} {'peak RSS MB':>12} "
          f"{'1 frame s':>10} {'ms/frame after':>15} {'x bare read':>12}")
    print(f"{'bare EXR reads':>24} {bare:>8.2f} {args.frames / bare:>9.2f} {1.0:>12.2f} {bare_mb:>12.0f} "
          f"{bare_one:>10.2f} {1000 * per_bare:>15.1f} {1.0:>12.2f}")
    for jobs, seconds, mb, alone in rows:
        per = (seconds - alone) / (args.frames - 1)
        print(f"{f'gbuf evaluate --jobs {jobs}':>24} {seconds:>8.2f} {args.frames / seconds:>9.2f} "
              f"{seconds / bare:>12.2f} {mb:>12.0f} {alone:>10.2f} {1000 * per:>15.1f} {per / per_bare:>12.2f}")
    print("the two evaluate runs gave the same per-frame confusions")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
