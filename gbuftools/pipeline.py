"""The library's tools over capture folders: open, decode, segment, evaluate and inspect."""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import logging
import os
import secrets
import shutil
import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gbuftools._malloc import keep_freed_memory
from gbuftools._typing import AnyArray, IndexArray
from gbuftools.channels import CHANNELS
from gbuftools.classify import (
    CodedTruth,
    LabelMap,
    class_names,
    classify,
    coded_truth,
    truth_from_channel,
    truth_from_labels,
)
from gbuftools.decode import channels_to_decode, decode, read_frame_targets, run_checks
from gbuftools.errors import (
    CaptureError,
    GbufError,
    LossyCompressionWarning,
    NoMatchingProfileError,
    OutputError,
    OutputExistsError,
    RulesError,
)
from gbuftools.frame import Frame
from gbuftools.io import read_label_image, read_raw, write_bytes_atomic, write_exr, write_image
from gbuftools.io.capture import FrameFiles, camera_for, find_frames
from gbuftools.manifest import (
    MANIFEST,
    STAGING_PREFIX,
    Journal,
    RunState,
    check_settings,
    input_facts,
    inputs_unchanged,
    journal_for,
    load_state,
    make_settings,
    output_facts,
    outputs_intact,
    remove_stale,
    signals_deferred,
    write_manifest,
)
from gbuftools.metrics import DEFAULT_BOUNDARY_TOLERANCE, BoundaryCounts, Confusion, boundary_counts
from gbuftools.profiles import OPS, Profile, discover, load_profile
from gbuftools.report import FrameResult, Report
from gbuftools.rules import RuleSet

log = logging.getLogger("gbuftools")

Progress = Callable[[str], None]
LABEL_EXTENSIONS = ("png", "tif", "tiff")


@dataclass(frozen=True, slots=True)
class Capture:
    """A capture folder read through a profile: its frames, in natural order.

    ``channels`` limits decoding to what a job needs, so only the targets
    holding those channels are ever opened.
    """

    path: Path
    profile: Profile
    frames: tuple[FrameFiles, ...]
    channels: tuple[str, ...]
    camera: Mapping[str, float] = field(default_factory=dict)
    requested: bool = True

    @property
    def targets(self) -> list[str]:
        return self.profile.targets_for(set(self.channels))

    def frame_ids(self) -> list[str]:
        return [f.frame_id for f in self.frames]

    def _plan(self, frame: FrameFiles) -> tuple[tuple[str, ...], list[str]]:
        """Channels and targets to read for a frame. Channels that were not asked for
        by name are skipped when their optional target is absent from this frame."""
        if self.requested:
            return self.channels, self.targets
        absent = {t for t in self.targets if t not in frame.files and self.profile.targets[t].optional}
        channels = tuple(n for n in self.channels if not set(self.profile.targets_for({n})) & absent)
        return channels, [t for t in self.targets if t not in absent]

    def read(self, frame: FrameFiles, timing: dict[str, float] | None = None) -> Frame:
        """Read and decode one frame; stage times go into ``timing`` when given."""
        t0 = time.perf_counter()
        channels, targets = self._plan(frame)
        raw = read_frame_targets(self.profile, frame, targets)
        camera, _ = camera_for(self.path, frame, dict(self.camera), required=self.profile.camera_required)
        for target in raw.values():
            if target.lossy:
                warnings.warn(LossyCompressionWarning(
                    f"{target.path}: lossy EXR compression shifts material values (by up to 0.03 "
                    "in roughness/metallic/specular on a test frame) and so mask labels; capture "
                    "with ZIP, PIZ or no compression"), stacklevel=2)
        t1 = time.perf_counter()
        decoded = decode(self.profile, raw, camera=camera, channels=channels, frame_id=frame.frame_id)
        if timing is not None:
            timing["read"] = t1 - t0
            timing["decode"] = time.perf_counter() - t1
        return decoded

    def __iter__(self) -> Iterator[Frame]:
        for f in self.frames:
            yield self.read(f)

    def __len__(self) -> int:
        return len(self.frames)


def open_capture(path: str | Path, profile: Profile | str, *, channels: Iterable[str] | None = None,
                 camera: Mapping[str, float] | None = None,
                 options: Mapping[str, str] | None = None) -> Capture:
    """Find the frames of a capture folder.

    Parameters
    ----------
    path
        The capture folder (flat ``<frame>_GBufferA.exr`` or ``<frame>/GBufferA.exr``).
    profile
        A loaded profile or a profile id.
    channels
        Canonical channels to decode (all the profile decodes when None).
    camera
        Camera parameters that override the capture's ``camera.json``.
    options
        Profile options, when ``profile`` is an id.

    Examples
    --------
    >>> cap = open_capture("sample_dumps/unreal-gbuffer", "unreal-gbuffer")  # doctest: +SKIP
    >>> frame = next(iter(cap))  # doctest: +SKIP
    """
    keep_freed_memory()
    prof = _profile(profile, options)
    names = tuple(channels_to_decode(prof, channels))
    frames = _frames(prof, path, prof.targets_for(set(names)))
    for frame in frames:
        for refusal in prof.refuse:
            if refusal.target in frame.files:
                raise CaptureError(f"{frame.files[refusal.target]}: frame {frame.frame_id} cannot be "
                                   f"decoded by profile {prof.id}: {refusal.reason}")
    return Capture(Path(path), prof, tuple(frames), names, dict(camera or {}), channels is not None)


def _profile(profile: Profile | str, options: Mapping[str, str] | None = None) -> Profile:
    return load_profile(profile, options=dict(options or {})) if isinstance(profile, str) else profile


def _frames(profile: Profile, path: str | Path, needed: Iterable[str]) -> list[FrameFiles]:
    return find_frames(Path(path), {t: s.files for t, s in profile.targets.items()}, profile.extensions,
                       needed=needed, profile_id=profile.id)


def label_file(gt_dir: Path, frame_id: str) -> Path:
    """The label image ``<gt_dir>/<frame>.{png,tif,tiff}`` of a frame."""
    for ext in LABEL_EXTENSIONS:
        candidate = gt_dir / f"{frame_id}.{ext}"
        if candidate.is_file():
            return candidate
    raise CaptureError(f"{gt_dir}: no label image for frame {frame_id} "
                       f"(looked for {frame_id}.{{{','.join(LABEL_EXTENSIONS)}}})")


