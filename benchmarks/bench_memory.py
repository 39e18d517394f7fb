"""Peak memory of scoring one frame, at 1080p and 4K, against the decoded size of the targets it reads.

Run as ``python benchmarks/bench_memory.py [--folder DIR]``. It writes ZIP Unreal frames at
1920x1080 and 3840x2160 (the 1080p synthetic render repeated per pixel), then scores them in
a fresh process each and prints the peak RSS that a frame adds above the warmed-up process
(interpreter, numpy, numba, OpenEXR), and its ratio to the decoded float32 size of the targets
read (issue 4 asks for under 3x). The whole-process peak is printed too.
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile

import OpenEXR
from bench_end_to_end import write_frames
from bench_throughput import run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--folder", type=pathlib.Path, default=None)
    args = parser.parse_args()
    base = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-mem-"))
    print(f"{'size':>10} {'decoded MB':>11} {'frame MB':>9} {'ratio':>6} {'process peak MB':>16}")
    for label, scale in (("1920x1080", 1), ("3840x2160", 2)):
        folder = base / f"ZIP-x{scale}"
        if not folder.is_dir():
            write_frames(folder, 1, OpenEXR.ZIP_COMPRESSION, scale=scale)
        r = run(folder, 1, 2, 1)
        # float32 per stored channel of the targets read: GBufferB (4), SceneDepth (1), CustomStencil (1).
        decoded = 1920 * scale * 1080 * scale * 4 * (4 + 1 + 1) / 2**20
        print(f"{label:>10} {decoded:>11.0f} {r['frame_mb']:>9.0f} {r['frame_mb'] / decoded:>6.2f} "
              f"{r['peak_mb']:>16.0f}")
    print(f"targets read: {', '.join(r['targets'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
