"""The CPUs this process may run on, which every default count of processes and threads derives from."""

from __future__ import annotations

import os


def cpu_set() -> frozenset[int]:
    """The ids of the CPUs this process may run on: its affinity mask (a Slurm job's or a
    container's CPU set, taskset), else every CPU where the platform has no such mask."""
    try:
        return frozenset(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return frozenset(range(os.cpu_count() or 1))


def cores() -> int:
    """How many CPUs this process may run on. ``os.cpu_count()`` counts the whole machine: a job
    given 4 of its 64 cores that started 64 threads would run 16 on each core."""
    return len(cpu_set())
