"""Keeping freed frame buffers in the process for reuse, instead of returning them to the OS (glibc)."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging
import sys

log = logging.getLogger("gbuftools")

# mallopt parameters from glibc's malloc.h.
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3

# glibc serves blocks above the mmap threshold (128 KiB at first) with fresh mappings and
# unmaps them on free, so every frame's arrays (megabytes each) came back as new pages that
# the kernel must fault in and zero: ~7000 faults and about half of a 1080p frame's time
# on the CI machine. With the threshold at glibc's maximum (32 MiB on 64-bit) and trimming
# off, a frame reuses the memory of the one before.
_MMAP_THRESHOLD = 32 * 1024 * 1024
_TRIM_THRESHOLD = 2**31 - 1
_TOP_PAD = 64 * 1024 * 1024


@functools.cache
def keep_freed_memory() -> bool:
    """Tell glibc's allocator to keep and reuse freed large blocks; once per process.

    Returns whether the setting took effect (False off glibc, e.g. macOS or musl).
    Peak memory is unchanged: a frame reuses what the previous one freed.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    ok = all(mallopt(param, value) == 1 for param, value in (
        (_M_MMAP_THRESHOLD, _MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, _TRIM_THRESHOLD), (_M_TOP_PAD, _TOP_PAD)))
    log.debug("glibc malloc set to keep freed frame buffers: %s", ok)
    return ok
