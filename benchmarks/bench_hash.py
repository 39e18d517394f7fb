"""What recording a frame's inputs in a run manifest costs: xxh3-128 (what gbuftools uses) against sha256.

Run as ``python benchmarks/bench_hash.py [--folder DIR]`` (DIR as for bench_end_to_end.py, whose
1080p ZIP and uncompressed Unreal frames it reuses or writes). Hashes one frame's five EXR
targets from the page cache, medians of 7, both hashes reading the files the same way.
"""

from __future__ import annotations

import argparse
import hashlib
import pathlib
import tempfile

from _common import median_ms

from gbuftools._hash import CHUNK, file_hash


def sha256_file(path: pathlib.Path) -> str:
    h = hashlib.sha256()
    buffer = bytearray(CHUNK)
    view = memoryview(buffer)
    with path.open("rb", buffering=0) as f:
        while n := f.readinto(buffer):
            h.update(view[:n])
    return h.hexdigest()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--folder", type=pathlib.Path, default=None)
    args = parser.parse_args()
    folder = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="gbuf-hash-"))
    import OpenEXR
    from bench_end_to_end import write_frames

    print(f"{'files':>12} {'MB/frame':>9} {'xxh3-128 ms':>12} {'sha256 ms':>10} {'sha256/xxh3':>12}")
    for label, compression in (("ZIP", OpenEXR.ZIP_COMPRESSION), ("uncompressed", OpenEXR.NO_COMPRESSION)):
        if not (folder / label).is_dir():
            write_frames(folder / label, 1, compression)
        files = sorted((folder / label).glob("f000_*.exr"))
        size = sum(f.stat().st_size for f in files) / 1e6
        ours = median_ms(lambda: [file_hash(f) for f in files], 7)
        sha = median_ms(lambda: [sha256_file(f) for f in files], 7)
        print(f"{label:>12} {size:>9.1f} {ours:>12.1f} {sha:>10.1f} {sha / ours:>12.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
