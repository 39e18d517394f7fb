"""--scheduler: frames run on a Dask LocalCluster give a local run's scores and files, and survive a killed worker."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import dask
import distributed
import pytest
from click.testing import CliRunner

from gbuftools._cores import cores
from gbuftools.cli import cli
from gbuftools.distributed import TASKS_PER_THREAD, SchedulerError, thread_settings, threads_per_host
from gbuftools.export import export_dir
from gbuftools.manifest import MANIFEST
from gbuftools.metrics import DEFAULT_BOUNDARY_TOLERANCE
from gbuftools.pipeline import decode_dir, evaluate_dir, map_frames, open_capture, rules_channels, segment_dir
from gbuftools.profiles import load_profile
from gbuftools.rules import load_rules

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
FRAMES = 12
WORKERS = 2
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def captures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 12-frame capture made of the sample frames, and a copy whose frame0005 is corrupt."""
    root = tmp_path_factory.mktemp("dask")
    good = root / "good"
    sources = sorted(p for p in GBUFFER.iterdir() if p.is_dir())
    for i in range(FRAMES):
        shutil.copytree(sources[i % len(sources)], good / f"frame{i:04d}")
    broken = root / "broken"
    shutil.copytree(good, broken)
    png = broken / "frame0005" / "GBufferB.png"
    png.write_bytes(png.read_bytes()[:100])
    return {"good": good, "broken": broken}


@pytest.fixture(scope="module")
def cluster() -> Iterator[distributed.LocalCluster]:
    """Two worker processes of one thread each on loopback, as the issue asks."""
    # dashboard_address=None turns the dashboard off; the scheduler's HTTP routes (health,
    # metrics) still listen, on a free port rather than 8787, which another run may hold.
    with distributed.LocalCluster(n_workers=WORKERS, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                  ) as local:
        yield local


@pytest.fixture
def client(cluster: distributed.LocalCluster) -> Iterator[distributed.Client]:
    """A second client to watch and hurt the cluster the run's own client uses; the killed
    worker of an earlier test is back before a test starts."""
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as watcher:
        watcher.wait_for_workers(WORKERS, timeout=60)
        yield watcher


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _scores(results: list[tuple[str, Any, Exception | None]]) -> list[tuple[Any, ...]]:
    return [(fid, r.confusion.counts.tolist(), r.boundary and r.boundary.counts.tolist()) if r is not None
            else (fid, type(err).__name__, str(err)) for fid, r, err in results]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_threads_per_host_share_the_cores_of_a_machine() -> None:
    nthreads = {"tcp://10.0.0.1:4001": 4, "tcp://10.0.0.1:4002": 4, "tcp://10.0.0.2:4001": 1,
                "tcp://10.0.0.3:4001": 8}
    every = range(16)
    found = {"tcp://10.0.0.1:4001": every, "tcp://10.0.0.1:4002": every, "tcp://10.0.0.2:4001": range(8),
             "tcp://10.0.0.3:4001": range(4)}
    # Two 4-thread workers sharing 16 cores: 2 kernel threads per task; more task threads than
    # cores still gets one; a worker whose cores are unknown (it died) is left to its own count.
    assert threads_per_host(nthreads, found) == {"10.0.0.1": 2, "10.0.0.2": 8, "10.0.0.3": 1}
    two = {"tcp://10.0.0.1:4001": 2, "tcp://10.0.0.2:4001": 2}
    assert threads_per_host(two, {"tcp://10.0.0.2:4001": range(8)}) == {"10.0.0.2": 4}