def rules_channels(rules: RuleSet, *, gt_dir: Path | None) -> list[str]:
    """Channels a scoring run decodes: those the boxes read, plus the truth channel."""
    names = list(rules.channels)
    if gt_dir is None and rules.ground_truth is not None:
        names.append(rules.ground_truth.channel)
    return names


def refuse_undecodable(rules: RuleSet, profile: Profile, channels: Iterable[str]) -> None:
    """A channel of ``channels`` (read by the rules) that the profile has no way to decode is
    the rules' mistake: name the rules file and the key that reads it. (A channel the profile
    decodes only under an option is left to ``channels_to_decode``, which names the option.)"""
    for name in channels:
        if name not in profile.all_channels and name not in profile.all_derived:
            raise RulesError(f"{rules.path}: {rules.key_of(name)}: profile {profile.id} does not decode "
                             f"channel {name!r}; it decodes: {', '.join(profile.decodable)}")


def frame_truth(frame: Frame, rules: RuleSet, gt_dir: Path | None) -> IndexArray:
    """Truth class indices (0 = none, -1 = ignored) of a decoded frame, as ``evaluate`` reads them:
    the rules' ``[ground_truth]`` channel, or the label image in ``gt_dir``."""
    if gt_dir is None:
        return truth_from_channel(frame, rules)
    path = label_file(gt_dir, frame.id)
    labels = read_label_image(path)
    if labels.shape != frame.size:
        raise CaptureError(f"{path}: label image is {labels.shape[0]}x{labels.shape[1]} but frame {frame.id} is "
                           f"{frame.size[0]}x{frame.size[1]}")
    return truth_from_labels(labels, rules, source=str(path))


