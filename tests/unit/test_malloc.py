"""Freed frame buffers are reused: after open_capture, a frame-sized allocation costs no page faults."""

from __future__ import annotations

import resource
import sys
from pathlib import Path

import numpy as np
import pytest

from gbuftools._malloc import keep_freed_memory
from gbuftools.pipeline import open_capture

ROOT = Path(__file__).resolve().parents[2]


def _faults_of_a_fresh_frame_buffer() -> int:
    # 8 MB: a 1080p float32 plane, well above glibc's default 128 KiB mmap threshold.
    first = np.ones(2_073_600, np.float32)
    del first
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    again = np.ones(2_073_600, np.float32)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    del again
    return faults


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt only")
def test_open_capture_makes_freed_buffers_reusable() -> None:
    open_capture(ROOT / "sample_dumps" / "unreal-gbuffer", "unreal-gbuffer")
    assert keep_freed_memory() is True
    # With the default settings the second buffer is a new mapping: ~2000 page faults (or a
    # few hundred on transparent huge pages). Kept and reused, it needs (next to) none.
    assert _faults_of_a_fresh_frame_buffer() < 100
