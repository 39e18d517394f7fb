"""The library's tools over capture folders: open, decode, segment, evaluate and inspect."""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import errno
import itertools
import json
import logging
import os
import shutil
import signal
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gbuftools._cores import cores
from gbuftools._hash import HASH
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
    reworded,
)
from gbuftools.frame import Frame
from gbuftools.io import (
    RawTarget,
    lossy_codecs,
    read_label_image,
    read_raw,
    write_bytes_atomic,
    write_exr,
    write_image,
)
from gbuftools.io.capture import FrameFiles, camera_for, find_frames
from gbuftools.manifest import (
    MANIFEST,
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
    staging_name,
    write_manifest,
)
from gbuftools.metrics import DEFAULT_BOUNDARY_TOLERANCE, BoundaryCounts, Confusion, boundary_counts
from gbuftools.overlay import preview
from gbuftools.profiles import Profile, discover, load_profile
from gbuftools.report import FrameResult, Report
from gbuftools.rules import RuleSet

if TYPE_CHECKING:
    import concurrent.futures

    from gbuftools.io.remote import PublishTarget, RemoteCapture, RemoteOutput

log = logging.getLogger("gbuftools")

Progress = Callable[[str], None]
LABEL_EXTENSIONS = ("png", "tif", "tiff")


@dataclass(frozen=True, slots=True)
class Capture:
    """A capture folder read through a profile: its frames, in natural order.

    ``channels`` limits decoding to what a job needs, so only the targets
    holding those channels are ever opened.

    A capture behind an fsspec URL has ``remote`` set, ``path`` ``Path()`` and frame paths
    relative to the capture; each frame is read through local copies of its files
    (:meth:`local`). ``extras`` maps a frame id to the other files of the capture its read
    needs (camera files, the final image), taken from the listing at open time so that no
    worker asks the store for a file that is not there.
    """

    path: Path
    profile: Profile
    frames: tuple[FrameFiles, ...]
    channels: tuple[str, ...]
    camera: Mapping[str, float] = field(default_factory=dict)
    requested: bool = True
    remote: RemoteCapture | None = None
    extras: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    # Set on the local stand-in of a URL capture's frame (see local()): the URL its copies came
    # from, and how to fetch one more file of it (a Cryptomatte sidecar manifest) beside them.
    source: str | None = None
    fetch_more: Callable[[str], Path] | None = field(default=None, compare=False, repr=False)

    @property
    def where(self) -> str:
        """The capture as messages and manifests name it: its URL, or its folder."""
        return self.remote.url if self.remote is not None else str(self.path)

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

    def _shown(self, path: Path) -> str:
        # A URL capture's frame is read from copies in a folder marked by the fetch; name the URL.
        if self.source is None:
            return str(path)
        return f"{self.source.rstrip('/')}/{path.relative_to(self.path).as_posix()}"

    def input_names(self, frame: FrameFiles, *, image: bool = True) -> list[str]:
        """Relative names of the files of a URL capture that a frame's read needs: the targets
        read, its camera files and (unless not ``image``) its final image, as listed. Without the
        image they are the inputs a manifest records (those of _frame_inputs)."""
        _, targets = self._plan(frame)
        names = [frame.files[t].as_posix() for t in targets if t in frame.files]
        extras = [n for n in self.extras.get(frame.frame_id, ()) if image or n.endswith("camera.json")]
        return list(dict.fromkeys([*names, *extras]))

    @contextlib.contextmanager
    def local(self, frame: FrameFiles, *, every_file: bool = False) -> Iterator[tuple[Capture, FrameFiles]]:
        """This capture and frame on local files: themselves for a local capture; for a URL, a
        capture and frame on copies of the frame's files (those its read needs, or with
        ``every_file`` every target file it has), which exist for the block's length only (one
        frame of local disk). A GbufError raised in the block names the URL, not the copies."""
        if self.remote is None:
            yield self, frame
            return
        names = self.input_names(frame)
        if every_file:
            names = list(dict.fromkeys([*(p.as_posix() for p in frame.files.values()), *names]))
        with self.remote.fetch(names) as got:
            yield (dataclasses.replace(self, path=got.root, remote=None, extras={}, source=self.remote.url,
                                       fetch_more=got.more), got.frame(frame))

    def _fetch_sidecars(self, raw: Mapping[str, RawTarget]) -> None:
        """Fetch the Cryptomatte sidecar manifests the headers of a URL frame's copies name
        (``cryptomatte/<key>/manif_file``, relative to the image), which the listing cannot tell
        apart from other files. One missing at the URL is left for decoding to report, if the
        frame's names are needed at all; one outside the capture is never fetched."""
        assert self.fetch_more is not None
        root = os.path.normpath(self.path)
        for target in raw.values():
            for key, value in target.attributes.items():
                if not (key.startswith("cryptomatte/") and key.endswith("/manif_file") and value):
                    continue
                rel = os.path.relpath(os.path.normpath(target.path.parent / value), root)
                if Path(value).is_absolute() or rel == ".." or rel.startswith("../"):
                    # It would name a file of this machine, next to the copies, not of the capture.
                    raise CaptureError(f"{self._shown(target.path)}: {key} {value!r} names a file outside the "
                                       f"capture at {self.source}; a sidecar manifest must be inside it")
                with contextlib.suppress(CaptureError):
                    self.fetch_more(Path(rel).as_posix())

    def read(self, frame: FrameFiles, timing: dict[str, float] | None = None, *, defer_valid: bool = False) -> Frame:
        """Read and decode one frame; stage times go into ``timing`` when given (for a URL
        capture, "read" includes the download). ``defer_valid`` is decode's, for a local
        capture: a URL capture's frame is decoded from copies that are gone when this returns,
        and an error raised later would name them instead of the capture's files."""
        if self.remote is not None:
            t0 = time.perf_counter()
            with self.local(frame) as (cap, local):
                decoded = cap.read(local, timing)
            if timing is not None:
                timing["read"] = time.perf_counter() - t0 - timing.get("decode", 0.0)
            return decoded
        t0 = time.perf_counter()
        channels, targets = self._plan(frame)
        raw = read_frame_targets(self.profile, frame, targets)
        if self.fetch_more is not None:
            self._fetch_sidecars(raw)
        camera, _ = camera_for(self.path, frame, dict(self.camera), required=self.profile.camera_required)
        for target in raw.values():
            if target.lossy:
                _warn_lossy(self._shown(target.path), target.lossy, stacklevel=3)
        t1 = time.perf_counter()
        decoded = decode(self.profile, raw, camera=camera, channels=channels, frame_id=frame.frame_id,
                         defer_valid=defer_valid)
        if self.source is not None:
            # The frame's sources name the capture's files, not the copies (gone soon). A Frame
            # is immutable and its constructor checks and wraps its channels again, so its meta is set in place.
            sources = {t: self._shown(Path(p)) for t, p in decoded.meta.sources.items()}
            object.__setattr__(decoded, "meta", dataclasses.replace(decoded.meta, sources=sources))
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
                 options: Mapping[str, str] | None = None,
                 storage_options: Mapping[str, Any] | None = None) -> Capture:
    """Find the frames of a capture folder.

    Parameters
    ----------
    path
        The capture folder (flat ``<frame>_GBufferA.exr`` or ``<frame>/GBufferA.exr``), or an
        fsspec URL of one (``s3://bucket/cap``, ``memory://cap``; needs fsspec and the
        protocol's package), whose frames are then read one at a time through local copies.
    profile
        A loaded profile or a profile id.
    channels
        Canonical channels to decode (all the profile decodes when None).
    camera
        Camera parameters that override the capture's ``camera.json``.
    options
        Profile options, when ``profile`` is an id.
    storage_options
        For a URL: options of its fsspec file system (credentials, endpoint…).

    Examples
    --------
    >>> cap = open_capture("sample_dumps/unreal-gbuffer", "unreal-gbuffer")  # doctest: +SKIP
    >>> frame = next(iter(cap))  # doctest: +SKIP
    """
    keep_freed_memory()
    prof = _profile(profile, options)
    names = tuple(channels_to_decode(prof, channels))
    path = local_or_url(path)
    remote, extras = None, {}
    if isinstance(path, str):
        from gbuftools.io.remote import RemoteCapture

        remote = RemoteCapture(path, dict(storage_options or {}))
        listing = remote.listing()
        frames = _frames(prof, Path(), prof.targets_for(set(names)), listing=listing, where=path)
        present = set(listing)
        extras = {f.frame_id: _extra_names(prof, f, present) for f in frames}
    else:
        frames = _frames(prof, path, prof.targets_for(set(names)))
    for frame in frames:
        for refusal in prof.refuse:
            if refusal.target in frame.files:
                shown = remote.where(frame.files[refusal.target].as_posix()) if remote else frame.files[refusal.target]
                raise CaptureError(f"{shown}: frame {frame.frame_id} cannot be "
                                   f"decoded by profile {prof.id}: {refusal.reason}")
    return Capture(Path() if remote else path, prof, tuple(frames), names, dict(camera or {}), channels is not None,
                   remote=remote, extras=extras)


