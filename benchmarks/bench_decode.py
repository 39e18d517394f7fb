"""Decode ops at 1080p against a read-only pass over the same stored bytes and the numpy path.

Run as ``python benchmarks/bench_decode.py``. Scalar channels decode through code tables
(gbuftools.decode) and a parallel gather; the numpy path runs the same ops on float32
copies. The octahedral normal decode is a numba kernel, measured against its numpy oracle;
Unreal's base colour and biased normal run decode's vector path (one code table per component;
for the normal, normalize fused with the gather) against the same ops in numpy. Each row's
floor and decode are timed in turns (``side_by_side_ms``), so that a slow spell of the shared
machine weighs on both alike; the numpy path, which evicts the codes from the cache, after them.
"""

from __future__ import annotations

import argparse
import importlib

import numba
import numpy as np
from _common import median_ms, reference, side_by_side_ms

from gbuftools.kernels import gather_codes, octahedral_decode
from gbuftools.profiles.ops import OPS

decode_module = importlib.import_module("gbuftools.decode")
octahedral_decode_reference = reference().octahedral_decode_reference
H, W = 1080, 1920


@numba.njit(parallel=True, nogil=True, cache=True)
def read_codes(codes: np.ndarray, n_chunks: int) -> int:
    """Touch every stored code once, in the same chunks and threads as the gather: the floor."""
    n = codes.shape[0]
    step = (n + n_chunks - 1) // n_chunks
    partial = np.zeros(n_chunks, np.int64)
    for t in numba.prange(n_chunks):
        acc = 0
        for i in range(t * step, min(n, (t + 1) * step)):
            acc += codes[i]
        partial[t] = acc
    return int(partial.sum())