def score_frame(capture: Capture, frame: FrameFiles, rules: RuleSet, *, gt_dir: Path | None = None,
                boundary_tolerance: int | None = DEFAULT_BOUNDARY_TOLERANCE) -> tuple[Frame, LabelMap, FrameResult]:
    """Read, decode, classify and score one frame; boundary counts at ``boundary_tolerance`` px
    unless it is None."""
    timing: dict[str, float] = {}
    decoded = capture.read(frame, timing)
    t0 = time.perf_counter()
    truth: IndexArray | CodedTruth
    if gt_dir is not None:
        label_path = label_file(gt_dir, frame.frame_id)
        labels = read_label_image(label_path)
        if labels.shape != decoded.size:
            raise CaptureError(f"{label_path}: label image is {labels.shape[0]}x{labels.shape[1]} but "
                               f"frame {frame.frame_id} is {decoded.size[0]}x{decoded.size[1]}")
        timing["read"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        truth = truth_from_labels(labels, rules, source=str(label_path))
    else:
        truth = coded_truth(decoded, rules) or truth_from_channel(decoded, rules)
    label_map, conf = classify(decoded, rules, truth=truth)
    assert conf is not None
    boundary = None
    if boundary_tolerance is not None:
        boundary = boundary_counts(
            label_map.labels, truth.indices() if isinstance(truth, CodedTruth) else truth,
            class_ids=(0, *(c.id for c in rules.classes)), names=conf.names, tolerance=boundary_tolerance,
            ignore=tuple(i + 1 for i, c in enumerate(rules.classes) if c.ignore_in_eval))
    timing["classify_score"] = time.perf_counter() - t0
    return decoded, label_map, FrameResult(frame.frame_id, conf, timing, boundary)


def warm_up() -> None:
    """Load (or compile) the kernel before timing, so frame 1 does not carry its cost."""
    from gbuftools.kernels import classify_confusion

    one = np.zeros((1, 1, 1), np.float32)
    classify_confusion(one, np.ones((1, 1), bool), np.zeros((1, 1), np.float32), np.ones((1, 1), np.float32),
                       np.ones(1, np.int32), np.array([0, 1], np.uint16), np.zeros((1, 1), np.int32))
    boundary_counts(np.zeros((1, 1), np.uint16), np.zeros((1, 1), np.int32), class_ids=(0,), names=("unlabelled",))


def evaluate_dir(path: str | Path, *, profile: Profile | str, rules: RuleSet, gt_dir: str | Path | None = None,
                 camera: Mapping[str, float] | None = None, progress: Progress | None = None,
                 boundary_tolerance: int | None = DEFAULT_BOUNDARY_TOLERANCE, fail_fast: bool = False,
                 jobs: int | None = 1, manifest: str | Path | None = None, resume: bool = False,
                 overwrite: bool = False, scheduler: str | None = None) -> Report:
    """Score every frame of a capture against its ground truth.

    Truth comes from the rules' ``[ground_truth]`` channel, or from label
    images ``<gt_dir>/<frame>.png`` holding class ids, which take precedence.
    Boundary F is scored at ``boundary_tolerance`` pixels (None skips it). A frame that
    cannot be read or decoded (a corrupt file, a missing target, invalid pixels) is
    listed in ``Report.failed`` with its error and the others are scored, unless
    ``fail_fast``, which raises at the first.

    ``jobs`` processes score the frames (None: one per core for a capture long enough to
    repay starting them, see :func:`resolve_jobs`); results come in frame order and are the
    same at any ``jobs``, except the timing fields. With ``scheduler`` (a Dask scheduler's
    address) the cluster's workers score them instead (see :func:`map_frames`).

    With ``manifest`` (a path, see :func:`report_manifest`), each frame's result is journaled
    beside it as it comes and compacted into it at the end, so a killed run can be finished:
    ``resume`` takes the frames done and unchanged from it and scores the rest, giving the
    report of an uninterrupted run except the timing fields. An existing manifest is refused
    unless ``resume`` or ``overwrite`` is given.
    """
    profile = _profile(profile)
    gt = Path(gt_dir) if gt_dir is not None else None
    if gt is None and rules.ground_truth is None:
        raise CaptureError(f"{rules.path}: no ground truth: add a [ground_truth] table or pass --gt-dir")
    if gt is not None and not gt.is_dir():
        raise CaptureError(f"{gt}: ground-truth folder not found")
    refuse_undecodable(rules, profile, rules_channels(rules, gt_dir=gt))
    cap = open_capture(path, profile, channels=rules_channels(rules, gt_dir=gt), camera=camera)
    names = class_names(rules)
    results = []
    failed = []
    if manifest is None:
        job: tuple[Any, ...] = ("score", rules, gt, boundary_tolerance)
        for frame_id, result, error in map_frames(cap, job, resolve_jobs(jobs, cap), scheduler=scheduler):
            if result is not None:
                results.append(result)
            else:
                if fail_fast:
                    raise error
                log.warning("frame %s failed: %s", frame_id, error)
                failed.append((frame_id, str(error)))
            if progress:
                progress(frame_id)
    else:
        run = make_settings("evaluate", profile=profile, rules=rules, options={
            "camera": dict(sorted((camera or {}).items())), "ground_truth": str(gt) if gt else None,
            "boundary_tolerance": boundary_tolerance})
        state, _, _ = _run_frames(cap, Path(manifest), run, ("score", rules, gt, boundary_tolerance, True), gt=gt,
                                  overwrite=overwrite, resume=resume, fail_fast=fail_fast, progress=progress,
                                  jobs=jobs, scheduler=scheduler)
        for frame in cap.frames:
            record = state.frames[frame.frame_id]
            if record["status"] == "done":
                results.append(_result_from_doc(frame.frame_id, record["result"], names))
            else:
                failed.append((frame.frame_id, record["error"]))
    scored = tuple(i + 1 for i, c in enumerate(rules.classes) if not c.ignore_in_eval)
    return Report(
        frames=tuple(results), class_names=names, class_ids=(0, *(c.id for c in rules.classes)),
        scored=scored,
        profile={"id": profile.id, "digest": profile.digest, "options": dict(profile.selected)},
        rules={"id": rules.id, "digest": rules.digest, "path": rules.path, "scored": list(scored)},
        inputs={"capture": str(path), "ground_truth": str(gt) if gt else
                f"channel {rules.ground_truth.channel}" if rules.ground_truth else None},
        failed=tuple(failed),
    )


def report_manifest(report: Path) -> Path:
    """The manifest of an evaluation whose report goes to ``report``: ``<stem>.gbuf-manifest.json`` beside it."""
    return report.with_name(f"{report.stem}.{MANIFEST}")


def _result_doc(result: FrameResult) -> dict[str, Any]:
    return {"confusion": result.confusion.counts.tolist(), "ignored_pixels": int(result.confusion.ignored),
            "timing": dict(result.timing),
            "boundary": None if result.boundary is None else
            {"counts": result.boundary.counts.tolist(), "tolerance": int(result.boundary.tolerance)}}


def _result_from_doc(frame_id: str, doc: Mapping[str, Any], names: tuple[str, ...]) -> FrameResult:
    boundary = doc.get("boundary")
    return FrameResult(frame_id, Confusion(np.array(doc["confusion"], dtype=np.int64), names,
                                           int(doc["ignored_pixels"])), dict(doc.get("timing", {})),
                       None if boundary is None else
                       BoundaryCounts(np.array(boundary["counts"], dtype=np.int64).reshape(len(names), 4), names,
                                      int(boundary["tolerance"])))


# Starting a worker process (imports, kernel cache) costs about a second; below this many
# frames per worker, one process with a numba thread per core is faster.
MIN_FRAMES_PER_JOB = 8


def resolve_jobs(jobs: int | None, capture: Capture) -> int:
    """Worker processes for a run: ``jobs`` itself, or for None one per core when the capture
    has at least MIN_FRAMES_PER_JOB frames per core, else 1 (in this process, every core
    as a kernel thread)."""
    if jobs is not None:
        if jobs < 1:
            raise ValueError(f"jobs: expected a positive number of processes, found {jobs}")
        return jobs
    cores = os.cpu_count() or 1
    return cores if len(capture.frames) >= MIN_FRAMES_PER_JOB * cores else 1


_WORKER: dict[str, Any] = {}


FrameTask = Callable[[Capture, tuple[Any, ...], int], tuple[str, Any, "CaptureError | None"]]


def _die_with(parent: int) -> None:
    """End this worker when the process that started it dies. A parent killed by SIGKILL (or
    the OOM killer) cannot shut its pool down, and its idle workers would otherwise wait for
    work for ever; Linux sends them SIGTERM instead (prctl PR_SET_PDEATHSIG)."""
    if sys.platform != "linux":
        return
    import ctypes

    pr_set_pdeathsig = 1
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM))
    if os.getppid() != parent:
        # The parent died before the request took effect.
        os._exit(1)


def _worker_init(capture: Capture, job: tuple[Any, ...], threads: int, task: FrameTask, parent: int) -> None:
    _die_with(parent)
    # Set before the kernels load in this process: numba reads its thread count once, and
    # jobs x threads must not exceed the cores.
    os.environ["NUMBA_NUM_THREADS"] = str(threads)
    os.environ["GBUFTOOLS_IO_THREADS"] = str(threads)
    keep_freed_memory()
    warm_up()
    _WORKER["capture"], _WORKER["job"], _WORKER["task"] = capture, job, task


def _worker_task(index: int) -> tuple[str, Any, CaptureError | None]:
    return _WORKER["task"](_WORKER["capture"], _WORKER["job"], index)


def _frame_inputs(cap: Capture, frame: FrameFiles, gt: Path | None = None) -> list[Path]:
    """The files a frame's outputs depend on: the targets read, the camera files and its label image."""
    _, targets = cap._plan(frame)
    paths = [frame.files[t] for t in targets if t in frame.files]
    cameras = [cap.path / "camera.json", frame.folder / "camera.json", cap.path / f"{frame.frame_id}_camera.json"]
    paths += [p for p in cameras if p.is_file()]
    if gt is not None:
        with contextlib.suppress(CaptureError):
            paths.append(label_file(gt, frame.frame_id))
    return sorted(set(paths))