def local_or_url(path: str | Path) -> Path | str:
    """A capture or output argument as the library handles it: an fsspec URL stays a str
    (``file://`` ones become the local path they name), anything else becomes a Path."""
    from gbuftools.io.remote import is_url, local_path

    if isinstance(path, str) and is_url(path):
        return local_path(path) or path
    return Path(path)


def _extra_names(prof: Profile, frame: FrameFiles, present: set[str]) -> tuple[str, ...]:
    """Relative names of a URL capture's files besides its targets that a frame's read or export
    may open (its camera files and final image, looked up as camera_for and find_image do), of
    those the capture holds."""
    names = ["camera.json", f"{frame.frame_id}_camera.json"]
    if frame.folder != Path():
        names.append(f"{frame.folder.as_posix()}/camera.json")
    if prof.image is not None:
        for template in prof.image.files:
            stem = template.replace("{frame}", frame.frame_id)
            names += [f"{stem}.{x}" for e in prof.image.extensions for x in (e, e.upper())]
    return tuple(n for n in dict.fromkeys(names) if n in present)


def _profile(profile: Profile | str, options: Mapping[str, str] | None = None) -> Profile:
    return load_profile(profile, options=dict(options or {})) if isinstance(profile, str) else profile


def _frames(profile: Profile, path: str | Path, needed: Iterable[str], *, listing: Iterable[str] | None = None,
            where: str | None = None) -> list[FrameFiles]:
    return find_frames(Path(path), {t: s.files for t, s in profile.targets.items()}, profile.extensions,
                       needed=needed, profile_id=profile.id, listing=listing, where=where)


