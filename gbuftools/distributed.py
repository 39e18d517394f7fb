"""Running per-frame tasks on a Dask distributed cluster, in frame order, with a bounded number in flight."""

from __future__ import annotations

import logging
import os
import secrets
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from typing import Any

from gbuftools._cores import cores, cpu_set
from gbuftools._malloc import keep_freed_memory
from gbuftools._version import __version__
from gbuftools.errors import SchedulerError

log = logging.getLogger("gbuftools")

INSTALL_HINT = "pip install 'gbuftools[dask]'"
# Tasks kept submitted per worker thread: enough that a thread never waits for the next frame
# while the client collects a result, few enough that a long capture never sits in the cluster.
TASKS_PER_THREAD = 2
# The cluster's thread count is asked again this often, so a cluster that grows (dask-jobqueue
# adapting, a Kubernetes autoscaler) gets more frames in flight.
RECOUNT_SECONDS = 5.0
NO_WORKER_WARNING = 60.0
THREAD_VARIABLES = ("NUMBA_NUM_THREADS", "GBUFTOOLS_IO_THREADS")


def require_distributed() -> None:
    """Raise SchedulerError naming the extra to install when dask.distributed is missing."""
    try:
        import distributed  # noqa: F401
    except ImportError as err:
        raise SchedulerError(f"running on a Dask cluster needs dask.distributed, which is not installed: "
                             f"{INSTALL_HINT}") from err


def check_address(address: str) -> str:
    """``address`` as ``scheme://host:port`` (``host:port`` means tcp), or SchedulerError if it
    cannot be a scheduler's address; needs dask.distributed."""
    require_distributed()
    from distributed.comm import get_address_host_port
    from distributed.comm.addressing import normalize_address

    try:
        get_address_host_port(address)
        return normalize_address(address)
    except (ValueError, TypeError) as err:
        raise SchedulerError(f"{address!r} is not a Dask scheduler address ({err}); expected e.g. "
                             "tcp://host:8786") from None


def map_tasks(address: str, fn: Callable[..., Any], shared: tuple[Any, ...], names: Sequence[str], *,
              setup: Callable[[], None] | None = None, where: str = "") -> Iterator[Any]:
    """``fn(*shared, i)`` for every i < len(names) on the cluster of the scheduler at ``address``,
    yielded in order.

    ``fn`` and ``setup`` must be module-level functions (workers import them). ``shared`` goes
    to the cluster once, as a task the scheduler can run again if the workers holding it die;
    ``names`` (frame ids) name the tasks on the dashboard and in errors. At most
    TASKS_PER_THREAD tasks per worker thread are submitted at a time. A task lost with its
    worker is run again by dask (the tasks are idempotent: each rewrites its own files by
    rename). A GbufError raised by ``fn`` comes through unchanged; losing the cluster, or a
    task that kills every worker it runs on, raises SchedulerError.
    """
    address = check_address(address)
    import distributed

    client = _connect(distributed, address)
    run = secrets.token_hex(4)
    pending: deque[Any] = deque()
    total, done = len(names), 0
    payload = None
    try:
        plan = _thread_plan(client, address)
        payload = client.submit(_identity, shared, key=f"gbuf-shared-{run}")
        limit, counted = _in_flight(client, address), time.monotonic()
        submitted = 0
        while done < total:
            while submitted < total and len(pending) < limit:
                pending.append(client.submit(_run, plan, setup, fn, payload, submitted, __version__,
                                             key=f"gbuf-{names[submitted]}-{run}"))
                submitted += 1
            head = pending.popleft()
            try:
                result = _wait(client, head, address)
            except distributed.KilledWorker as err:
                raise SchedulerError(
                    f"{where}: frame {names[done]} was running on each of the Dask workers that died under it "
                    f"({err}); run that frame with --jobs 1 to see what kills the process") from None
            except ImportError as err:
                raise SchedulerError(f"{where}: a Dask worker cannot load the frame task ({err}); install "
                                     f"gbuftools {__version__} and its dependencies where the workers run") from None
            except (Exception, distributed.CancelledError) as err:
                if head.status == "error":
                    raise  # the frame task's own error (a GbufError, an OSError), as a local run raises it
                raise SchedulerError(f"{where}: lost the Dask cluster at {address} after {done} of {total} "
                                     f"frame(s) ({type(err).__name__}: {err}); rerun when it is back"
                                     ) from None
            head.release()
            done += 1
            yield result
            if time.monotonic() - counted > RECOUNT_SECONDS:
                limit, counted = _in_flight(client, address), time.monotonic()
    finally:
        _close(client, [*pending, *([payload] if payload is not None else [])])