def _hash_inputs(cap: Capture, frame: FrameFiles, gt: Path | None = None) -> dict[str, dict[str, Any]]:
    try:
        return input_facts(cap.path, _frame_inputs(cap, frame, gt))
    except GbufError:
        raise
    except OSError as err:
        raise CaptureError(f"{err.filename or cap.path}: frame {frame.frame_id}: cannot read the file to record "
                           f"it in the manifest: {err.strerror or err}") from err


def _stage(staging: Path, name: str, frame_id: str, write: Callable[[Path], None]) -> dict[str, Any]:
    """Write one output of a frame into the staging folder and return its size and content hash.

    A failure to write (a full disk, a lost permission) is no fault of the frame: it is an
    OutputError naming the file in the output folder, and it ends the run."""
    path = staging / name
    try:
        write(path)
        return output_facts(path)
    except (OSError, RuntimeError) as err:  # OpenEXR reports a failed write as RuntimeError
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        raise OutputError(f"{staging.parent / name}: cannot write frame {frame_id}: {reason}") from err


def _frame_task(cap: Capture, job: tuple[Any, ...], index: int) -> tuple[str, Any, CaptureError | None]:
    """One frame of a job. ("score", rules, gt_dir, tolerance) returns its FrameResult, and with a
    fifth item True (FrameResult, its inputs' facts, seconds spent hashing them). ("decode", staging)
    and ("segment", staging, rules) write its files into the staging folder (on the output's file
    system, so a worker writes them where the run moves them) and return its manifest record's
    inputs, outputs and per-stage seconds. A CaptureError is the frame's failure; a failed write
    raises OutputError, which ends the run."""
    kind, *args = job
    frame = cap.frames[index]
    try:
        if kind == "score":
            rules, gt, tolerance, *record = args
            result = score_frame(cap, frame, rules, gt_dir=gt, boundary_tolerance=tolerance)[2]
            if not (record and record[0]):
                return frame.frame_id, result, None
            t0 = time.perf_counter()
            facts = _hash_inputs(cap, frame, gt)
            return frame.frame_id, (result, facts, time.perf_counter() - t0), None
        staging = args[0]
        seconds: dict[str, float] = {}
        decoded = cap.read(frame, seconds)
        writes: dict[str, Callable[[Path], None]]
        if kind == "decode":
            channels = frame_to_exr_channels(decoded)
            writes = {f"{frame.frame_id}.exr": lambda p: write_exr(p, channels)}
        else:
            rules = args[1]
            t0 = time.perf_counter()
            label_map, _ = classify(decoded, rules)
            overlay = preview(decoded, label_map, rules)
            seconds["classify"] = time.perf_counter() - t0
            writes = {f"{frame.frame_id}.png": lambda p: write_image(p, label_map.labels),
                      f"{frame.frame_id}_preview.png": lambda p: write_image(p, overlay)}
        t0 = time.perf_counter()
        outputs = {name: _stage(staging, name, frame.frame_id, write) for name, write in writes.items()}
        t1 = time.perf_counter()
        inputs = _hash_inputs(cap, frame)
        seconds["write"] = t1 - t0
        seconds["hash_inputs"] = time.perf_counter() - t1
        return frame.frame_id, {"inputs": inputs, "outputs": outputs, "seconds": seconds}, None
    except CaptureError as err:
        return frame.frame_id, None, err


def map_frames(capture: Capture, job: tuple[Any, ...], jobs: int, task: FrameTask | None = None, *,
               scheduler: str | None = None) -> Iterator[tuple[str, Any, CaptureError | None]]:
    """``task(capture, job, i)`` for every frame i, in ``jobs`` processes: (frame id, result or
    None, its error or None), in frame order. ``task`` must be a module-level function (the
    workers import it); by default the score / decode / segment tasks of this module.

    With ``scheduler`` (a Dask scheduler's address, e.g. ``tcp://host:8786``) the cluster's
    workers run the frames instead and ``jobs`` is ignored: see :mod:`gbuftools.distributed`.
    The capture and any paths in ``job`` must be on a file system the workers share."""
    task = task or _frame_task
    if scheduler is not None:
        from dataclasses import replace

        from gbuftools.distributed import map_tasks

        # A worker runs in a folder of its own: it gets every path absolute (the jobs hold
        # theirs, output and label folders, as top-level items).
        capture = replace(capture, path=capture.path.absolute(), frames=tuple(
            replace(f, files={t: p.absolute() for t, p in f.files.items()}, folder=f.folder.absolute())
            for f in capture.frames))
        job = tuple(item.absolute() if isinstance(item, Path) else item for item in job)
        yield from map_tasks(scheduler, task, (capture, job), [f.frame_id for f in capture.frames],
                             setup=warm_up, where=str(capture.path))
        return
    if jobs == 1:
        warm_up()
        for i in range(len(capture.frames)):
            yield task(capture, job, i)
        return
    import concurrent.futures
    import multiprocessing

    threads = max(1, (os.cpu_count() or 1) // jobs)
    # spawn, not fork: a forked child inherits the parent's OpenMP thread pool in an unusable
    # state once a parallel kernel has run.
    with concurrent.futures.ProcessPoolExecutor(
            max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init, initargs=(capture, job, threads, task, os.getpid())) as pool:
        try:
            yield from pool.map(_worker_task, range(len(capture.frames)))
        except concurrent.futures.process.BrokenProcessPool as err:
            raise CaptureError(f"{capture.path}: a worker process died ({err}); rerun with --jobs 1 to see "
                               "the frame that kills it") from err
        finally:
            pool.shutdown(cancel_futures=True)


def _refuse_linked_folders(out: Path, names: Iterable[str]) -> None:
    """Refuse a sub-folder of ``out`` that outputs go into and that is a symlink: a file moved
    into it would land wherever the link leads, outside the output folder."""
    folders = {parent for name in names for parent in Path(name).parents if parent != Path()}
    for folder in sorted(folders):
        if (out / folder).is_symlink():
            raise OutputError(f"{out / folder}: is a symlink (to {(out / folder).resolve()}); outputs go only "
                              f"into folders inside {out}: remove the link or choose another --output")


def _refuse_shared_names(folder: Path, frames: Iterable[FrameFiles], files: Callable[[FrameFiles], list[str]],
                         fixed: Iterable[str]) -> None:
    """Refuse a run in which two frames, or a frame and the run itself, would write one file
    (frames ``f`` and ``f_preview`` of segment): one would silently replace the other."""
    owner = {name: "the run's own file" for name in fixed}
    for frame in frames:
        for name in files(frame):
            other = owner.setdefault(name, f"frame {frame.frame_id}")
            if other != f"frame {frame.frame_id}":
                raise OutputError(f"{folder / name}: {other} and frame {frame.frame_id} would both write this "
                                  "file; rename one of them")


@contextlib.contextmanager
def staged_output(out: Path, names: Iterable[str], *, overwrite: bool,
                  skipped: set[str] | None = None) -> Iterator[Path]:
    """Yield a staging folder inside ``out``; on success move every file into ``out``.

    A run that fails part-way leaves ``out`` as it was: no frame of it appears,
    and existing files are replaced only with ``overwrite`` and only at the end.
    Names the block adds to ``skipped`` (the files of frames it skipped) are not moved,
    and an existing file of that name is left as it was.
    """
    names = list(names)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{out}: cannot create the output folder: {err.strerror or err}") from err
    clash = [n for n in names if (out / n).exists()]
    if clash and not overwrite:
        raise OutputExistsError(f"{out}: {len(clash)} output file(s) exist already (e.g. {clash[0]}); "
                                "pass --overwrite to replace them")
    _refuse_linked_folders(out, names)
    staging = out / f".gbuf-staging-{secrets.token_hex(4)}"
    try:
        staging.mkdir()
        yield staging
        for name in names:
            if skipped is None or name not in skipped:
                (staging / name).replace(out / name)
    except GbufError:
        raise  # a bad frame read inside the block (CaptureError is an OSError too) keeps its message
    except OSError as err:
        raise OutputError(f"{out}: cannot write outputs: {err.strerror or err}") from err
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def write_report(report: Report, path: Path, *, overwrite: bool = False) -> None:
    """Write a report's JSON document atomically, refusing to replace a file unless asked."""
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path}: exists already; pass --overwrite to replace it")
    try:
        write_bytes_atomic(path, (json.dumps(report.to_dict(), indent=2, allow_nan=False) + "\n").encode())
    except OSError as err:
        raise OutputError(f"{path}: cannot write the report: {err.strerror or err}") from err