def test_workers_pinned_to_disjoint_cpu_sets_add_their_cores_up() -> None:
    # Two 1-thread workers each pinned to 4 of a host's 8 cores (a Slurm step each) may use 4
    # kernel threads each; two sharing the same 4 cores, 2 each; overlapping sets count a CPU once.
    nthreads = {"tcp://10.0.0.1:4001": 1, "tcp://10.0.0.1:4002": 1}
    assert threads_per_host(nthreads, {"tcp://10.0.0.1:4001": range(4), "tcp://10.0.0.1:4002": range(4, 8)}) == {
        "10.0.0.1": 4}
    assert threads_per_host(nthreads, {"tcp://10.0.0.1:4001": range(4), "tcp://10.0.0.1:4002": range(4)}) == {
        "10.0.0.1": 2}
    assert threads_per_host(nthreads, {"tcp://10.0.0.1:4001": range(4), "tcp://10.0.0.1:4002": range(2, 6)}) == {
        "10.0.0.1": 3}


def test_scores_on_the_cluster_equal_a_local_run(captures: dict[str, Path], cluster: distributed.LocalCluster,
                                                 client: distributed.Client) -> None:
    rules = load_rules(RULES)
    cap = open_capture(captures["broken"], "unreal-gbuffer", channels=rules_channels(rules, gt_dir=None))
    job = ("score", rules, None, DEFAULT_BOUNDARY_TOLERANCE)
    local = list(map_frames(cap, job, 1))
    remote, ahead = [], []
    for item in map_frames(cap, job, 1, scheduler=cluster.scheduler_address):
        remote.append(item)
        # Frames after this one that the cluster already knows of (the run submits frames
        # as it goes; released ones may linger a moment, so those behind are not counted).
        later = {f"frame{i:04d}" for i in range(len(remote), FRAMES)}
        ahead.append(sum(1 for key in client.who_has() if str(key).split("-")[1] in later))
    assert _scores(remote) == _scores(local)
    assert [fid for fid, _, _ in remote] == [f"frame{i:04d}" for i in range(FRAMES)]
    assert remote[5][1] is None and "frame0005" in str(remote[5][2])
    # Bounded: never more than a few frames per worker thread held by the cluster.
    assert 1 <= max(ahead) <= TASKS_PER_THREAD * WORKERS
    # Each worker's kernels run with cores // (task threads on its host) threads, set before numba loaded.
    expected = max(1, cores() // WORKERS)
    settings = [s for s in client.run(thread_settings).values() if s["numba_threads"] is not None]
    assert settings and all(s == {"NUMBA_NUM_THREADS": str(expected), "GBUFTOOLS_IO_THREADS": str(expected),
                                  "numba_threads": expected} for s in settings)


def test_segment_files_on_the_cluster_equal_local_ones_and_a_rerun_replaces_them(
        captures: dict[str, Path], cluster: distributed.LocalCluster, client: distributed.Client,
        tmp_path: Path) -> None:
    rules = load_rules(RULES)
    profile = load_profile("unreal-gbuffer")
    cap = open_capture(captures["good"], profile, channels=[*rules.channels, "base_color"])
    staged = {}
    for where, scheduler in (("local", None), ("cluster", cluster.scheduler_address)):
        staging = tmp_path / where
        staging.mkdir()
        results = list(map_frames(cap, ("segment", staging, rules), 1, scheduler=scheduler))
        assert all(err is None for _, _, err in results)
        staged[where] = _files(staging)
    assert staged["cluster"] == staged["local"] and len(staged["local"]) == 2 * FRAMES
    # A task dask runs again (its worker died) rewrites its files: each is replaced by a rename
    # (a new inode), never rewritten in place, and no temporary file stays behind.
    staging = tmp_path / "cluster"
    before = {p.name: p.stat().st_ino for p in staging.iterdir()}
    list(map_frames(cap, ("segment", staging, rules), 1, scheduler=cluster.scheduler_address))
    after = {p.name: p.stat().st_ino for p in staging.iterdir()}
    assert after.keys() == before.keys() and all(after[n] != before[n] for n in before)
    assert _files(staging) == staged["local"]


def _dir_store(root: str | None) -> None:
    """Point fsspec's ``dir://`` at a local folder in this process (None: undo it)."""
    import fsspec.config

    if root is None:
        fsspec.config.conf.pop("dir", None)
    else:
        fsspec.config.conf["dir"] = {"path": root, "target_protocol": "file"}


def test_outputs_at_a_url_from_the_cluster_equal_a_local_run_and_resume(
        captures: dict[str, Path], cluster: distributed.LocalCluster, client: distributed.Client,
        tmp_path: Path) -> None:
    # dir:// over a local folder is a store to gbuftools (not a local path); every worker process
    # is pointed at the same folder, as every worker of a real cluster reaches the same bucket.
    store = tmp_path / "store"
    store.mkdir()
    client.run(_dir_store, str(store))
    _dir_store(str(store))
    try:
        rules, profile = load_rules(RULES), load_profile("unreal-gbuffer")
        local = segment_dir(captures["broken"], tmp_path / "local", profile=profile, rules=rules, jobs=1)
        remote = segment_dir(captures["broken"], "dir://out", profile=profile, rules=rules,
                             scheduler=cluster.scheduler_address)
        assert [p.name for p in remote] == [p.name for p in local] and remote.failed == local.failed
        want = {n: b for n, b in _files(tmp_path / "local").items() if n != MANIFEST}
        assert {n: b for n, b in _files(store / "out").items() if n != MANIFEST} == want
        recorded = json.loads((store / "out" / MANIFEST).read_text())
        assert [f["frame"] for f in recorded["frames"] if f["status"] == "done"] == \
            [f"frame{i:04d}" for i in range(FRAMES) if i != 5]
        # The broken frame mended, a resume on the cluster redoes it alone.
        fixed = tmp_path / "fixed"
        shutil.copytree(captures["broken"], fixed)
        shutil.copy(captures["good"] / "frame0005" / "GBufferB.png", fixed / "frame0005" / "GBufferB.png")
        segment_dir(captures["good"], tmp_path / "good", profile=profile, rules=rules, jobs=1)
        resumed = segment_dir(fixed, "dir://out", profile=profile, rules=rules, resume=True,
                              scheduler=cluster.scheduler_address)
        assert resumed.redone == ("frame0005",) and not resumed.failed
        assert {n: b for n, b in _files(store / "out").items() if n != MANIFEST} == \
            {n: b for n, b in _files(tmp_path / "good").items() if n != MANIFEST}
        assert not [p for p in store.rglob("*") if ".gbuf-" in p.name]
    finally:
        client.run(_dir_store, None)
        _dir_store(None)


def test_a_worker_killed_mid_run_loses_no_frame(captures: dict[str, Path], cluster: distributed.LocalCluster,
                                               client: distributed.Client, tmp_path: Path) -> None:
    rules = load_rules(RULES)
    profile = load_profile("unreal-gbuffer")
    formats = "ids,coco"
    export_dir(captures["good"], tmp_path / "local", profile=profile, rules=rules, formats=formats)
    killed: list[tuple[str, int, int]] = []

    def kill_after_three(frame_id: str) -> None:
        done = int(frame_id.removeprefix("frame")) + 1
        if done != 3:
            return
        # The run waits here with frames 3.. submitted: kill the worker that holds or runs
        # frame0003, so its result is lost and must be computed again.
        holders = {w for key, ws in client.who_has().items() if str(key).startswith("gbuf-frame0003-") for w in ws}
        running = {w for w, keys in client.processing().items() if any(str(k).startswith("gbuf-frame") for k in keys)}
        victim = sorted(holders or running)[0]
        pid = client.run(os.getpid, workers=[victim])[victim]
        os.kill(pid, signal.SIGKILL)
        killed.append((victim, pid, done))

    result = export_dir(captures["good"], tmp_path / "cluster", profile=profile, rules=rules, formats=formats,
                        scheduler=cluster.scheduler_address, progress=kill_after_three)
    assert len(killed) == 1 and killed[0][2] < FRAMES
    assert killed[0][0] not in client.nthreads()  # that worker is gone (the nanny started another)
    assert result.redone == tuple(f"frame{i:04d}" for i in range(FRAMES))
    assert _files(tmp_path / "cluster") == _files(tmp_path / "local")
    assert not [p for p in (tmp_path / "cluster").rglob("*") if p.name.startswith(".")]


def test_cli_export_with_scheduler_writes_the_files_of_a_local_run(
        captures: dict[str, Path], cluster: distributed.LocalCluster, client: distributed.Client,
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Relative paths from a folder the workers were not started in: they must get them absolute.
    shutil.copytree(captures["good"], tmp_path / "capture")
    monkeypatch.chdir(tmp_path)
    assert Path(client.run(os.getcwd).popitem()[1]) != tmp_path
    base = ["export", "capture", "-p", "unreal-gbuffer", "-r", str(RULES), "-f", "ids,voc,coco"]
    outs = {}
    for where, extra in (("local", ["--jobs", "1"]), ("cluster", ["--scheduler", cluster.scheduler_address])):
        result = CliRunner().invoke(cli, [*base, *extra, "-o", where])
        assert result.exit_code == 0, result.stderr
        outs[where] = _files(tmp_path / where)
    assert outs["cluster"] == outs["local"] and len(outs["local"]) > 3 * FRAMES
    doc = json.loads(outs["cluster"]["export.json"])
    assert [f["id"] for f in doc["frames"]] == [f"frame{i:04d}" for i in range(FRAMES)]


COMMANDS = {
    "decode": ["decode", str(GBUFFER), "-p", "unreal-gbuffer"],
    "segment": ["segment", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES)],
    "evaluate": ["evaluate", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES)],
    "export": ["export", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES), "-f", "ids"],
    "fit": ["fit", str(GBUFFER), "-p", "unreal-gbuffer", "--gt", "stencil", "--class", "foliage=1,2"],
}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize(("args", "message"), [
    (["--scheduler", "tcp://127.0.0.1:8786", "--jobs", "2"], "--jobs and --scheduler exclude each other"),
    (["--scheduler", "no-port-here"], "is not a Dask scheduler address"),
    (["--scheduler", "http://127.0.0.1:8786"], "unknown address scheme 'http'"),
], ids=["with-jobs", "no-port", "bad-scheme"])
def test_scheduler_usage_errors_exit_2(command: str, args: list[str], message: str, tmp_path: Path) -> None:
    out = tmp_path / ("out.toml" if command == "fit" else "out")
    result = CliRunner().invoke(cli, [*COMMANDS[command], *args, "-o", str(out)])
    assert result.exit_code == 2 and message in result.stderr, result.stderr
    assert not out.exists()