def _wait(client: Any, future: Any, address: str) -> Any:
    """The future's result; while it waits, a warning each minute the cluster has no worker (a
    queued dask-jobqueue job, a scaled-down deployment): dask then waits for one, and so do we."""
    waited = 0.0
    while True:
        try:
            return future.result(timeout=RECOUNT_SECONDS)
        except TimeoutError:
            if future.done():
                # Finished as the wait ran out (a frame recomputed after its worker died
                # took ~5 s under load), or failed with its own TimeoutError: this raises that.
                return future.result()
            waited += RECOUNT_SECONDS
            if waited % NO_WORKER_WARNING < RECOUNT_SECONDS and not _call_or_lost(address, client.nthreads):
                log.warning("the Dask cluster at %s has no worker (this frame has waited %.0f s): dask waits "
                            "for one, and so does this run (Ctrl-C stops it)", address, waited)


def _connect(distributed: Any, address: str) -> Any:
    try:
        return distributed.Client(address, set_as_default=False)
    except (OSError, TimeoutError) as err:
        raise SchedulerError(
            f"cannot reach the Dask scheduler at {address!r}: {err}; start one (`dask scheduler`, dask-jobqueue, "
            "the dask-kubernetes operator) and pass its address, e.g. tcp://host:8786. The wait is "
            "distributed.comm.timeouts.connect (DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT)") from None


def _close(client: Any, futures: list[Any]) -> None:
    # The run is over (finished, failed or abandoned by its consumer): drop what the cluster
    # still holds of it. A client whose scheduler is gone cannot cancel; closing is enough.
    try:
        if futures and client.status == "running":
            client.cancel(futures)
    except Exception as err:  # a broken connection; the scheduler forgets a closed client's tasks
        log.debug("cancelling the remaining Dask tasks failed: %s", err)
    finally:
        client.close()


def _call_or_lost(address: str, call: Callable[[], Any]) -> Any:
    try:
        return call()
    except (OSError, TimeoutError) as err:
        raise SchedulerError(f"lost the Dask scheduler at {address} ({type(err).__name__}: {err})") from None


def _in_flight(client: Any, address: str) -> int:
    threads = sum(_call_or_lost(address, client.nthreads).values())
    return TASKS_PER_THREAD * max(1, threads)