class Written(list[Path]):
    """The files a run wrote, in order; ``frames`` is how many frames the run had, and
    ``failed`` lists (frame id, error) of those it skipped because they could not be read.
    ``kept`` names the frames a resumed run found done and unchanged, ``redone`` the others."""

    def __init__(self, paths: Iterable[Path], frames: int, failed: list[tuple[str, str]],
                 kept: tuple[str, ...] = (), redone: tuple[str, ...] = ()) -> None:
        super().__init__(paths)
        self.frames = frames
        self.failed = failed
        self.kept = kept
        self.redone = redone


# Per-stage seconds a manifest's summary averages over the frames done.
_STAGES = ("read", "decode", "classify", "classify_score", "write", "hash_inputs")


def _summary(state: RunState) -> dict[str, Any]:
    done = [r for r in state.frames.values() if r.get("status") == "done"]
    stages = [s for s in _STAGES if any(s in r.get("seconds", {}) for r in done)]
    return {"seconds_per_frame": {s: sum(r["seconds"].get(s, 0.0) for r in done) / len(done) for s in stages}
            if done else {}}


def _kept_frames(cap: Capture, state: RunState, folder: Path, files: Callable[[FrameFiles], list[str]],
                 gt: Path | None) -> dict[str, dict[str, Any]]:
    """Frames of an earlier run that need no redoing: done, inputs unchanged, outputs intact."""
    kept = {}
    for frame in cap.frames:
        record = state.frames.get(frame.frame_id)
        if record is None or record.get("status") != "done":
            continue
        now = inputs_unchanged(record.get("inputs", {}), cap.path, _frame_inputs(cap, frame, gt))
        outputs = record.get("outputs", {})
        if now is None or sorted(outputs) != sorted(files(frame)) or not outputs_intact(outputs, folder):
            continue
        kept[frame.frame_id] = {**record, "inputs": now}
    return kept


def _drop_vanished(folder: Path, state: RunState, current: set[str]) -> None:
    """Frames gone from the capture leave the manifest; their outputs are deleted when they are
    still the files the manifest recorded (a file changed since is left alone)."""
    for frame_id, record in state.frames.items():
        if frame_id in current:
            continue
        removed = []
        for name, facts in record.get("outputs", {}).items():
            path = folder / name
            if Path(name).name == name and path.is_file() and outputs_intact({name: facts}, folder):
                try:
                    path.unlink()
                except OSError as err:
                    raise OutputError(f"{path}: cannot remove the output of frame {frame_id}, which is gone from "
                                      f"the capture: {err.strerror or err}") from err
                removed.append(name)
        log.info("frame %s is gone from the capture: dropped from the manifest%s", frame_id,
                 f", removed {', '.join(removed)}" if removed else "")


def _commit(staging: Path, folder: Path, name: str) -> None:
    try:
        (staging / name).replace(folder / name)
    except OSError as err:
        raise OutputError(f"{folder / name}: cannot move the finished file into place: {err.strerror or err}") from err


