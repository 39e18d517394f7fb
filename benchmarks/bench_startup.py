"""Start-up of a short ``gbuf evaluate`` run: with numba's probe for SciPy's BLAS skipped (what
``gbuf`` does) and with it, side by side in one run, and what the probe costs on its own.

Run as ``python benchmarks/bench_startup.py [--runs 7]``. Each run is a fresh process
evaluating the first frame of ``sample_dumps/unreal-gbuffer``, so start-up (imports, numba
loading the cached kernels, the first frame's tables) is nearly all of it: what a CI job on a
few frames pays. The two settings alternate run by run, so a slow spell of a shared machine
falls on both; medians are printed. ``GBUFTOOLS_NUMBA_BLAS=1`` keeps numba's default probe.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
PROBE = "import time; t = time.perf_counter(); import scipy.linalg; print(time.perf_counter() - t)"


def run(capture: pathlib.Path, blas: str) -> float:
    env = dict(os.environ, GBUFTOOLS_NUMBA_BLAS=blas)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gbuftools", "evaluate", str(capture), "-p", "unreal-gbuffer",
                    "-r", str(RULES), "--jobs", "1"], env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="gbuf-startup-") as tmp:
        capture = pathlib.Path(tmp) / "one"
        shutil.copytree(ROOT / "sample_dumps" / "unreal-gbuffer" / "frame0000", capture / "frame0000")
        run(capture, "0")  # the kernel cache, warm for both
        skipped, probed, scipy = [], [], []
        for _ in range(args.runs):
            skipped.append(run(capture, "0"))
            probed.append(run(capture, "1"))
            scipy.append(float(subprocess.run([sys.executable, "-c", PROBE], check=True, capture_output=True,
                                              text=True).stdout))
    a, b, c = (statistics.median(v) for v in (skipped, probed, scipy))
    print(f"gbuf evaluate, 1 frame of sample_dumps/unreal-gbuffer, medians of {args.runs} fresh processes each")
    print(f"{'probe for BLAS skipped (gbuf)':>32} {a:7.3f} s")
    print(f"{'numba default (probe)':>32} {b:7.3f} s   saved {b - a:6.3f} s ({(b - a) / b:5.1%})")
    print(f"{'import scipy.linalg alone':>32} {c:7.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
