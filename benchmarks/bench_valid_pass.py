"""Validity tested in the table kernel's pass against the mask computed at decode, side by side.

Run as ``python benchmarks/bench_valid_pass.py [--frames N] [--reps R] [--folder DIR]``. On
bench_end_to_end.py's 1920x1080 Unreal ZIP frames it times per frame, medians over the frames,
in turns:
- the bare read of the files a scoring run opens (the same reader and threads);
- read, decode, coded truth and classify+score with ``defer_valid=True`` (what ``score_frame``
  does): the shading-model and depth tests run inside the table kernel's pass;
- the same with the mask made at decode (two passes, ``kernels.and_keep`` and
  ``kernels.interval_keep``, then read back by the kernel);
and prints both ratios to the bare read and the milliseconds the pass saves. Both give the same
labels and confusion, which the script checks.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import tempfile

import numpy as np
import OpenEXR
from _common import ROOT, side_by_side_ms
from bench_end_to_end import write_frames

from gbuftools.classify import classify, coded_truth
from gbuftools.io.exr import _threads_for
from gbuftools.pipeline import open_capture, rules_channels, warm_up
from gbuftools.profiles import load_profile
from gbuftools.rules import load_rules

RULES = ROOT / "examples" / "rules" / "sample_scene.toml"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--reps", type=int, default=7)
    parser.add_argument("--folder", type=pathlib.Path, default=None)
    args = parser.parse_args()
    rules = load_rules(RULES)
    warm_up()
    folder = (args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-valid-"))) / "ZIP"
    if not folder.is_dir():
        write_frames(folder, args.frames, OpenEXR.ZIP_COMPRESSION)
    capture = open_capture(folder, load_profile("unreal-gbuffer"), channels=rules_channels(rules, gt_dir=None))

    def scored(frame: object, defer: bool) -> tuple[np.ndarray, np.ndarray]:
        decoded = capture.read(frame, defer_valid=defer)
        labels, confusion = classify(decoded, rules, truth=coded_truth(decoded, rules))
        assert confusion is not None
        return labels.labels, confusion.counts

    per_frame = []
    for frame in capture.frames[:args.frames]:
        a, b = scored(frame, True), scored(frame, False)
        if not (np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])):
            raise SystemExit(f"frame {frame.frame_id}: the two ways gave different labels or scores")
        paths = [str(frame.files[t]) for t in capture.targets]
        per_frame.append(side_by_side_ms([
            lambda: [OpenEXR.File(p, separate_channels=True, num_threads=_threads_for(
                pathlib.Path(p))).parts[0].channels for p in paths],
            lambda: scored(frame, True),
            lambda: scored(frame, False)], args.reps))
    bare, in_pass, at_decode = (statistics.median(v) for v in zip(*per_frame, strict=True))
    print(f"1920x1080 Unreal ZIP frames, rules {rules.id}; medians over {len(per_frame)} frames x {args.reps}; "
          f"targets {', '.join(capture.targets)}")
    print(f"{'':>24} {'ms':>7} {'ratio to bare read':>19}")
    print(f"{'bare read':>24} {bare:>7.2f}")
    print(f"{'validity in the pass':>24} {in_pass:>7.2f} {in_pass / bare:>19.3f}")
    print(f"{'validity at decode':>24} {at_decode:>7.2f} {at_decode / bare:>19.3f}")
    print(f"saved by the pass: {at_decode - in_pass:.2f} ms a frame; labels and confusion identical")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