def ground_truth_folder(gt_dir: str | Path | None, *,
                        storage_options: Mapping[str, Any] | None = None) -> Path | None:
    """The local folder of a run's label images, absolute: ``gt_dir`` itself, or for an fsspec URL
    its label images mirrored into gbuftools' cache (``io.remote.mirror_folder``: only new or
    changed files are downloaded, and the folder is the same on every run, so a resume keys the
    label files as the first run did). Label images are small, one per frame; the cache holds them
    all (``GBUFTOOLS_CACHE_DIR`` moves it)."""
    if gt_dir is None:
        return None
    target = local_or_url(gt_dir)
    if isinstance(target, Path):
        return target.absolute()
    from gbuftools.io.remote import mirror_folder

    return mirror_folder(target, tuple(f".{ext}" for ext in LABEL_EXTENSIONS), storage_options=storage_options)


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
            why = f" ({profile.not_recovered[name]})" if name in profile.not_recovered else ""
            raise RulesError(f"{rules.path}: {rules.key_of(name)}: profile {profile.id} does not decode "
                             f"channel {name!r}{why}; it decodes: {', '.join(profile.decodable)}")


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
    if capture.remote is not None:
        with capture.local(frame) as (cap, local):
            return score_frame(cap, local, rules, gt_dir=gt_dir, boundary_tolerance=boundary_tolerance)
    timing: dict[str, float] = {}
    # Validity is left to the table kernel, which tests it in its own pass.
    decoded = capture.read(frame, timing, defer_valid=True)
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
    # The label map and its confusion come from one kernel pass: "classify" is both, "score" the rest.
    t1 = time.perf_counter()
    timing["classify"] = t1 - t0
    boundary = None
    if boundary_tolerance is not None:
        boundary = boundary_counts(
            label_map.labels, truth.indices(narrow=True) if isinstance(truth, CodedTruth) else truth,
            class_ids=(0, *(c.id for c in rules.classes)), names=conf.names, tolerance=boundary_tolerance,
            ignore=tuple(i + 1 for i, c in enumerate(rules.classes) if c.ignore_in_eval))
    timing["score"] = time.perf_counter() - t1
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
                 overwrite: bool = False, scheduler: str | None = None,
                 storage_options: Mapping[str, Any] | None = None) -> Report:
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

    ``path`` may be an fsspec URL (``storage_options`` go to its file system, see
    :func:`open_capture`), and so may ``manifest`` (see :func:`remote_output`).
    """
    profile = _profile(profile)
    if gt_dir is None and rules.ground_truth is None:
        raise CaptureError(f"{rules.path}: no ground truth: add a [ground_truth] table or pass --gt-dir")
    gt_url = gt_dir if gt_dir is not None and isinstance(local_or_url(gt_dir), str) else None
    if gt_url is not None and scheduler is not None:
        raise CaptureError(f"{gt_url}: label images at a URL are copied to this machine, where the cluster's "
                           "workers cannot read them; with --scheduler give a ground-truth folder the workers share")
    # Absolute, as the workers of --scheduler get it: the manifest keys its label files the same way then.
    gt = ground_truth_folder(gt_dir, storage_options=storage_options)
    if gt is not None and not gt.is_dir():
        raise CaptureError(f"{gt}: ground-truth folder not found")
    refuse_undecodable(rules, profile, rules_channels(rules, gt_dir=gt))
    cap = open_capture(path, profile, channels=rules_channels(rules, gt_dir=gt), camera=camera,
                       storage_options=storage_options)
    names = class_names(rules)
    results = []
    failed = []

    def shown(text: str) -> str:
        # Label images at a URL are read from their local copies; messages name the URL.
        return text.replace(str(gt), gt_url.rstrip("/")) if gt_url is not None and gt is not None else text

    try:
        if manifest is None:
            job: tuple[Any, ...] = ("score", rules, gt, boundary_tolerance)
            for frame_id, result, error in map_frames(cap, job, resolve_jobs(jobs, cap), scheduler=scheduler):
                if result is not None:
                    results.append(result)
                else:
                    if fail_fast:
                        raise error
                    log.warning("frame %s failed: %s", frame_id, shown(str(error)))
                    failed.append((frame_id, shown(str(error))))
                if progress:
                    progress(frame_id)
        else:
            run = make_settings("evaluate", profile=profile, rules=rules, options={
                "camera": dict(sorted((camera or {}).items())), "ground_truth": gt_url or (str(gt) if gt else None),
                "boundary_tolerance": boundary_tolerance})
            parent, name = _split(manifest)
            # Scoring workers write no file, so a cluster may score into a manifest at a URL.
            with remote_output(parent) if isinstance(parent, str) else \
                    contextlib.nullcontext((parent, None)) as (folder, remote):
                state, _, _ = _run_frames(cap, folder / name, run, ("score", rules, gt, boundary_tolerance, True),
                                          gt=gt, overwrite=overwrite, resume=resume, fail_fast=fail_fast,
                                          progress=progress, jobs=jobs, scheduler=scheduler, out=remote,
                                          rename=shown)
            for frame in cap.frames:
                record = state.frames[frame.frame_id]
                if record["status"] == "done":
                    results.append(_result_from_doc(frame.frame_id, record["result"], names))
                else:
                    failed.append((frame.frame_id, shown(record["error"])))
    except GbufError as err:
        renamed = reworded(err, shown(str(err)))
        if renamed is err:
            raise
        raise renamed from err
    scored = tuple(i + 1 for i, c in enumerate(rules.classes) if not c.ignore_in_eval)
    return Report(
        frames=tuple(results), class_names=names, class_ids=(0, *(c.id for c in rules.classes)),
        scored=scored,
        profile={"id": profile.id, "digest": profile.digest, "options": dict(profile.selected)},
        rules={"id": rules.id, "digest": rules.digest, "path": rules.path, "scored": list(scored)},
        inputs={"capture": str(path), "ground_truth": gt_url or str(gt) if gt else
                f"channel {rules.ground_truth.channel}" if rules.ground_truth else None},
        failed=tuple(failed),
    )


def report_manifest(report: str | Path) -> str | Path:
    """The manifest of an evaluation whose report goes to ``report``: ``<stem>.gbuf-manifest.json`` beside it
    (a URL for a report at a URL)."""
    parent, name = _split(report)
    manifest = f"{Path(name).stem}.{MANIFEST}"
    if isinstance(parent, Path):
        return parent / manifest
    return f"{parent}{manifest}" if parent.endswith("/") else f"{parent}/{manifest}"


def _split(path: str | Path) -> tuple[str | Path, str]:
    """The folder (a Path, or a URL for an fsspec URL) and the name of a file."""
    target = local_or_url(path)
    if isinstance(target, Path):
        return target.parent, target.name
    from gbuftools.io.remote import split_url

    return split_url(target)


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
    n = cores()
    return n if len(capture.frames) >= MIN_FRAMES_PER_JOB * n else 1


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
    # Ctrl-C at a terminal reaches the whole process group: the parent alone ends the run (and
    # shuts the pool down); a worker would only print a traceback from its queue.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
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


def _frame_inputs(cap: Capture, frame: FrameFiles, gt: Path | None = None, side: Iterable[str] = ()) -> list[Path]:
    """The files a frame's outputs depend on: the targets read, the camera files, its label image,
    and ``side``, the other files its decode read (``FrameMeta.side_files``)."""
    _, targets = cap._plan(frame)
    paths = [frame.files[t] for t in targets if t in frame.files] + [Path(p) for p in side]
    cameras = [cap.path / "camera.json", frame.folder / "camera.json", cap.path / f"{frame.frame_id}_camera.json"]
    paths += [p for p in cameras if p.is_file()]
    if gt is not None:
        with contextlib.suppress(CaptureError):
            paths.append(label_file(gt, frame.frame_id))
    return sorted(set(paths))


def _hash_inputs(cap: Capture, frame: FrameFiles, gt: Path | None = None,
                 side: Iterable[str] = ()) -> dict[str, dict[str, Any]]:
    try:
        return input_facts(cap.path, _frame_inputs(cap, frame, gt, side))
    except GbufError:
        raise
    except OSError as err:
        raise CaptureError(f"{err.filename or cap.path}: frame {frame.frame_id}: cannot read the file to record "
                           f"it in the manifest: {err.strerror or err}") from err


def _input_facts(cap: Capture, lcap: Capture, frame: FrameFiles, gt: Path | None = None,
                 side: Iterable[str] = ()) -> dict[str, dict[str, Any]]:
    """The manifest facts of a frame's inputs, read on its local files (``lcap``, ``frame``). For a
    URL capture (``cap.remote``) the copies' mtime is their download time: the store's version
    token (ETag, generation, modification time) is recorded instead, with the size and hash."""
    facts = _hash_inputs(lcap, frame, gt, side)
    if cap.remote is None:
        return facts
    # The copies are the files under the fetched folder; a label image (--gt-dir) is local.
    remote_names = [n for n in facts if not Path(n).is_absolute() and (lcap.path / n).is_file()]
    versions = cap.remote.stat(remote_names)
    return {rel: ({"size": f["size"], "version": versions[rel]["version"], HASH: f[HASH]} if rel in versions else f)
            for rel, f in facts.items()}


def _remote_inputs_unchanged(recorded: Mapping[str, Mapping[str, Any]], names: list[str],
                             listed: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]] | None:
    """The recorded input facts of a URL capture's frame when its inputs (``names``) are the recorded
    ones with the recorded size and version in the capture's listing ``listed``, else None. A file
    added or gone is a change; so is a new version of equal size (redoing the frame is correct, and
    cheaper than fetching it to compare hashes)."""
    if sorted(names) != sorted(recorded) or any(n not in listed for n in names):
        return None
    for rel in names:
        if (listed[rel]["size"], listed[rel]["version"]) != (recorded[rel].get("size"), recorded[rel].get("version")):
            return None
    return {rel: dict(recorded[rel]) for rel in names}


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
        # One fetch per frame for a URL capture: its read and its input hashing use the copies.
        t_fetch = time.perf_counter()
        with cap.local(frame) as (lcap, lframe):
            fetched = time.perf_counter() - t_fetch
            return _frame_work(cap, lcap, lframe, kind, args, fetched)
    except CaptureError as err:
        cause = err.__cause__
        if cap.remote is not None and isinstance(cause, OSError) and cause.errno in (errno.ENOSPC, errno.EDQUOT):
            # A full local disk would fail every frame in turn: it ends the run instead.
            raise OutputError(f"{err}; the local disk that holds each frame's copies "
                              f"({cap.remote.cache or tempfile.gettempdir()}) is full: free space there or set "
                              "TMPDIR to a larger folder") from err
        return frame.frame_id, None, err


def _stamps(cap: Capture, frame: FrameFiles, gt: Path | None) -> dict[Path, tuple[int, int, int]]:
    """(inode, size, mtime_ns) of each input file of a frame that exists."""
    out = {}
    for path in _frame_inputs(cap, frame, gt):
        with contextlib.suppress(OSError):
            st = path.stat()
            out[path] = (st.st_ino, st.st_size, st.st_mtime_ns)
    return out


def _unless_changed(cap: Capture, frame: FrameFiles, gt: Path | None, before: dict[Path, tuple[int, int, int]],
                    facts: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``facts`` of a local capture's frame inputs, or facts no file matches when an input was
    replaced or changed between ``before`` (taken ahead of the read) and the hashing (an rsync
    or a renderer writing the capture): the outputs came from the old bytes, so a resume must
    redo the frame, not keep it for ever. (A URL capture's frame is read from private copies.)"""
    if cap.remote is not None or _stamps(cap, frame, gt) == before:
        return facts
    log.warning("frame %s: an input file changed while the frame was processed; it is recorded so that "
                "--resume redoes it", frame.frame_id)
    return {key: {**fact, "mtime_ns": -1, HASH: "changed while read"} for key, fact in facts.items()}


