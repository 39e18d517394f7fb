"""The content hash that run manifests record for input and output files (xxh3-128)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

# The hash only tells whether a file changed between two runs; it guards against accidents,
# not adversaries. A 1080p frame's 66 MB of uncompressed EXR inputs took 50 ms with sha256,
# more than processing the frame, and 12 ms with xxh3-128 (benchmarks/bench_hash.py).
HASH = "xxh3_128"
CHUNK = 1 << 20


def hasher() -> Any:
    """A fresh streaming hasher (``update(bytes)``, ``hexdigest()``)."""
    import xxhash

    return xxhash.xxh3_128()


def file_hash(path: Path) -> str:
    """The hash of a file's bytes, read in 1 MiB chunks into one reused buffer (allocating a
    bytes object per chunk halved the speed)."""
    h = hasher()
    buffer = bytearray(CHUNK)
    view = memoryview(buffer)
    with Path(path).open("rb", buffering=0) as f:
        while n := f.readinto(buffer):
            h.update(view[:n])
    return str(h.hexdigest())