def _run_frames(cap: Capture, manifest: Path, run: dict[str, Any], job: tuple[Any, ...], *,
                files: Callable[[FrameFiles], list[str]] | None = None, aggregates: Mapping[str, bytes] | None = None,
                gt: Path | None = None, overwrite: bool, resume: bool, fail_fast: bool,
                progress: Progress | None, jobs: int | None,
                scheduler: str | None = None) -> tuple[RunState, list[tuple[str, str]], tuple[str, ...]]:
    """Run a job over the frames, committing each as it comes: its files move from staging into
    the manifest's folder and its record is appended to the journal, in frame order. At the end
    (or on an error or signal, as far as the disk allows) the journal is compacted into the
    manifest. ``files`` names a frame's outputs (None: the job writes none, as scoring);
    ``aggregates`` are files written whole at the end. ``resume`` keeps the frames done and
    unchanged; without ``resume`` or ``overwrite`` an earlier run or existing outputs are refused."""
    if overwrite and resume:
        raise OutputError(f"{manifest.parent}: overwrite and resume exclude each other: overwrite redoes every "
                          "frame, resume keeps the frames already done")
    folder, journal_path = manifest.parent, journal_for(manifest)
    frame_files = files or (lambda frame: [])
    aggregates = dict(aggregates or {})
    _refuse_shared_names(folder, cap.frames, frame_files, [*aggregates, manifest.name])
    if files is None and not folder.is_dir():
        # A report's folder is the user's to make, as for the report itself.
        raise OutputError(f"{folder}: folder not found, for the report's manifest {manifest.name}")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{folder}: cannot create the output folder: {err.strerror or err}") from err
    state = None if overwrite else load_state(manifest, journal_path)
    if not (overwrite or resume):
        clash = [n for f in cap.frames for n in frame_files(f)] + list(aggregates)
        clash = [n for n in clash if (folder / n).exists()]
        hint = " or --resume to redo only the frames not done or changed" if state is not None else ""
        if clash:
            raise OutputExistsError(f"{folder}: {len(clash)} output file(s) exist already (e.g. {clash[0]}); "
                                    f"pass --overwrite to replace them{hint}")
        if state is not None:
            done = sum(r.get("status") == "done" for r in state.frames.values())
            raise OutputExistsError(f"{manifest}: an earlier run is recorded here ({done} frame(s) done); pass "
                                    "--resume to finish it or --overwrite to redo it")
    if state is not None:
        check_settings(manifest, state.settings, run)
    remove_stale(folder, [manifest.name, *aggregates])
    kept = {} if state is None else _kept_frames(cap, state, folder, frame_files, gt)
    if state is not None:
        _drop_vanished(folder, state, set(cap.frame_ids()))
        log.info("resume: %d of %d frame(s) are done and unchanged and are kept; %d to do", len(kept),
                 len(cap.frames), len(cap.frames) - len(kept))
    new = RunState(run, dict(kept))
    order = cap.frame_ids()
    where = str(cap.path)
    if not resume:
        # An earlier run's journal must not outlive the manifest it belongs to.
        with contextlib.suppress(FileNotFoundError):
            journal_path.unlink()
    write_manifest(manifest, new, order, capture=where)
    journal = Journal(journal_path, run)
    staging = folder / f"{STAGING_PREFIX}{secrets.token_hex(4)}"
    failed: list[tuple[str, str]] = []
    by_id = {f.frame_id: f for f in cap.frames}
    try:
        if files is not None:
            try:
                staging.mkdir()
            except OSError as err:
                raise OutputError(f"{staging}: cannot create the staging folder: {err.strerror or err}") from err
        if progress:
            for frame_id in kept:
                progress(frame_id)
        todo = dataclasses.replace(cap, frames=tuple(f for f in cap.frames if f.frame_id not in kept))
        task_job = job if files is None else (job[0], staging, *job[1:])
        processes = resolve_jobs(jobs, todo) if todo.frames and scheduler is None else 1
        # Nothing to redo starts no worker.
        results = map_frames(todo, task_job, processes, scheduler=scheduler) if todo.frames else (r for r in ())
        # Closed on the way out, so the workers have stopped before staging is removed.
        with contextlib.closing(results):  # type: ignore[type-var]
            # The first result comes once the workers have started: a signal is held till then.
            with signals_deferred() if processes > 1 else contextlib.nullcontext():
                head = list(itertools.islice(results, 1))
            for frame_id, result, error in itertools.chain(head, results):
                if error is not None:
                    if fail_fast:
                        raise error
                    log.warning("frame %s failed: %s", frame_id, error)
                    failed.append((frame_id, str(error)))
                    record: dict[str, Any] = {"frame": frame_id, "status": "failed", "error": str(error)}
                    for name in frame_files(by_id[frame_id]):
                        with contextlib.suppress(FileNotFoundError):
                            (staging / name).unlink()
                elif files is None:
                    score, facts, hashing = result
                    record = {"frame": frame_id, "status": "done", "inputs": facts, "result": _result_doc(score),
                              "seconds": {**score.timing, "hash_inputs": hashing}}
                else:
                    for name in result["outputs"]:
                        _commit(staging, folder, name)
                    record = {"frame": frame_id, "status": "done", **result}
                journal.append(record)
                new.frames[frame_id] = record
                if progress:
                    progress(frame_id)
        for name, data in aggregates.items():
            try:
                write_bytes_atomic(folder / name, data)
            except OSError as err:
                raise OutputError(f"{folder / name}: cannot write: {err.strerror or err}") from err
            new.files[name] = output_facts(folder / name)
        new.complete = True
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        journal.close()
        # Keep the journal unless its records are safely in the manifest (a full disk may refuse it).
        with contextlib.suppress(OutputError):
            write_manifest(manifest, new, order, capture=where, summary=_summary(new))
            journal.remove()
        raise
    shutil.rmtree(staging, ignore_errors=True)
    journal.close()
    write_manifest(manifest, new, order, capture=where, summary=_summary(new))
    journal.remove()
    return new, failed, tuple(kept)


def _written(folder: Path, cap: Capture, state: RunState, files: Callable[[FrameFiles], list[str]],
             failed: list[tuple[str, str]], aggregates: Iterable[str] = (), kept: Iterable[str] = ()) -> Written:
    done = [f for f in cap.frames if state.frames[f.frame_id].get("status") == "done"]
    kept_ids = tuple(kept)
    return Written([*(folder / n for f in done for n in files(f)), *(folder / a for a in aggregates)],
                   len(cap.frames), failed, kept_ids,
                   tuple(f.frame_id for f in cap.frames if f.frame_id not in kept_ids))


