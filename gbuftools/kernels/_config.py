"""Every numba compilation flag used by gbuftools kernels, in one place.

Kernels spell their decorators as ``@njit(signature, **NJIT)`` or
``@njit(signature, **PARALLEL_NJIT)`` and never write a flag inline, so a
single edit here (or a CI check on this file) governs all of them.
"""

from __future__ import annotations

import os
import sys
from typing import Final

# OpenMP threads wait passively (sleep at once) between parallel kernels. A frame's kernels
# are separated by its file reads, 10-40 ms in which the kernel threads are idle; with
# libgomp's default spin-then-sleep policy the first kernel after such a gap took ~5.7 ms to
# start here (median over 20 launches after a 30-100 ms pause, 2-core VM), against ~0.08 ms
# with passive waiting, which costs ~0.07 ms per launch when kernels follow back to back.
# libgomp reads the variable when numba first loads it, on the first parallel kernel call,
# which is always after this module is imported. A value the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _without_blas_probe() -> None:
    """Load numba's array implementations without its probe for SciPy's BLAS, when asked to
    (``GBUFTOOLS_NUMBA_BLAS=0``, which the ``gbuf`` command sets for itself and the workers it
    starts). numba probes for it when the first kernel loads, by importing scipy.linalg: about
    0.3 s of every command's start-up here (benchmarks/bench_startup.py), for kernels that use
    no BLAS. numba then takes plain loops where it would call BLAS inside np.correlate and
    np.convolve; np.dot and np.linalg still find SciPy when compiled. A library user's process
    keeps numba's default unless it sets the variable."""
    if os.environ.get("GBUFTOOLS_NUMBA_BLAS") != "0" or "numba.np.arraymath" in sys.modules \
            or "scipy.linalg.cython_blas" in sys.modules:
        return  # asked not to, too late, or nothing to save
    import numba.np.linalg as linalg

    def no_blas() -> None:
        raise ImportError("gbuftools: BLAS probe skipped (GBUFTOOLS_NUMBA_BLAS=0)")

    # numba.np.arraymath binds ensure_blas by name on import and probes then; the real one is
    # put back on both modules, so later compilations find SciPy. Nothing else in the process
    # sees a change, unlike hiding SciPy's module from other threads' imports.
    real = linalg.ensure_blas
    linalg.ensure_blas = no_blas
    try:
        import numba.np.arraymath as arraymath
    finally:
        linalg.ensure_blas = real
    arraymath.ensure_blas = real


_without_blas_probe()

# fastmath stays off: the box tests rely on IEEE comparisons, where NaN fails
# every ``>=`` and ``<=``; fastmath's "no NaNs" assumption would let a NaN pixel
# fall inside a box with an unbounded (+-inf) side.
#
# cache=True is the default.  numba writes the cache next to the source
# (``__pycache__`` beside this package) and, when that directory is not
# writable -- e.g. a wheel installed into a read-only site-packages -- it falls
# back to its user-wide cache directory; setting NUMBA_CACHE_DIR overrides both.
# Measured on the 2-core CI machine: importing the kernel module in a new process
# takes ~0.3 s with the cache (plus ~0.2 s for numba itself) against ~2.5 s of
# compiling without it.
#
# nogil=True lets callers overlap kernel work with I/O in a thread pool.
NJIT: Final[dict[str, bool]] = dict(nogil=True, cache=True, fastmath=False)

# The parallel variant for kernels whose outer loop is a ``prange``.  Cached
# parallel kernels must never call ``numba.get_num_threads()`` themselves
# (doing so silently disables the cache): callers pass the chunk count in.
PARALLEL_NJIT: Final[dict[str, bool]] = dict(NJIT, parallel=True)
