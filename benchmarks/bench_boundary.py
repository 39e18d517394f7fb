"""Cost of the boundary F-measure counts at 1080p against the classify kernel on the same frame.

Run as ``python benchmarks/bench_boundary.py [--reps N] [--threads T]``. It renders one 1920x1080
frame of the synthetic sample scene, classifies it with ``examples/rules/sample_scene.toml``
through the fused classify + confusion kernel (truth from the scene's stencil), then times, side
by side in one run, that kernel and ``kernels.boundary_counts`` on its label map at tolerances
0, 2 and 5, with int32 truth indices and with int8 ones (what evaluate passes when the truth
comes from a stencil's codes), and the scipy Euclidean-distance-transform version of the same
counts for scale.
Only the ratios are meaningful on a shared machine; absolute times vary from run to run.
"""

# A command-line script whose output is its table: printing is its job.

from __future__ import annotations

import argparse

import numba
import numpy as np
from _common import ROOT, median_ms, side_by_side_ms

from gbuftools.kernels import boundary_counts, classify_confusion
from gbuftools.rules import load_rules
from gbuftools.synthetic import render_scene

RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
HEIGHT, WIDTH = 1080, 1920


def scipy_counts(pred_index: np.ndarray, truth: np.ndarray, n_classes: int, tolerance: int) -> np.ndarray:
    """The same counts from scipy's exact Euclidean distance transform, one per class and side."""
    from scipy import ndimage

    kept = truth >= 0
    out = np.zeros((n_classes, 4), np.int64)

    def edges(labels: np.ndarray, k: int) -> np.ndarray:
        mask = (labels == k) & kept
        edge = np.zeros_like(mask)
        for axis in (0, 1):
            for shift in (1, -1):
                other = np.roll(labels, shift, axis)
                other_kept = np.roll(kept, shift, axis)
                inside = np.ones_like(mask)
                index = [slice(None)] * 2
                index[axis] = slice(0, 1) if shift == 1 else slice(-1, None)
                inside[tuple(index)] = False
                edge |= mask & inside & other_kept & (other != k)
        return edge

    for k in range(n_classes):
        pe, te = edges(pred_index, k), edges(truth, k)
        dt_true = ndimage.distance_transform_edt(~te) if te.any() else np.full(te.shape, np.inf)
        dt_pred = ndimage.distance_transform_edt(~pe) if pe.any() else np.full(pe.shape, np.inf)
        out[k] = ((dt_true[pe] <= tolerance).sum(), pe.sum(), (dt_pred[te] <= tolerance).sum(), te.sum())
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=10, help="repetitions per timing (median is shown)")
    parser.add_argument("--threads", type=int, default=numba.get_num_threads(), help="n_threads of both kernels")
    args = parser.parse_args()

    scene = render_scene(WIDTH, HEIGHT, supersample=1)
    rules = load_rules(RULES)
    compiled = rules.compile()
    planes = np.ascontiguousarray(np.stack([scene.channels[r] for r in compiled.refs]).astype(np.float32))
    valid = np.ascontiguousarray(scene.channels["depth"] < np.inf) if "depth" in scene.channels \
        else np.ones((HEIGHT, WIDTH), bool)
    gt = rules.ground_truth
    assert gt is not None
    stencil = scene.channels["stencil"].astype(np.int64)
    truth = np.zeros((HEIGHT, WIDTH), np.int32)
    for k, (_, values) in enumerate(gt.values, start=1):
        truth[np.isin(stencil, values)] = k
    class_ids = np.ascontiguousarray(compiled.class_ids, np.uint16)
    box_class = np.ascontiguousarray(compiled.box_class, np.int32)

    def classify() -> object:
        return classify_confusion(planes, valid, compiled.lo, compiled.hi, box_class, class_ids, truth,
                                  n_threads=args.threads)

    labels = classify().labels  # type: ignore[attr-defined]
    t_classify = median_ms(classify, args.reps)
    pred_index = np.searchsorted(class_ids, labels).astype(np.int32)
    print(f"boundary counts at {WIDTH}x{HEIGHT}, {len(rules.classes)} classes, threads={args.threads}, "
          f"median of {args.reps}")
    print(f"classify + confusion kernel: {t_classify:.2f} ms")
    print(f"{'tolerance':>9} {'boundary ms':>12} {'/classify':>10} {'int8 truth ms':>14} {'/int32':>7} "
          f"{'scipy edt ms':>13} {'kernel/scipy':>13} {'predicted boundary px':>22}")
    narrow = truth.astype(np.int8)
    for tolerance in (0, 2, 5):
        counts = boundary_counts(labels, class_ids, truth, tolerance, n_threads=args.threads)
        assert np.array_equal(counts, scipy_counts(pred_index, truth, len(class_ids), tolerance))
        assert np.array_equal(counts, boundary_counts(labels, class_ids, narrow, tolerance, n_threads=args.threads))
        t, t8 = side_by_side_ms([
            lambda tol=tolerance: boundary_counts(labels, class_ids, truth, tol, n_threads=args.threads),
            lambda tol=tolerance: boundary_counts(labels, class_ids, narrow, tol, n_threads=args.threads)],
            args.reps)
        t_scipy = median_ms(lambda tol=tolerance: scipy_counts(pred_index, truth, len(class_ids), tol),
                            max(2, args.reps // 5))
        print(f"{tolerance:>9} {t:>12.2f} {t / t_classify:>10.2f} {t8:>14.2f} {t8 / t:>7.2f} {t_scipy:>13.1f} "
              f"{t / t_scipy:>13.3f} {int(counts[1:, 1].sum()):>22}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