def decode_dir(path: str | Path, out: str | Path, *, profile: Profile,
               camera: Mapping[str, float] | None = None, overwrite: bool = False,
               progress: Progress | None = None, fail_fast: bool = False, jobs: int | None = 1,
               resume: bool = False, scheduler: str | None = None) -> Written:
    """Decode every frame to ``<out>/<frame>.exr`` with canonical channel names.

    Scalars are stored under their names (``roughness``), colours as
    ``base_color.R/G/B``, vectors as ``normal.X/Y/Z``, integer channels as UINT
    and the valid mask as a UINT channel ``valid``. A frame that cannot be read is
    skipped and listed in the result's ``failed`` (``fail_fast``: raise at the first;
    the frames before it stay written).

    Each frame's file is moved into ``out`` as soon as it is written and recorded in
    ``out/gbuf-manifest.json`` (through a journal, see :mod:`gbuftools.manifest`), so a killed
    run keeps its finished frames and ``resume`` redoes only the rest. With ``scheduler`` (a
    Dask scheduler's address) the cluster's workers do the frames (see :func:`map_frames`).
    """
    cap = open_capture(path, profile, camera=camera)
    out = Path(out)

    def files(frame: FrameFiles) -> list[str]:
        return [f"{frame.frame_id}.exr"]

    run = make_settings("decode", profile=profile, options={"camera": dict(sorted((camera or {}).items()))})
    state, failed, kept = _run_frames(cap, out / MANIFEST, run, ("decode",), files=files, overwrite=overwrite,
                                      resume=resume, fail_fast=fail_fast, progress=progress, jobs=jobs,
                                      scheduler=scheduler)
    return _written(out, cap, state, files, failed, (), kept)


def frame_to_exr_channels(frame: Frame) -> dict[str, AnyArray]:
    """Canonical channels under the names ``gbuf decode`` writes."""
    out: dict[str, AnyArray] = {}
    for name, arr in frame.channels.items():
        spec = CHANNELS[name]
        if spec.components == 1:
            out[name] = arr
            continue
        for i, comp in enumerate(spec.component_names):
            out[f"{name}.{comp.upper()}"] = np.ascontiguousarray(arr[..., i])
    out["valid"] = frame.valid.astype(np.uint32)
    return out