def _frame_work(cap: Capture, lcap: Capture, frame: FrameFiles, kind: str, args: list[Any],
                fetched: float) -> tuple[str, Any, CaptureError | None]:
    """_frame_task's work on one frame's local files (``lcap``, ``frame``); ``cap`` is the run's
    capture, a URL one when the files are copies fetched in ``fetched`` seconds."""
    if kind == "score":
        rules, gt, tolerance, *record = args
        before = _stamps(cap, frame, gt) if record and record[0] and cap.remote is None else {}
        decoded, _, result = score_frame(lcap, frame, rules, gt_dir=gt, boundary_tolerance=tolerance)
        if cap.remote is not None:
            result.timing["read"] = result.timing.get("read", 0.0) + fetched
        if not (record and record[0]):
            return frame.frame_id, result, None
        t0 = time.perf_counter()
        facts = _unless_changed(cap, frame, gt, before, _input_facts(cap, lcap, frame, gt, decoded.meta.side_files))
        return frame.frame_id, (result, facts, time.perf_counter() - t0), None
    staging = args[0]
    before = _stamps(cap, frame, None) if cap.remote is None else {}
    seconds: dict[str, float] = {}
    # A label map needs no mask of its own: the table kernel tests validity in its pass.
    decoded = lcap.read(frame, seconds, defer_valid=kind != "decode")
    if cap.remote is not None:
        seconds["read"] += fetched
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
    from gbuftools.io.remote import PublishTarget

    t0 = time.perf_counter()
    if isinstance(staging, PublishTarget):
        outputs = _stage_and_publish(staging, frame.frame_id, writes)
    else:
        outputs = {name: _stage(staging, name, frame.frame_id, write) for name, write in writes.items()}
    t1 = time.perf_counter()
    inputs = _unless_changed(cap, frame, None, before, _input_facts(cap, lcap, frame, None, decoded.meta.side_files))
    seconds["write"] = t1 - t0
    seconds["hash_inputs"] = time.perf_counter() - t1
    done = {"inputs": inputs, "outputs": outputs, "seconds": seconds}
    return frame.frame_id, {**done, "published": True} if isinstance(staging, PublishTarget) else done, None


def _stage_and_publish(target: PublishTarget, frame_id: str,
                       writes: Mapping[str, Callable[[Path], None]]) -> dict[str, dict[str, Any]]:
    """A cluster worker's frame files staged on its own disk and uploaded to the output URL."""
    with target.open() as out:
        try:
            outputs = {name: _stage(out.staging, name, frame_id, write) for name, write in writes.items()}
            for name in outputs:
                out.publish(name)
        except OutputError as err:
            if str(out.staging.parent) in str(err) and "cannot upload" not in str(err):
                # _stage names the file under the staging folder's parent, on this worker's disk.
                raise OutputError(f"{target.url}: a cluster worker cannot stage frame {frame_id} on its local disk "
                                  f"({err}): free space there or set TMPDIR on the workers") from err
            raise
    return outputs


# Frames submitted per worker process ahead of the one the run is waiting for: one running and
# one queued keeps a worker busy while the parent commits a result, and a 100 000-frame run holds
# no more than this many futures and results (pool.map would submit every frame at once).
TASKS_PER_WORKER = 2


def ordered_window(pool: concurrent.futures.Executor, fn: Callable[[int], Any], n: int,
                   window: int) -> Iterator[Any]:
    """``fn(i)`` for i in range(n) on ``pool``, yielded in order, with at most ``window`` submitted
    and not yet yielded; pending ones are cancelled when the caller stops early."""
    pending: collections.deque[concurrent.futures.Future[Any]] = collections.deque()
    indices = iter(range(n))
    try:
        for i in itertools.islice(indices, max(1, window)):
            pending.append(pool.submit(fn, i))
        while pending:
            result = pending.popleft().result()
            for i in itertools.islice(indices, 1):
                pending.append(pool.submit(fn, i))
            yield result
    finally:
        for future in pending:
            future.cancel()


