"""What `gbuf segment` pays per frame after classifying: the preview overlay and the two PNG writes.

Run as ``python benchmarks/bench_write.py [--folder DIR] [--reps N]``. On the 1920x1080 frames of
bench_end_to_end.py (flat and textured, ZIP), side by side in one run, it times:
- the preview overlay, gbuftools' step-table kernel against the per-pixel numpy formula it
  reproduces byte for byte (tests/reference.py's ``blend_reference``);
- writing the 16-bit label map and the preview as PNG with gbuftools' settings
  (``gbuftools.io.oiio.PNG_SETTINGS``) and with OpenImageIO's defaults (zlib level 6, adaptive
  filters), with the files' sizes;
and prints the frame's bare read of the targets it needs for scale.
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile

import numpy as np
import OpenEXR
import OpenImageIO as oiio
from _common import median_seconds, reference, side_by_side_ms
from bench_end_to_end import RULES, write_frames

from gbuftools.classify import classify
from gbuftools.io import write_image
from gbuftools.io.exr import _threads_for
from gbuftools.io.oiio import PNG_SETTINGS
from gbuftools.overlay import blend
from gbuftools.pipeline import open_capture, warm_up
from gbuftools.profiles import load_profile
from gbuftools.rules import load_rules

blend_reference = reference().blend_reference


def write_default(path: pathlib.Path, pixels: np.ndarray) -> None:
    """A PNG write with OpenImageIO's default settings: what write_image did before PNG_SETTINGS."""
    arr = pixels[..., None] if pixels.ndim == 2 else pixels
    h, w, c = arr.shape
    spec = oiio.ImageSpec(w, h, c, oiio.UINT16 if pixels.dtype == np.uint16 else oiio.UINT8)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_image(np.ascontiguousarray(arr))
    out.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--folder", type=pathlib.Path, default=None)
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    rules = load_rules(RULES)
    classes = [(c.id, c.color) for c in rules.classes]
    warm_up()
    base = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-write-"))
    out = pathlib.Path(tempfile.mkdtemp(prefix="gbuf-write-out-"))
    print(f"1920x1080 Unreal frames, rules {rules.id}; medians over {args.reps} rounds")
    print(f"{'frames':>9} {'bare read ms':>13} {'overlay numpy':>14} {'kernel':>7} {'x':>6} "
          f"{'labels default':>15} {'ours':>6} {'x':>6} {'KB':>11} {'preview default':>16} {'ours':>6} {'x':>6} "
          f"{'MB':>11}")
    for label, grain in (("flat", False), ("textured", True)):
        folder = base / ("ZIP" + ("-textured" if grain else ""))
        if not folder.is_dir():
            write_frames(folder, 1, OpenEXR.ZIP_COMPRESSION, grain=grain)
        capture = open_capture(folder, load_profile("unreal-gbuffer"),
                               channels=[*rules.channels, "stencil", "base_color"])
        frame = capture.frames[0]
        paths = [str(frame.files[t]) for t in capture.targets]
        bare = 1000 * median_seconds(lambda: [OpenEXR.File(p, separate_channels=True, num_threads=_threads_for(
            pathlib.Path(p))).parts[0].channels for p in paths], args.reps)
        decoded = capture.read(frame)
        labels = classify(decoded, rules)[0].labels
        colour = decoded.channels["base_color"]
        overlay = blend(colour, labels, classes)
        if not np.array_equal(overlay, blend_reference(colour, labels, classes, 0.55)):
            raise SystemExit("the overlay kernel differs from the numpy formula")
        slow, fast = side_by_side_ms([lambda: blend_reference(colour, labels, classes, 0.55),
                                      lambda: blend(colour, labels, classes)], args.reps)
        writes = []
        for pixels, name in ((labels, "labels"), (overlay, "preview")):
            default, ours = side_by_side_ms([lambda: write_default(out / f"{name}_default.png", pixels),
                                             lambda: write_image(out / f"{name}.png", pixels)], args.reps)
            sizes = [(out / f"{name}{s}.png").stat().st_size for s in ("_default", "")]
            writes.append((default, ours, sizes))
        (ld, lo, (lsd, lso)), (pd, po, (psd, pso)) = writes
        print(f"{label:>9} {bare:>13.1f} {slow:>14.1f} {fast:>7.1f} {slow / fast:>6.1f} {ld:>15.1f} {lo:>6.1f} "
              f"{ld / lo:>6.1f} {f'{lsd / 1e3:.0f}->{lso / 1e3:.0f}':>11} {pd:>16.1f} {po:>6.1f} {pd / po:>6.1f} "
              f"{f'{psd / 1e6:.2f}->{pso / 1e6:.2f}':>11}")
    print(f"PNG settings: {PNG_SETTINGS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