def preview(frame: Frame, label_map: LabelMap, rules: RuleSet, *, alpha: float = 0.55) -> AnyArray:
    """Class colours blended over the frame's base colour (sRGB for display), uint8 (H, W, 3)."""
    h, w = frame.size
    if "base_color" in frame.channels:
        base = OPS["srgb_to_linear"].encode(np.clip(frame.channels["base_color"], 0, 1), {})
    else:
        base = np.full((h, w, 3), 0.5, np.float32)
    ids = np.array([c.id for c in rules.classes])
    order = np.argsort(ids)
    sorted_ids = ids[order]
    sorted_colors = (np.array([c.color for c in rules.classes], np.float32) / 255.0)[order]
    labels = label_map.labels
    # Ids are sparse (up to 65535): find each pixel's class by binary search.
    pos = np.clip(np.searchsorted(sorted_ids, labels), 0, len(ids) - 1)
    hit = (sorted_ids[pos] == labels)[..., None]
    img = np.where(hit, (1 - alpha) * base + alpha * sorted_colors[pos], base)
    return np.floor(np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def classes_document(rules: RuleSet) -> dict[str, Any]:
    return {
        "format": "gbuftools-classes", "format_version": 1,
        "rules": {"id": rules.id, "digest": rules.digest},
        "classes": [{"id": 0, "name": "unlabelled", "color": [0, 0, 0]}]
        + [{"id": c.id, "name": c.name, "color": list(c.color)} for c in rules.classes],
    }


def segment_dir(path: str | Path, out: str | Path, *, profile: Profile, rules: RuleSet,
                camera: Mapping[str, float] | None = None, overwrite: bool = False,
                progress: Progress | None = None, fail_fast: bool = False, jobs: int | None = 1,
                resume: bool = False, scheduler: str | None = None) -> Written:
    """Write ``<frame>.png`` (16-bit class ids), ``<frame>_preview.png`` and ``classes.json``.

    A frame that cannot be read is skipped and listed in the result's ``failed``
    (``fail_fast``: raise at the first; the frames before it stay written). Frames are
    committed one by one and recorded in ``out/gbuf-manifest.json`` as for :func:`decode_dir`,
    so ``resume`` finishes a killed run; ``scheduler`` as for :func:`decode_dir`."""
    refuse_undecodable(rules, profile, rules.channels)
    wanted = list(rules.channels)
    if "base_color" in profile.channels:
        wanted.append("base_color")
    cap = open_capture(path, profile, channels=wanted, camera=camera)
    out = Path(out)

    def files(frame: FrameFiles) -> list[str]:
        return [f"{frame.frame_id}.png", f"{frame.frame_id}_preview.png"]

    run = make_settings("segment", profile=profile, rules=rules,
                        options={"camera": dict(sorted((camera or {}).items()))})
    aggregates = {"classes.json": (json.dumps(classes_document(rules), indent=2) + "\n").encode()}
    state, failed, kept = _run_frames(cap, out / MANIFEST, run, ("segment", rules), files=files,
                                      aggregates=aggregates, overwrite=overwrite, resume=resume,
                                      fail_fast=fail_fast, progress=progress, jobs=jobs, scheduler=scheduler)
    return _written(out, cap, state, files, failed, aggregates, kept)


def match_profile(path: str | Path) -> Profile:
    """The one built-in or installed profile whose required targets all appear in the capture.

    Raises ``NoMatchingProfileError`` when none or several match, listing every
    candidate and why it was rejected or that it matched.
    """
    reasons = []
    matches = []
    for entry in discover():
        if entry.profile is None:
            reasons.append(f"{entry.id}: broken ({entry.error})")
            continue
        prof = entry.profile
        # A profile whose targets are all optional (one multilayer file holding any
        # pass) is found by any of them; its channels then decide below.
        required = [t for t, s in prof.targets.items() if not s.optional] or list(prof.targets)
        try:
            frames = _frames(prof, path, required)
        except NoMatchingProfileError:
            reasons.append(f"{prof.id}: no file matches any of its targets")
            continue
        incomplete = [f for f in frames if any(not prof.targets[t].optional for t in f.missing)]
        if incomplete:
            reasons.append(f"{prof.id}: frame {incomplete[0].frame_id} lacks "
                           f"{', '.join(incomplete[0].missing)}")
            continue
        # File names alone can mislead ({frame}.exr matches any EXR): the first
        # frame's files must also hold the channels the profile declares.
        try:
            read_frame_targets(prof, frames[0], [t for t in prof.targets if t in frames[0].files])
        except CaptureError as err:
            reasons.append(f"{prof.id}: {err}")
            continue
        refused = [r for r in prof.refuse for f in frames if r.target in f.files]
        if refused:
            reasons.append(f"{prof.id}: refuses the capture ({refused[0].reason})")
            continue
        matches.append(prof)
    if len(matches) == 1:
        return matches[0]
    if matches:
        raise NoMatchingProfileError(
            f"{path}: several profiles match ({', '.join(p.id for p in matches)}); pass --profile "
            "to choose" + (f"; rejected: {'; '.join(reasons)}" if reasons else ""))
    raise NoMatchingProfileError(f"{path}: no profile matches: " + "; ".join(reasons))


def inspect_dir(path: str | Path, *, profile: Profile | None = None, check: bool = False) -> dict[str, Any]:
    """Describe a capture: the profile, frames, targets, channels, value ranges and NaN counts."""
    prof = profile or match_profile(path)
    required = [t for t, s in prof.targets.items() if not s.optional] or list(prof.targets)
    frames = _frames(prof, path, required)
    out_frames = []
    for frame in frames:
        targets = {}
        for tname, fpath in frame.files.items():
            data, facts = read_raw(fpath)
            targets[tname] = {
                "file": str(fpath),
                "compression": facts.get("compression", ""),
                "channels": {n: _stats(a) for n, a in data.items()},
            }
        entry: dict[str, Any] = {"frame": frame.frame_id, "targets": targets,
                                 "missing": list(frame.missing)}
        if check and not frame.missing:
            decoded = Capture(Path(path), prof, (frame,), tuple(prof.decodable), requested=False).read(frame)
            entry["checks"] = run_checks(prof, decoded)
        out_frames.append(entry)
    return {"profile": {"id": prof.id, "digest": prof.digest}, "capture": str(path),
            "frames": out_frames}


def _stats(arr: AnyArray) -> dict[str, Any]:
    data = arr.astype(np.float64) if arr.dtype.kind == "f" else arr
    finite = np.isfinite(data) if arr.dtype.kind == "f" else np.ones(arr.shape, bool)
    sel = data[finite]
    return {
        "dtype": str(arr.dtype),
        "shape": list(arr.shape),
        "min": float(sel.min()) if sel.size else None,
        "max": float(sel.max()) if sel.size else None,
        "nan": int(np.isnan(data).sum()) if arr.dtype.kind == "f" else 0,
        "inf": int(np.isinf(data).sum()) if arr.dtype.kind == "f" else 0,
    }


__all__ = [
    "Capture",
    "Written",
    "bench_dir",
    "classes_document",
    "decode_dir",
    "evaluate_dir",
    "frame_to_exr_channels",
    "frame_truth",
    "inspect_dir",
    "label_file",
    "map_frames",
    "match_profile",
    "open_capture",
    "preview",
    "report_manifest",
    "score_frame",
    "segment_dir",
    "staged_output",
    "write_report",
]


BENCH_STAGES = ("bare_read", "read_overhead", "decode", "classify_score", "write")


def bench_dir(path: str | Path, *, profile: Profile | str, rules: RuleSet | None = None,
              camera: Mapping[str, float] | None = None, repeat: int = 3,
              max_frames: int | None = None) -> dict[str, Any]:
    """Time each stage on a user's own capture: median seconds per frame over ``repeat`` passes.

    Stages: the bare file read (the image library alone), the overhead gbuftools
    adds to it (channel lookup, normalisation), decode, classify+score (when
    ``rules`` are given) and writing the label map and preview (to a temporary
    folder that is removed afterwards). Only the targets the job needs are read.
    """
    import tempfile

    prof = _profile(profile)
    channels = None if rules is None else [*rules_channels(rules, gt_dir=None)]
    cap = open_capture(path, prof, channels=channels, camera=camera)
    frames = list(cap.frames[:max_frames] if max_frames else cap.frames)
    if rules is not None:
        warm_up()
    runs: dict[str, list[float]] = {s: [] for s in BENCH_STAGES}
    with tempfile.TemporaryDirectory(prefix="gbuf-bench-") as tmp:
        for _ in range(max(1, repeat)):
            totals = dict.fromkeys(BENCH_STAGES, 0.0)
            for frame in frames:
                t0 = time.perf_counter()
                for target in cap.targets:
                    if target in frame.files:
                        read_raw(frame.files[target])
                t1 = time.perf_counter()
                timing: dict[str, float] = {}
                decoded = cap.read(frame, timing)
                totals["bare_read"] += t1 - t0
                totals["read_overhead"] += max(timing["read"] - (t1 - t0), 0.0)
                totals["decode"] += timing["decode"]
                if rules is None:
                    continue
                t2 = time.perf_counter()
                truth = truth_from_channel(decoded, rules) if rules.ground_truth else None
                label_map, _ = classify(decoded, rules, truth=truth)
                t3 = time.perf_counter()
                write_image(Path(tmp) / f"{frame.frame_id}.png", label_map.labels)
                write_image(Path(tmp) / f"{frame.frame_id}_preview.png", preview(decoded, label_map, rules))
                totals["classify_score"] += t3 - t2
                totals["write"] += time.perf_counter() - t3
            for stage, total in totals.items():
                runs[stage].append(total / len(frames))
    per_frame = {s: float(np.median(v)) for s, v in runs.items()}
    total = sum(per_frame.values())
    bare = per_frame["bare_read"]
    h, w = decoded.size
    return {
        "capture": str(path), "profile": prof.id, "rules": rules.id if rules else None,
        "frames": len(frames), "repeat": max(1, repeat), "size": {"height": h, "width": w},
        "targets_read": cap.targets,
        "seconds_per_frame": {**per_frame, "total": total},
        "frames_per_second": 1.0 / total if total else None,
        "ratio_to_bare_read": {s: (v / bare if bare else None) for s, v in {**per_frame, "total": total}.items()},
    }