def map_frames(capture: Capture, job: tuple[Any, ...], jobs: int, task: FrameTask | None = None, *,
               scheduler: str | None = None) -> Iterator[tuple[str, Any, CaptureError | None]]:
    """``task(capture, job, i)`` for every frame i, in ``jobs`` processes: (frame id, result or
    None, its error or None), in frame order. ``task`` must be a module-level function (the
    workers import it); by default the score / decode / segment tasks of this module.

    With ``scheduler`` (a Dask scheduler's address, e.g. ``tcp://host:8786``) the cluster's
    workers run the frames instead and ``jobs`` is ignored: see :mod:`gbuftools.distributed`.
    The capture and any paths in ``job`` must be on a file system the workers share."""
    task = task or _frame_task
    if capture.remote is not None and capture.remote.url.lower().startswith("memory://") and \
            (jobs > 1 or scheduler is not None):
        # fsspec's memory file system lives in this process: another would find the capture empty.
        if scheduler is not None:
            raise CaptureError(f"{capture.remote.url}: a memory:// capture lives in this process only; the "
                               "cluster's workers cannot read it (run without --scheduler)")
        log.warning("%s: a memory:// capture lives in this process only: its frames are read here, not by %d "
                    "worker processes", capture.remote.url, jobs)
        jobs = 1
    if scheduler is not None:
        from dataclasses import replace

        from gbuftools.distributed import map_tasks

        # A worker runs in a folder of its own: it gets every path absolute (the jobs hold
        # theirs, output and label folders, as top-level items).
        # A URL capture's paths are relative to its URL on purpose: workers fetch from the store.
        if capture.remote is None:
            capture = replace(capture, path=capture.path.absolute(), frames=tuple(
                replace(f, files={t: p.absolute() for t, p in f.files.items()}, folder=f.folder.absolute())
                for f in capture.frames))
        job = tuple(item.absolute() if isinstance(item, Path) else item for item in job)
        yield from map_tasks(scheduler, task, (capture, job), [f.frame_id for f in capture.frames],
                             setup=warm_up, where=capture.where)
        return
    if jobs == 1:
        warm_up()
        for i in range(len(capture.frames)):
            yield task(capture, job, i)
        return
    import concurrent.futures
    import multiprocessing

    threads = max(1, cores() // jobs)
    # spawn, not fork: a forked child inherits the parent's OpenMP thread pool in an unusable
    # state once a parallel kernel has run.
    with concurrent.futures.ProcessPoolExecutor(
            max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init, initargs=(capture, job, threads, task, os.getpid())) as pool:
        try:
            yield from ordered_window(pool, _worker_task, len(capture.frames), TASKS_PER_WORKER * jobs)
        except concurrent.futures.process.BrokenProcessPool as err:
            raise CaptureError(f"{capture.where}: a worker process died ({err}); rerun with --jobs 1 to see "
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


def _refuse_shared_names(folder: Path | str, frames: Iterable[FrameFiles], files: Callable[[FrameFiles], list[str]],
                         fixed: Iterable[str]) -> None:
    """Refuse a run in which two frames, or a frame and the run itself, would write one file
    (frames ``f`` and ``f_preview`` of segment): one would silently replace the other."""
    owner = {name: "the run's own file" for name in fixed}
    for frame in frames:
        for name in files(frame):
            other = owner.setdefault(name, f"frame {frame.frame_id}")
            if other != f"frame {frame.frame_id}":
                raise OutputError(f"{_in(folder, name)}: {other} and frame {frame.frame_id} would both write this "
                                  "file; rename one of them")


def _in(folder: Path | str, name: str) -> str:
    """A file of a folder or of a URL (``Path`` would fold a URL's ``//``), for messages."""
    return str(folder / name) if isinstance(folder, Path) else f"{folder.rstrip('/')}/{name}"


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
    staging = out / staging_name()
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


def refuse_existing_url(url: str, *, overwrite: bool) -> None:
    """Refuse, before a run, a report file at a URL that exists unless ``overwrite`` (``file://``
    URLs: as a local file)."""
    parent, name = _split(url)
    if isinstance(parent, Path):
        if (parent / name).exists() and not overwrite:
            raise OutputExistsError(f"{parent / name}: exists already; pass --overwrite to replace it")
        return
    from gbuftools.io.remote import RemoteOutput

    with RemoteOutput(parent) as out:
        if out.exists(name) and not overwrite:
            raise OutputExistsError(f"{out.where(name)}: exists already; pass --overwrite to replace it")


def write_report(report: Report, path: str | Path, *, overwrite: bool = False) -> None:
    """Write a report's JSON document atomically, refusing to replace a file unless asked; ``path``
    may be an fsspec URL, where the report is uploaded whole (see :func:`remote_output`)."""
    from gbuftools.io.remote import put_bytes

    put_bytes(path, (json.dumps(report.to_dict(), indent=2, allow_nan=False) + "\n").encode(), what="report",
              overwrite=overwrite)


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
_STAGES = ("read", "decode", "classify", "score", "write", "hash_inputs")


def _summary(state: RunState) -> dict[str, Any]:
    done = [r for r in state.frames.values() if r.get("status") == "done"]
    stages = [s for s in _STAGES if any(s in r.get("seconds", {}) for r in done)]
    return {"seconds_per_frame": {s: sum(r["seconds"].get(s, 0.0) for r in done) / len(done) for s in stages}
            if done else {}}


def _kept_frames(cap: Capture, state: RunState, folder: Path, files: Callable[[FrameFiles], list[str]],
                 gt: Path | None, out: RemoteOutput | None = None) -> dict[str, dict[str, Any]]:
    """Frames of an earlier run that need no redoing: done, inputs unchanged, outputs intact."""
    kept = {}
    # A URL capture's inputs are checked against one listing, not a request per file.
    listed = cap.remote.listing_facts() if cap.remote is not None else {}
    for frame in cap.frames:
        record = state.frames.get(frame.frame_id)
        if record is None or record.get("status") != "done":
            continue
        if cap.remote is None:
            now = inputs_unchanged(record.get("inputs", {}), cap.path, _frame_inputs(cap, frame, gt))
        else:
            now = _remote_frame_unchanged(cap, frame, record.get("inputs", {}), listed, gt)
        outputs = record.get("outputs", {})
        if now is None or sorted(outputs) != sorted(files(frame)) or not _intact(outputs, folder, out):
            continue
        kept[frame.frame_id] = {**record, "inputs": now}
    return kept


def _remote_frame_unchanged(cap: Capture, frame: FrameFiles, recorded: Mapping[str, Mapping[str, Any]],
                            listed: Mapping[str, Mapping[str, Any]],
                            gt: Path | None) -> dict[str, dict[str, Any]] | None:
    """inputs_unchanged for a URL capture's frame: its files by the listing's versions, its label image locally."""
    in_store = {k: v for k, v in recorded.items() if "version" in v}
    # The files a frame's read needs, and those its decode fetched besides (sidecar manifests),
    # which may lie deeper than the listing goes: those are asked for one by one.
    names = list(dict.fromkeys([*cap.input_names(frame, image=False), *in_store]))
    unlisted = [n for n in names if n not in listed]
    if unlisted:
        try:
            listed = {**listed, **cap.remote.stat(unlisted)}
        except CaptureError:
            return None
    now = _remote_inputs_unchanged(in_store, names, listed)
    labels = []
    if gt is not None:
        with contextlib.suppress(CaptureError):
            labels.append(label_file(gt, frame.frame_id))
    here = inputs_unchanged({k: v for k, v in recorded.items() if k not in in_store}, Path(), labels)
    return None if now is None or here is None else {**now, **here}


def _intact(outputs: Mapping[str, Mapping[str, Any]], folder: Path, out: RemoteOutput | None) -> bool:
    """outputs_intact, for the files at a URL output (each hashed as it streams from the store)."""
    if out is None:
        return outputs_intact(outputs, folder)
    return all(out.facts(name) == {"size": facts.get("size"), HASH: facts.get(HASH)} for name, facts in outputs.items())


def _drop_vanished(folder: Path, state: RunState, current: set[str], out: RemoteOutput | None = None) -> None:
    """Frames gone from the capture leave the manifest; their outputs are deleted when they are
    still the files the manifest recorded (a file changed since is left alone)."""
    for frame_id, record in state.frames.items():
        if frame_id in current:
            continue
        removed = []
        for name, facts in record.get("outputs", {}).items():
            if out is not None:
                if Path(name).name == name and _intact({name: facts}, folder, out):
                    out.remove(name)
                    removed.append(name)
                continue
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
                scheduler: str | None = None, out: RemoteOutput | None = None,
                rename: Callable[[str], str] = str) -> tuple[RunState, list[tuple[str, str]], tuple[str, ...]]:
    """Run a job over the frames, committing each as it comes: its files move from staging into
    the manifest's folder and its record is appended to the journal, in frame order. At the end
    (or on an error or signal, as far as the disk allows) the journal is compacted into the
    manifest. ``files`` names a frame's outputs (None: the job writes none, as scoring);
    ``aggregates`` are files written whole at the end. ``resume`` keeps the frames done and
    unchanged; without ``resume`` or ``overwrite`` an earlier run or existing outputs are refused.

    With ``out`` (an output at a URL) ``manifest`` and the journal are in ``out.work``: each
    committed file is published from ``out.staging`` as it comes, the manifest at the start, at
    the end and when the run stops, and the journal's new records every CHECKPOINT_SECONDS as a
    segment (see :class:`_Segments`), so that ``resume`` also finishes a run that was SIGKILLed.
    ``rename`` rewrites a failed frame's message before it is logged and recorded (label images
    read from local copies of a URL are named by the URL)."""
    if overwrite and resume:
        raise OutputError(f"{out.url if out else manifest.parent}: overwrite and resume exclude each other: "
                          "overwrite redoes every frame, resume keeps the frames already done")
    if out is not None:
        _checkpoint_seconds()  # a bad value is refused before anything is written
    folder, journal_path = manifest.parent, journal_for(manifest)
    frame_files = files or (lambda frame: [])
    aggregates = dict(aggregates or {})
    _refuse_shared_names(out.url if out else folder, cap.frames, frame_files, [*aggregates, manifest.name])
    if files is None and out is None and not folder.is_dir():
        # A report's folder is the user's to make, as for the report itself.
        raise OutputError(f"{folder}: folder not found, for the report's manifest {manifest.name}")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{folder}: cannot create the output folder: {err.strerror or err}") from err
    if out is not None and not overwrite:
        _pull_state(out, manifest, journal_path)
    state = None if overwrite else load_state(manifest, journal_path)
    shown = out.url if out is not None else str(folder)
    if not (overwrite or resume):
        clash = [n for f in cap.frames for n in frame_files(f)] + list(aggregates)
        if out is not None:
            # One listing of the destination rather than a request per name.
            existing = set(out.files())
            clash = [n for n in clash if n in existing]
        else:
            clash = [n for n in clash if (folder / n).exists()]
        hint = " or --resume to redo only the frames not done or changed" if state is not None else ""
        if clash:
            raise OutputExistsError(f"{shown}: {len(clash)} output file(s) exist already (e.g. {clash[0]}); "
                                    f"pass --overwrite to replace them{hint}")
        if state is not None:
            done = sum(r.get("status") == "done" for r in state.frames.values())
            raise OutputExistsError(f"{_in(out.url, manifest.name) if out else manifest}: an earlier run is "
                                    f"recorded here ({done} frame(s) done); pass --resume to finish it or "
                                    "--overwrite to redo it")
    if state is not None:
        check_settings(manifest, state.settings, run)
    remove_stale(folder, [manifest.name, *aggregates])
    if out is not None:
        out.remove_stale()
    kept = {} if state is None else _kept_frames(cap, state, folder, frame_files, gt, out)
    if state is not None:
        _drop_vanished(folder, state, set(cap.frame_ids()), out)
        log.info("resume: %d of %d frame(s) are done and unchanged and are kept; %d to do", len(kept),
                 len(cap.frames), len(cap.frames) - len(kept))
    new = RunState(run, dict(kept))
    order = cap.frame_ids()
    where = cap.where

    def save_manifest(summary: Mapping[str, Any] | None = None) -> None:
        write_manifest(manifest, new, order, capture=where, summary=summary)
        if out is not None:
            out.publish_bytes(manifest.name, manifest.read_bytes())

    if not resume:
        # An earlier run's journal must not outlive the manifest it belongs to.
        with contextlib.suppress(FileNotFoundError):
            journal_path.unlink()
    save_manifest()
    segments = None
    if out is not None:
        # The earlier run's segments are in the manifest just published (or belong to a run redone).
        _drop_segments(out, journal_path.name)
        segments = _Segments(out, journal_path)
    journal = Journal(journal_path, run)
    staging = out.staging if out is not None else folder / staging_name()
    failed: list[tuple[str, str]] = []
    by_id = {f.frame_id: f for f in cap.frames}
    try:
        if files is not None and out is None:
            try:
                staging.mkdir()
            except OSError as err:
                raise OutputError(f"{staging}: cannot create the staging folder: {err.strerror or err}") from err
        if progress:
            for frame_id in kept:
                progress(frame_id)
        todo = dataclasses.replace(cap, frames=tuple(f for f in cap.frames if f.frame_id not in kept))
        # A cluster's workers cannot write into this machine's staging folder of a URL output.
        where_to: Path | PublishTarget = staging
        if out is not None and scheduler is not None and files is not None:
            from gbuftools.io.remote import PublishTarget

            if out.url.lower().startswith("memory://"):
                raise OutputError(f"{out.url}: a memory:// output lives in this process only; the cluster's "
                                  "workers would upload into their own memory (run without --scheduler)")
            where_to = PublishTarget(out.url, out.storage_options)
        task_job = job if files is None else (job[0], where_to, *job[1:])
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
                    # A message may name local copies (label images mirrored from a URL): named as given.
                    text = rename(str(error))
                    log.warning("frame %s failed: %s", frame_id, text)
                    failed.append((frame_id, text))
                    record: dict[str, Any] = {"frame": frame_id, "status": "failed", "error": text}
                    for name in frame_files(by_id[frame_id]):
                        with contextlib.suppress(FileNotFoundError):
                            (staging / name).unlink()
                elif files is None:
                    score, facts, hashing = result
                    record = {"frame": frame_id, "status": "done", "inputs": facts, "result": _result_doc(score),
                              "seconds": {**score.timing, "hash_inputs": hashing}}
                else:
                    t0 = time.perf_counter()
                    # A cluster worker has uploaded a URL output's files itself (PublishTarget).
                    published = result.pop("published", False)
                    for name in result["outputs"]:
                        if published:
                            continue
                        if out is not None:
                            out.publish(name)
                        else:
                            _commit(staging, folder, name)
                    # A frame's write is its files written in staging and moved or uploaded into place.
                    seconds = {**result["seconds"]}
                    seconds["write"] = seconds.get("write", 0.0) + time.perf_counter() - t0
                    record = {"frame": frame_id, "status": "done", **result, "seconds": seconds}
                # In memory first: the frame's files are in place, so a manifest compacted after
                # an interrupt here must hold the record even if the journal line never landed.
                new.frames[frame_id] = record
                t0 = time.perf_counter()
                journal.append(record)
                if files is None and error is None:
                    # A score's only write is its record: timed once it is written, so the time is
                    # in the compacted manifest and the report, not in the journal line itself.
                    wrote = time.perf_counter() - t0
                    record["seconds"]["write"] = wrote
                    record["result"]["timing"]["write"] = wrote
                if segments is not None:
                    segments.flush()
                if progress:
                    progress(frame_id)
        for name, data in aggregates.items():
            path = out.staged(name) if out is not None else folder / name
            try:
                write_bytes_atomic(path, data)
            except OSError as err:
                raise OutputError(f"{path}: cannot write: {err.strerror or err}") from err
            new.files[name] = output_facts(path)
            if out is not None:
                out.publish(name)
        new.complete = True
    except BaseException as err:
        if out is None:
            shutil.rmtree(staging, ignore_errors=True)
        journal.close()
        if segments is not None:
            # Should the manifest not get there, the journal's last records are on the store all the same.
            with contextlib.suppress(OutputError):
                segments.flush(force=True)
        # Keep the journal unless its records are safely in the manifest (a full disk may refuse it).
        with contextlib.suppress(OutputError):
            save_manifest(_summary(new))
            journal.remove()
            if out is not None:
                _drop_segments(out, journal_path.name)
        base = str(staging.parent)
        if out is not None and isinstance(err, OutputError) and base in str(err):
            # A write that failed in the local staging folder: name the file at the URL.
            raise OutputError(str(err).replace(f"{base}/staging", out.url.rstrip("/")).replace(
                base, out.url.rstrip("/"))) from err
        raise
    if out is None:
        shutil.rmtree(staging, ignore_errors=True)
    journal.close()
    save_manifest(_summary(new))
    journal.remove()
    if out is not None:
        _drop_segments(out, journal_path.name)
    return new, failed, tuple(kept)


# Seconds between uploads of a URL run's new journal records: what a SIGKILLed run loses at most.
CHECKPOINT_SECONDS = 30.0


def _checkpoint_seconds() -> float:
    """``GBUFTOOLS_CHECKPOINT_SECONDS``, else CHECKPOINT_SECONDS: a shorter wait loses less of a
    SIGKILLed run (a preempted spot instance) for an upload per wait."""
    value = os.environ.get("GBUFTOOLS_CHECKPOINT_SECONDS", "")
    if not value:
        return CHECKPOINT_SECONDS
    try:
        seconds = float(value)
    except ValueError:
        seconds = -1.0
    if not 0.0 <= seconds < float("inf"):
        raise OutputError(f"GBUFTOOLS_CHECKPOINT_SECONDS: expected a number of seconds >= 0, found {value!r}")
    return seconds


class _Segments:
    """A run's journal on a store, which cannot append to an object: every _checkpoint_seconds() the
    records written since the last upload go up as one object ``<journal>.<seq:06d>``
    (``.gbuf-journal.jsonl.000001``), itself a journal (the header line, then those records).
    Uploading the growing journal whole instead would cost time quadratic in the run's length."""

    def __init__(self, out: RemoteOutput, journal: Path) -> None:
        self.out, self.journal, self.every = out, journal, _checkpoint_seconds()
        self.seq, self.offset, self.last = 1, 0, time.monotonic()

    def flush(self, *, force: bool = False) -> None:
        if not force and time.monotonic() - self.last < self.every:
            return
        self.last = time.monotonic()
        try:
            data = self.journal.read_bytes()
        except OSError as err:
            raise OutputError(f"{self.journal}: cannot read the run's journal: {err.strerror or err}") from err
        header_end = data.find(b"\n") + 1
        start, end = max(self.offset, header_end), data.rfind(b"\n") + 1  # whole lines only
        if header_end and end > start:
            self.out.publish_bytes(f"{self.journal.name}.{self.seq:06d}", data[:header_end] + data[start:end])
            self.seq, self.offset = self.seq + 1, end


def _segment_names(out: RemoteOutput, journal_name: str) -> list[str]:
    prefix = f"{journal_name}."
    return [n for n in out.names(prefix) if n[len(prefix):].isdigit()]


def _pull_state(out: RemoteOutput, manifest: Path, journal: Path) -> None:
    """The store's manifest and journal segments as a local manifest and journal (in ``out.work``),
    for load_state to read as a folder's."""
    if (data := out.read_bytes(manifest.name)) is not None:
        manifest.write_bytes(data)
    parts = []
    for i, name in enumerate(_segment_names(out, journal.name)):
        part = out.read_bytes(name) or b""
        # Each segment repeats the header line; the joined journal has it once.
        parts.append(part if i == 0 else part.partition(b"\n")[2])
    if parts:
        journal.write_bytes(b"".join(parts))


def _drop_segments(out: RemoteOutput, journal_name: str) -> None:
    for name in _segment_names(out, journal_name):
        out.remove(name)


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
               resume: bool = False, scheduler: str | None = None,
               storage_options: Mapping[str, Any] | None = None) -> Written:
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

    ``path`` and ``out`` may be fsspec URLs (see :func:`open_capture`; ``out`` as in
    :func:`remote_output`, whose written paths are then relative to it); ``storage_options``
    go to the capture's file system.
    """
    cap = open_capture(path, profile, camera=camera, storage_options=storage_options)

    def files(frame: FrameFiles) -> list[str]:
        return [f"{frame.frame_id}.exr"]

    run = make_settings("decode", profile=profile, options={"camera": dict(sorted((camera or {}).items()))})
    with remote_output(out) as (folder, remote):
        state, failed, kept = _run_frames(cap, folder / MANIFEST, run, ("decode",), files=files, overwrite=overwrite,
                                          resume=resume, fail_fast=fail_fast, progress=progress, jobs=jobs,
                                          scheduler=scheduler, out=remote)
    return _written(Path() if remote else folder, cap, state, files, failed, (), kept)


@contextlib.contextmanager
def remote_output(out: str | Path, *, scheduler: str | None = None) -> Iterator[tuple[Path, RemoteOutput | None]]:
    """The local folder a run writes its outputs and manifest in, and for an fsspec URL ``out``
    (``file://`` ones are local paths) the RemoteOutput that publishes them: each committed file
    is uploaded so that a reader sees it whole or not at all. Its staging folder, local, is
    removed when the block ends. ``scheduler`` refuses a URL: for an export, staged whole here."""
    target = local_or_url(out)
    if isinstance(target, Path):
        yield target, None
        return
    if scheduler is not None:
        raise OutputError(f"{target}: an export at a URL is staged whole on this machine, where the cluster's "
                          "workers cannot write; with --scheduler export to a folder the workers share")
    from gbuftools.io.remote import RemoteOutput

    with RemoteOutput(target) as remote:
        yield remote.work, remote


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
                resume: bool = False, scheduler: str | None = None,
                storage_options: Mapping[str, Any] | None = None) -> Written:
    """Write ``<frame>.png`` (16-bit class ids), ``<frame>_preview.png`` and ``classes.json``.

    A frame that cannot be read is skipped and listed in the result's ``failed``
    (``fail_fast``: raise at the first; the frames before it stay written). Frames are
    committed one by one and recorded in ``out/gbuf-manifest.json`` as for :func:`decode_dir`,
    so ``resume`` finishes a killed run; ``scheduler`` and URLs as for :func:`decode_dir`."""
    refuse_undecodable(rules, profile, rules.channels)
    wanted = list(rules.channels)
    if "base_color" in profile.channels:
        wanted.append("base_color")
    cap = open_capture(path, profile, channels=wanted, camera=camera, storage_options=storage_options)

    def files(frame: FrameFiles) -> list[str]:
        return [f"{frame.frame_id}.png", f"{frame.frame_id}_preview.png"]

    run = make_settings("segment", profile=profile, rules=rules,
                        options={"camera": dict(sorted((camera or {}).items()))})
    aggregates = {"classes.json": (json.dumps(classes_document(rules), indent=2) + "\n").encode()}
    with remote_output(out) as (folder, remote):
        state, failed, kept = _run_frames(cap, folder / MANIFEST, run, ("segment", rules), files=files,
                                          aggregates=aggregates, overwrite=overwrite, resume=resume,
                                          fail_fast=fail_fast, progress=progress, jobs=jobs, scheduler=scheduler,
                                          out=remote)
    return _written(Path() if remote else folder, cap, state, files, failed, aggregates, kept)


def match_profile(path: str | Path) -> Profile:
    """The one built-in or installed profile whose required targets all appear in the capture.

    Raises ``NoMatchingProfileError`` when none or several match, listing every
    candidate and why it was rejected or that it matched. ``path`` may be an fsspec URL.
    """
    target = local_or_url(path)
    remote = None
    if isinstance(target, str):
        from gbuftools.io.remote import RemoteCapture

        remote = RemoteCapture(target)
        listing = remote.listing()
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
            frames = (_frames(prof, target, required) if remote is None else
                      _frames(prof, Path(), required, listing=listing, where=remote.url))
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
            with _local_frame(remote, frames[0]) as first:
                read_frame_targets(prof, first, [t for t in prof.targets if t in first.files])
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


@contextlib.contextmanager
def _local_frame(remote: RemoteCapture | None, frame: FrameFiles) -> Iterator[FrameFiles]:
    """A frame's files as local files: themselves, or for a URL capture copies of its targets."""
    if remote is None:
        yield frame
        return
    with remote.fetch([p.as_posix() for p in frame.files.values()]) as got:
        yield got.frame(frame)


def _warn_lossy(shown: str, codecs: tuple[str, ...], *, stacklevel: int) -> None:
    warnings.warn(LossyCompressionWarning(
        f"{shown}: lossy EXR compression ({', '.join(codecs)}) shifts material values (by up to 0.03 in "
        "roughness/metallic/specular on a test frame) and so mask labels; capture with ZIP, PIZ or no "
        "compression"), stacklevel=stacklevel)


def inspect_dir(path: str | Path, *, profile: Profile | None = None, check: bool = False) -> dict[str, Any]:
    """Describe a capture: the profile, frames, targets, channels, value ranges and NaN counts.
    ``path`` may be an fsspec URL: each frame is then read through local copies of its files."""
    prof = profile or match_profile(path)
    required = [t for t, s in prof.targets.items() if not s.optional] or list(prof.targets)
    target = local_or_url(path)
    if isinstance(target, str):
        from gbuftools.io.remote import RemoteCapture

        remote = RemoteCapture(target)
        listing = remote.listing()
        frames = _frames(prof, Path(), required, listing=listing, where=target)
        cap = Capture(Path(), prof, tuple(frames), tuple(prof.decodable), requested=False, remote=remote,
                      extras={f.frame_id: _extra_names(prof, f, set(listing)) for f in frames})
    else:
        frames = _frames(prof, target, required)
        cap = Capture(target, prof, tuple(frames), tuple(prof.decodable), requested=False)
    out_frames = []
    for frame in frames:
        with cap.local(frame, every_file=True) as (lcap, lframe):
            targets = {}
            for tname, fpath in lframe.files.items():
                data, facts = read_raw(fpath)
                if codecs := lossy_codecs(facts):
                    _warn_lossy(lcap._shown(fpath), codecs, stacklevel=3)
                targets[tname] = {
                    "file": lcap._shown(fpath),
                    "compression": facts.get("compression", ""),
                    "channels": {n: _stats(a) for n, a in data.items()},
                }
            entry: dict[str, Any] = {"frame": frame.frame_id, "targets": targets,
                                     "missing": list(frame.missing)}
            if check and not frame.missing:
                with warnings.catch_warnings():
                    # Each lossy file was named above; the checks' read would name it again.
                    warnings.simplefilter("ignore", LossyCompressionWarning)
                    decoded = dataclasses.replace(lcap, frames=(lframe,)).read(lframe)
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
    "remote_output",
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
                # As evaluate decodes: validity left to the table kernel's pass when rules run.
                decoded = cap.read(frame, timing, defer_valid=rules is not None)
                totals["bare_read"] += t1 - t0
                totals["read_overhead"] += max(timing["read"] - (t1 - t0), 0.0)
                totals["decode"] += timing["decode"]
                if rules is None:
                    continue
                t2 = time.perf_counter()
                # The truth evaluate scores against: a coded id channel's codes where it has them.
                truth: IndexArray | CodedTruth | None = None
                if rules.ground_truth:
                    truth = coded_truth(decoded, rules) or truth_from_channel(decoded, rules)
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