def numpy_chain(values: np.ndarray, chain: list[tuple[str, dict]]) -> np.ndarray:
    for op, params in chain:
        values = OPS[op].decode(values, params)
    return values


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--reps", type=int, default=10)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n = H * W
    half = rng.random((H, W), dtype=np.float32).astype(np.float16)
    codes = half.view(np.uint16)
    flat = codes.reshape(n)
    read_codes(flat, numba.get_num_threads())
    floor = median_ms(lambda: read_codes(flat, numba.get_num_threads()), args.reps)
    print(f"decode at {W}x{H}, half input, {numba.get_num_threads()} threads; read-only pass over the "
          f"same codes: {floor:.2f} ms (alone; each row's ratio is to the floor timed in turns with it)")
    print(f"{'chain':>34} {'table ms':>9} {'table/floor':>12} {'numpy ms':>9} {'numpy/table':>12}")
    chains = {
        "quantize 8 (metallic)": [("quantize", {"bits": 8})],
        "quantize 8, one_minus (Unity)": [("quantize", {"bits": 8}), ("one_minus", {})],
        "unorm_to_uint 8, bitfield": [("unorm_to_uint", {"bits": 8}), ("bitfield", {"lsb": 0, "width": 4})],
    }
    for label, chain in chains.items():
        out_str = "<u1" if chain[-1][0] in ("bitfield", "unorm_to_uint") else "<f4"
        key = ("<f2", tuple((op, tuple(sorted(p.items()))) for op, p in chain), out_str)
        table = decode_module._code_table(key)
        values = half.astype(np.float32)
        assert np.array_equal(gather_codes(table, codes)[0].astype(np.float64),
                              numpy_chain(values, chain).astype(np.float64))
        row_floor, fast = side_by_side_ms(
            [lambda: read_codes(flat, numba.get_num_threads()), lambda: gather_codes(table, codes)], args.reps)
        slow = median_ms(lambda: numpy_chain(half.astype(np.float32), chain), args.reps)
        print(f"{label:>34} {fast:>9.2f} {fast / row_floor:>12.2f} {slow:>9.2f} {slow / fast:>12.2f}   "
              f"(floor alongside: {row_floor:.2f} ms)")
    # The octahedral fold + normalise on the (x, y) pair, against a read-only pass over
    # the same float32 input and the numpy oracle of tests/reference.py.
    pair = rng.uniform(-1, 1, (H, W, 2)).astype(np.float32)
    as_u16 = pair.reshape(-1).view(np.uint16)
    read_codes(as_u16, numba.get_num_threads())
    octahedral_decode(pair)
    pair_floor, fast = side_by_side_ms(
        [lambda: read_codes(as_u16, numba.get_num_threads()), lambda: octahedral_decode(pair)], args.reps)
    slow = median_ms(lambda: octahedral_decode_reference(pair), max(3, args.reps // 3))
    assert np.abs(octahedral_decode(pair) - octahedral_decode_reference(pair)).max() <= 2e-7
    print(f"{'octahedral decode (kernel)':>34} {fast:>9.2f} {fast / pair_floor:>12.2f} {slow:>9.2f} "
          f"{slow / fast:>12.2f}   (floor over its {pair.nbytes / 1e6:.1f} MB input: {pair_floor:.2f} ms)")
    vector_rows(args.reps)
    return 0


def vector_rows(reps: int) -> None:
    """Unreal's base colour (quantize 8, sRGB EOTF) and biased normal (quantize 10, bias,
    normalize fused with the gather) from half GBufferC and GBufferA through decode's chain, against
    a read-only pass over the three half components and the same ops in numpy (normalize by the oracle)."""
    import tempfile
    from pathlib import Path

    import OpenEXR

    from gbuftools.decode import read_frame_targets
    from gbuftools.pipeline import open_capture
    from gbuftools.profiles import load_profile

    normalize_reference = reference().normalize3_reference
    profile = load_profile("unreal-gbuffer")
    rng = np.random.default_rng(1)
    folder = Path(tempfile.mkdtemp(prefix="gbuf-bench-decode-"))
    normals = rng.normal(size=(H, W, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    biased = np.round((normals * 0.5 + 0.5) * 1023) / 1023  # unit normals as a 10-bit UNORM target stores them
    for target in ("GBufferA", "GBufferC"):
        pixels = {c: rng.random((H, W), dtype=np.float32).astype(np.float16) for c in "RGBA"}
        if target == "GBufferA":
            pixels.update({c: biased[..., i].astype(np.float16) for i, c in enumerate("RGB")})
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, pixels).write(
            str(folder / f"f0_{target}.exr"))
    capture = open_capture(folder, profile, channels=["base_color", "normal"])
    raw = read_frame_targets(profile, capture.frames[0], ["GBufferA", "GBufferC"])
    for name in ("base_color", "normal"):
        spec = profile.channels[name]
        target = raw[spec.target]
        codes = np.concatenate([target.stored[c].view(np.uint16).reshape(-1) for c in spec.components])
        read_codes(codes, numba.get_num_threads())

        def numpy_path(spec=spec, target=target) -> np.ndarray:
            values = np.stack([target.stored[c].astype(np.float32) for c in spec.components], axis=-1)
            for call in spec.ops:
                if call.op == "normalize":
                    values = normalize_reference(values)[0]
                else:
                    values = OPS[call.op].decode(values, call.resolve({}))
            return values

        def fast(spec=spec, target=target) -> np.ndarray:
            return decode_module._run_chain(spec, target, {}, name)

        assert np.abs(fast() - numpy_path()).max() <= 2e-7
        floor, t_fast = side_by_side_ms([lambda: read_codes(codes, numba.get_num_threads()), fast], reps)
        t_slow = median_ms(numpy_path, max(3, reps // 3))
        label = f"{name} ({', '.join(c.op for c in spec.ops)})"
        print(f"{label:>34} {t_fast:>9.2f} {t_fast / floor:>12.2f} {t_slow:>9.2f} {t_slow / t_fast:>12.2f}   "
              f"(floor over its {codes.nbytes / 1e6:.1f} MB of half codes: {floor:.2f} ms)")


if __name__ == "__main__":
    raise SystemExit(main())