def threads_per_host(nthreads: Mapping[str, int], host_cpus: Mapping[str, Collection[int]]) -> dict[str, int]:
    """Kernel and EXR threads for each task, per host: the CPUs its workers may run on, together,
    // the task threads of every worker on it, at least 1, so that tasks x kernel threads never
    exceed the host's CPUs. Workers sharing every CPU count them once; workers pinned to disjoint
    CPU sets (a Slurm job step each, say) add theirs up.

    ``nthreads`` maps worker addresses to their task threads, ``host_cpus`` to the ids of the CPUs
    they may run on; a host none of whose workers' CPUs are known is left out (its workers fall
    back to their own count)."""
    from distributed.comm import get_address_host

    workers: dict[str, int] = {}
    machine: dict[str, set[int]] = {}
    for addr, n in nthreads.items():
        host = get_address_host(addr)
        workers[host] = workers.get(host, 0) + n
        if addr in host_cpus:
            machine.setdefault(host, set()).update(host_cpus[addr])
    return {host: max(1, len(machine[host]) // n) for host, n in workers.items() if host in machine and n}


def thread_settings() -> dict[str, int | str | None]:
    """This process's kernel and EXR thread settings, and numba's thread count once numba has
    loaded (else None): what ``client.run(thread_settings)`` shows of each worker."""
    numba = sys.modules.get("numba")
    found: dict[str, int | str | None] = {var: os.environ.get(var) for var in THREAD_VARIABLES}
    found["numba_threads"] = int(numba.config.NUMBA_NUM_THREADS) if numba is not None else None
    return found


def _facts() -> tuple[tuple[int, ...], str]:
    return tuple(sorted(cpu_set())), __version__


def _thread_plan(client: Any, address: str) -> dict[str, int]:
    """Threads per host, after checking that every worker runs this gbuftools version (results
    equal a local run's only then)."""
    nthreads = _call_or_lost(address, client.nthreads)
    # on_error="return": one worker's failure is named instead of dask's first exception. A
    # worker without gbuftools fails here, before any frame task reaches it (one it cannot
    # unpickle takes the worker down).
    found = _call_or_lost(address, lambda: client.run(_facts, on_error="return"))
    for addr, facts in found.items():
        if isinstance(facts, BaseException):
            raise SchedulerError(f"Dask worker {addr} cannot run gbuftools ({facts}); install gbuftools "
                                 f"{__version__} and its dependencies where the workers run")
        if isinstance(facts, tuple) and facts[1] != __version__:
            raise SchedulerError(f"Dask worker {addr} runs gbuftools {facts[1]}, this process {__version__}; "
                                 "install the same version on both, so the cluster's results are a local run's")
    plan = threads_per_host(nthreads, {a: f[0] for a, f in found.items() if isinstance(f, tuple)})
    log.info("Dask cluster at %s: %d worker(s), %d task thread(s); kernel threads per task by host: %s",
             address, len(nthreads), sum(nthreads.values()), plan)
    return plan


def _identity(value: Any) -> Any:
    return value


_PREPARED = threading.Lock()
_prepared: list[bool] = []


def _prepare(plan: Mapping[str, int], setup: Callable[[], None] | None) -> None:
    """Once per worker process, before the first task loads a kernel: thread counts, allocator, setup."""
    with _PREPARED:
        if _prepared:
            return
        from distributed import get_worker
        from distributed.comm import get_address_host

        worker = get_worker()
        threads = plan.get(get_address_host(worker.address)) or max(1, cores() // max(1, worker.state.nthreads))
        if "numba" in sys.modules and "NUMBA_NUM_THREADS" not in os.environ:
            log.warning("Dask worker %s imported numba before gbuftools ran: its kernels keep numba's own "
                        "thread count; start workers for gbuftools alone, or set NUMBA_NUM_THREADS",
                        worker.address)
        # numba reads its thread count once, when it loads; a value given to the worker by its
        # operator wins over the plan.
        for var in THREAD_VARIABLES:
            os.environ.setdefault(var, str(threads))
        keep_freed_memory()
        if setup is not None:
            setup()
        _refuse_shared_workqueue(worker.address, worker.state.nthreads)
        _prepared.append(True)


def _refuse_shared_workqueue(address: str, task_threads: int) -> None:
    """numba's fallback threading layer (workqueue: no OpenMP or TBB on the worker) aborts the
    process when two threads launch parallel kernels at once, which a worker with several task
    threads does; say so instead of letting the worker die frame after frame."""
    if task_threads < 2 or "numba" not in sys.modules:
        return
    import numba

    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run in this process yet
        return
    if layer == "workqueue":
        raise SchedulerError(f"Dask worker {address} runs {task_threads} task threads, but numba's threading "
                             "layer there is workqueue, which aborts when two threads run kernels at once: "
                             "start the workers with --nthreads 1, or install tbb (or libgomp) on them")


def _run(plan: Mapping[str, int], setup: Callable[[], None] | None, fn: Callable[..., Any],
         shared: tuple[Any, ...], index: int, version: str) -> Any:
    # Checked per task, not only at the start: a worker that joins the cluster later (the run
    # recounts them) may run another gbuftools, whose results would not be a local run's.
    if version != __version__:
        raise SchedulerError(f"a Dask worker runs gbuftools {__version__}, the run {version}; install the same "
                             "version on every worker")
    _prepare(plan, setup)
    return fn(*shared, index)