def test_scheduler_without_dask_installed_says_what_to_install(monkeypatch: pytest.MonkeyPatch,
                                                               tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` now fails as if absent
    result = CliRunner().invoke(cli, ["fit", str(GBUFFER), "-p", "unreal-gbuffer", "--gt", "stencil",
                                      "--class", "foliage=1,2", "--scheduler", "tcp://127.0.0.1:8786",
                                      "-o", str(tmp_path / "fitted.toml")])
    assert result.exit_code == 2 and "pip install 'gbuftools[dask]'" in result.stderr, result.stderr


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        result = CliRunner().invoke(cli, ["export", str(GBUFFER), "-p", "unreal-gbuffer", "-r", str(RULES),
                                          "-f", "ids", "--scheduler", address, "-o", str(tmp_path / "out")])
    assert result.exit_code == 3, result.stderr
    assert f"gbuf: error: cannot reach the Dask scheduler at '{address}'" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "out").exists()


def test_a_cluster_that_goes_away_mid_run_is_a_clear_error(captures: dict[str, Path]) -> None:
    rules = load_rules(RULES)
    cap = open_capture(captures["good"], "unreal-gbuffer", channels=rules_channels(rules, gt_dir=None))
    lone = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                    dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    done = []

    def run_and_stop_the_cluster_after_two() -> None:
        for fid, _, _ in map_frames(cap, ("score", rules, None, None), 1, scheduler=lone.scheduler_address):
            done.append(fid)
            if len(done) == 2:
                lone.close()

    # The client gives up reconnecting after distributed.comm.timeouts.connect.
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}), \
            pytest.raises(SchedulerError, match=r"lost the Dask cluster at tcp://127\.0\.0\.1:\d+ after 2 of 12"):
        run_and_stop_the_cluster_after_two()
    assert done == ["frame0000", "frame0001"]


def test_fit_scores_on_the_cluster_equal_a_local_fit(cluster: distributed.LocalCluster,
                                                     client: distributed.Client) -> None:
    from gbuftools.fit import fit_rules

    classes = (("foliage", (1, 2)), ("metal", (3,)), ("crate", (4,)))
    local, remote = (fit_rules(GBUFFER, profile="unreal-gbuffer", classes=classes, gt="stencil", scheduler=s)
                     for s in (None, cluster.scheduler_address))
    assert local.text.split("format =", 1)[1] == remote.text.split("format =", 1)[1]
    for split in ("train", "held_out"):
        assert local.scores[split].counts.tolist() == remote.scores[split].counts.tolist()


def test_dir_functions_on_the_cluster_equal_a_local_run(captures: dict[str, Path],
                                                        cluster: distributed.LocalCluster,
                                                        client: distributed.Client, tmp_path: Path) -> None:
    rules = load_rules(RULES)
    profile = load_profile("unreal-gbuffer")
    reports = []
    for scheduler in (None, cluster.scheduler_address):
        doc = evaluate_dir(captures["broken"], profile=profile, rules=rules, scheduler=scheduler).to_dict()
        doc.pop("timing")
        for frame in doc["frames"]:
            frame.pop("timing")
        reports.append(doc)
    assert reports[0] == reports[1] and reports[0]["failed_frames"]
    for name, run in (("segment", segment_dir), ("decode", decode_dir)):
        kwargs: dict[str, Any] = {"rules": rules} if name == "segment" else {}
        outs = []
        for where, scheduler in (("local", None), ("cluster", cluster.scheduler_address)):
            written = run(captures["broken"], tmp_path / f"{name}-{where}", profile=profile, scheduler=scheduler,
                          **kwargs)
            assert [f for f, _ in written.failed] == ["frame0005"]
            outs.append({k: v for k, v in _files(tmp_path / f"{name}-{where}").items()
                         if not Path(k).name.startswith((".", "gbuf-"))})
        assert outs[0] == outs[1] and outs[0]


def _exit_worker(cap: Any, job: tuple[Any, ...], index: int) -> None:
    """A frame task that takes its worker process down, as a crash in native code would."""
    os._exit(70)


def test_a_frame_that_kills_its_workers_is_named(captures: dict[str, Path]) -> None:
    import cloudpickle

    rules = load_rules(RULES)
    cap = open_capture(captures["good"], "unreal-gbuffer", channels=rules_channels(rules, gt_dir=None))
    # Workers cannot import this test module: send its task by value.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        lone = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                        dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    try:
        with pytest.raises(SchedulerError, match="frame frame0000 was running on each of the Dask workers that died"):
            list(map_frames(cap, ("score", rules, None, None), 1, _exit_worker, scheduler=lone.scheduler_address))
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
        lone.close()


def test_workers_of_another_gbuftools_version_are_refused(captures: dict[str, Path], monkeypatch: pytest.MonkeyPatch,
                                                          cluster: distributed.LocalCluster,
                                                          client: distributed.Client) -> None:
    import gbuftools.distributed

    monkeypatch.setattr(gbuftools.distributed, "__version__", "0.0.1")  # this process; the workers keep theirs
    rules = load_rules(RULES)
    cap = open_capture(captures["good"], "unreal-gbuffer", channels=rules_channels(rules, gt_dir=None))
    with pytest.raises(SchedulerError, match=r"runs gbuftools \S+, this process 0\.0\.1; install the same version"):
        next(map_frames(cap, ("score", rules, None, None), 1, scheduler=cluster.scheduler_address))


def test_a_frame_task_error_comes_through_unchanged(captures: dict[str, Path], cluster: distributed.LocalCluster,
                                                    client: distributed.Client, tmp_path: Path) -> None:
    rules = load_rules(RULES)
    cap = open_capture(captures["good"], "unreal-gbuffer", channels=[*rules.channels, "base_color"])
    job = ("segment", tmp_path / "no-such-staging-folder", rules)  # every write fails
    raised = []
    for scheduler in (None, cluster.scheduler_address):
        with pytest.raises(OSError) as err:  # noqa: PT011 - the local run decides the type; the cluster must match
            list(map_frames(cap, job, 1, scheduler=scheduler))
        raised.append((type(err.value), str(err.value)))
    assert raised[0] == raised[1] and "no-such-staging-folder" in raised[0][1]
    assert not issubclass(raised[1][0], SchedulerError)


def test_a_run_waits_for_workers_that_join_late(captures: dict[str, Path], monkeypatch: pytest.MonkeyPatch,
                                                caplog: pytest.LogCaptureFixture) -> None:
    import threading

    import gbuftools.distributed

    # As a dask-jobqueue cluster whose jobs are still queued: no worker when the run starts.
    monkeypatch.setattr(gbuftools.distributed, "RECOUNT_SECONDS", 0.2)
    monkeypatch.setattr(gbuftools.distributed, "NO_WORKER_WARNING", 0.4)
    rules = load_rules(RULES)
    cap = open_capture(captures["good"], "unreal-gbuffer", channels=rules_channels(rules, gt_dir=None))
    job = ("score", rules, None, None)
    empty = distributed.LocalCluster(n_workers=0, threads_per_worker=1, processes=True, host="127.0.0.1",
                                     dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    late = threading.Timer(1.5, empty.scale, args=(1,))
    try:
        late.start()
        remote = list(map_frames(cap, job, 1, scheduler=empty.scheduler_address))
    finally:
        late.cancel()
        empty.close()
    assert _scores(remote) == _scores(list(map_frames(cap, job, 1)))
    assert any("has no worker" in r.getMessage() for r in caplog.records)


def test_a_worker_with_several_task_threads_on_numbas_workqueue_layer_is_refused() -> None:
    # workqueue aborts the process when two threads launch parallel kernels at once; a worker
    # with several task threads would die frame after frame. Run in a process of its own, as
    # numba picks its threading layer once.
    script = (
        "from gbuftools.pipeline import warm_up\n"
        "from gbuftools.distributed import _refuse_shared_workqueue\n"
        "from gbuftools.errors import SchedulerError\n"
        "warm_up()\n"
        "_refuse_shared_workqueue('tcp://w:1', 1)\n"
        "try:\n"
        "    _refuse_shared_workqueue('tcp://w:1', 4)\n"
        "except SchedulerError as err:\n"
        "    print(err)\n"
    )
    env = {**os.environ, "NUMBA_THREADING_LAYER": "workqueue"}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "runs 4 task threads" in done.stdout and "--nthreads 1" in done.stdout, done.stdout


def test_a_frame_task_on_a_worker_of_another_version_is_refused() -> None:
    # A worker that joins after the start-up check must not compute frames either.
    from gbuftools.distributed import _run

    with pytest.raises(SchedulerError, match=r"runs gbuftools \S+, the run 0\.0\.1; install the same version"):
        _run({}, None, lambda *a: a, (), 0, "0.0.1")


def test_an_evaluation_on_the_cluster_may_keep_its_manifest_in_memory(captures: dict[str, Path],
                                                                      cluster: distributed.LocalCluster,
                                                                      client: distributed.Client, memory: str) -> None:
    # Scoring writes no file: the manifest is this process's to write, wherever it goes.
    rules, profile = load_rules(RULES), load_profile("unreal-gbuffer")
    local = evaluate_dir(captures["good"], profile=profile, rules=rules, jobs=1)
    remote = evaluate_dir(captures["good"], profile=profile, rules=rules, manifest=f"{memory}/r.gbuf-manifest.json",
                          scheduler=cluster.scheduler_address)
    assert [f.confusion.counts.tolist() for f in remote.frames] == [f.confusion.counts.tolist() for f in local.frames]
