"""``export_dir``: label a capture and write it in training-dataset formats, staged, resumable, deterministic."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gbuftools._version import __version__
from gbuftools.classify import classify
from gbuftools.errors import CaptureError, ExportError, GbufError, OutputError, OutputExistsError
from gbuftools.export.formats import FORMAT_NAMES, ExportContext, Format, FrameLabels, Record, registry, write_json
from gbuftools.export.images import PREVIEW_DOC, TONEMAP_DOC, frame_image
from gbuftools.export.instances import CONNECTIVITY, ID_CHANNELS, find_instances
from gbuftools.export.yolo import DEFAULT_TOLERANCE
from gbuftools.io import write_image
from gbuftools.io.capture import FrameFiles
from gbuftools.pipeline import (
    Capture,
    classes_document,
    local_or_url,
    map_frames,
    open_capture,
    refuse_undecodable,
    resolve_jobs,
    staged_output,
)
from gbuftools.profiles import Profile
from gbuftools.rules import RuleSet

log = logging.getLogger("gbuftools")

MANIFEST = "export.json"
CLASSES = "classes.json"
INSTANCE_MODES = ("auto", *ID_CHANNELS, "components")
Progress = Callable[[str], None]


@dataclass(frozen=True, slots=True)
class ExportResult:
    """What an export wrote: every file of it, the frames redone and kept, the instances found."""

    out: Path
    files: list[Path]
    redone: tuple[str, ...]
    kept: tuple[str, ...]
    instances: int
    instance_source: str
    # (frame id, error) of frames that could not be read: left out of this export and its
    # files that cover every frame, and redone by a --resume.
    failed: tuple[tuple[str, str], ...] = ()


def parse_formats(formats: str | Iterable[str]) -> tuple[str, ...]:
    """Format names from ``"ids,coco"`` or a list, checked, in the order given, without repeats."""
    names = [f.strip() for f in (formats.split(",") if isinstance(formats, str) else formats)]
    names = [n for n in names if n]
    if not names:
        raise ExportError(f"no export format given; formats: {', '.join(FORMAT_NAMES)}")
    unknown = [n for n in names if n not in FORMAT_NAMES]
    if unknown:
        raise ExportError(f"unknown export format {unknown[0]!r}; formats: {', '.join(FORMAT_NAMES)}")
    return tuple(dict.fromkeys(names))


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _rel(path: Path, root: Path) -> str:
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else str(path)


def _things(rules: RuleSet, stuff: Iterable[str]) -> tuple[int, ...]:
    stuff = tuple(stuff)
    names = [c.name for c in rules.classes]
    for name in stuff:
        if name not in names:
            from gbuftools.channels import suggest
            raise ExportError(f"{rules.path}: stuff class {name!r} is not a class of the rules"
                              + suggest(name, names) + f"; classes: {', '.join(names)}")
    return tuple(c.id for c in rules.classes if c.name not in stuff)


def _id_channel(mode: str, profile: Profile, frames: Iterable[FrameFiles], things: tuple[int, ...]) -> str | None:
    if mode not in INSTANCE_MODES:
        raise ExportError(f"instances: expected one of {', '.join(INSTANCE_MODES)}, found {mode!r}")
    if mode == "components" or not things:
        return None
    if mode != "auto":
        if mode not in profile.decodable:
            has = ", ".join(c for c in ID_CHANNELS if c in profile.decodable) or "no id channel"
            raise ExportError(f"instances = {mode!r}, but profile {profile.id} does not decode {mode}; it "
                              f"decodes {has}; use instances = auto or components")
        return mode
    frames = list(frames)
    for channel in ID_CHANNELS:
        if channel in profile.decodable:
            targets = profile.targets_for({channel})
            if all(t in f.files for f in frames for t in targets):
                return channel
    return None


def _instance_doc(channel: str | None) -> dict[str, Any]:
    if channel is None:
        return {"source": "connected components", "connectivity": CONNECTIVITY,
                "rule": "one instance per 8-connected region of a thing class's mask (no id channel is used)"}
    return {"source": channel, "connectivity": CONNECTIVITY,
            "rule": f"one instance per (class, {channel}) pair: the class's pixels holding that id, connected or "
                    f"not; pixels with {channel} 0 (no id) form one instance per 8-connected region"}


def _load_manifest(out: Path) -> dict[str, Any] | None:
    path = out / MANIFEST
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise OutputError(f"{path}: cannot read the existing export's manifest: {err}; pass --overwrite "
                          "to replace the export") from err
    if not isinstance(doc, dict) or doc.get("format") != "gbuftools-export":
        raise OutputError(f"{path}: not a gbuf export manifest; pass --overwrite to replace it")
    return doc


def _valid(out: Path, files: Mapping[str, str]) -> bool:
    return all((out / rel).is_file() and _sha256(out / rel) == sha for rel, sha in files.items())


def export_dir(path: str | Path, out: str | Path, *, profile: Profile, rules: RuleSet,
               formats: str | Iterable[str], camera: Mapping[str, float] | None = None,
               overwrite: bool = False, resume: bool = False, instances: str = "auto",
               stuff: Iterable[str] = (), tolerance: float = DEFAULT_TOLERANCE,
               progress: Progress | None = None, jobs: int | None = 1, scheduler: str | None = None,
               fail_fast: bool = False) -> ExportResult:
    """Label every frame of a capture and write it in training-dataset formats.

    Parameters
    ----------
    path, out
        The capture folder and the export folder.
    profile, rules
        The engine profile and the rules that label the pixels.
    formats
        Format names (``"ids,coco"`` or a list): ids, voc, cityscapes, coco,
        coco-panoptic, yolo-seg.
    overwrite, resume
        An existing export is refused unless one is given. ``overwrite``
        rewrites every frame; ``resume`` keeps frames whose sources and files are
        unchanged since the last export (checked by sha256) and redoes the rest;
        files that cover every frame are always rebuilt.
    instances
        ``auto`` (object_id, else stencil, else connected components),
        ``object_id``, ``stencil`` or ``components``.
    stuff
        Class names exported as regions rather than objects (no instances).
    tolerance
        Polygon simplification tolerance in pixels (yolo-seg).
    jobs
        Worker processes (None: as :func:`gbuftools.pipeline.resolve_jobs` decides); the
        files are byte-identical at any count.
    scheduler
        A Dask scheduler's address (``tcp://host:8786``): the cluster's workers label and
        write the frames instead of ``jobs`` local processes, into the staging folder inside
        ``out``, which must be on a file system the workers share; the files are the same.

    fail_fast
        Stop at the first frame that cannot be read (its CaptureError), leaving ``out`` as it
        was. Without it such a frame is logged, listed in the result's ``failed`` and in
        ``export.json``, and left out of the export (a ``resume`` tries it again).

    Every file is written to a staging folder inside ``out`` and moved into place only when
    the run ends, so an export that fails (a bad rules file, a full disk, ``fail_fast``)
    leaves ``out`` as it was. The same inputs give byte-identical files.
    """
    names = parse_formats(formats)
    if overwrite and resume:
        raise ExportError("overwrite and resume exclude each other: overwrite redoes every frame, resume keeps "
                          "the frames already exported")
    if not tolerance >= 0:
        raise ExportError(f"polygon tolerance: expected a number of pixels >= 0, found {tolerance}")
    fmts: list[Format] = [registry()[n] for n in names]
    ctx = ExportContext(rules, _things(rules, stuff), float(tolerance))
    for fmt in fmts:
        fmt.check(ctx)

    # An fsspec URL capture stays a str: its frames are read through local copies (open_capture).
    capture = local_or_url(path)
    out = Path(out)
    refuse_undecodable(rules, profile, rules.channels)
    channels = list(rules.channels)
    if "base_color" in profile.decodable and "base_color" not in channels:
        channels.append("base_color")
    probe = open_capture(capture, profile, channels=channels, camera=camera)
    id_channel = _id_channel(instances, profile, probe.frames, ctx.things)
    cap = open_capture(capture, profile, channels=[*channels, id_channel], camera=camera) if id_channel else probe

    settings = {"profile": {"id": profile.id, "digest": profile.digest, "options": dict(profile.selected)},
                "rules": {"id": rules.id, "digest": rules.digest}, "formats": list(names),
                "things": [ctx.cls(c).name for c in ctx.things], "stuff": [ctx.cls(c).name for c in ctx.stuff],
                "instances": instances, "polygon_tolerance_px": ctx.tolerance,
                "camera": dict(sorted((camera or {}).items()))}
    existed = out.exists()
    old = _load_manifest(out) if existed else None
    if old is not None and not (overwrite or resume):
        raise OutputExistsError(f"{out}: holds an export already ({MANIFEST}); pass --overwrite to replace it "
                                "or --resume to keep its finished frames")
    if resume and old is not None and old.get("settings") != settings:
        changed = sorted(k for k in settings if old.get("settings", {}).get(k) != settings[k])
        raise OutputExistsError(f"{out}: the existing export was made with other settings ({', '.join(changed)}); "
                                "--resume keeps frames only of the same export; pass --overwrite to redo it")

    if cap.remote is None:
        sources = {f.frame_id: _frame_sources(cap.path, profile, f) for f in cap.frames}
    else:
        # Hashing every frame's inputs here would download the capture once more: the store's
        # listing gives each file's size and version in one request.
        listed = cap.remote.listing_facts()
        sources = {f.frame_id: _remote_sources(cap, f, listed) for f in cap.frames}
    kept, records = _keepable(out, old, fmts, sources) if resume and old is not None else ({}, {})
    redo = [f for f in cap.frames if f.frame_id not in kept]
    written = [f"images/{f.frame_id}.png" for f in redo]
    written += [n for f in redo for fmt in fmts for n in fmt.frame_files(f.frame_id)]
    aggregates = [CLASSES, *(a for fmt in fmts for a in fmt.aggregates)]
    index = {f.frame_id: i for i, f in enumerate(cap.frames, start=1)}
    entries: dict[str, dict[str, Any]] = dict(kept)
    failed: list[tuple[str, str]] = []
    skipped: set[str] = set()

    try:
        with staged_output(out, [*written, *aggregates, MANIFEST], overwrite=overwrite or resume,
                           skipped=skipped) as staging:
            try:
                todo = dataclasses.replace(cap, frames=tuple(redo))
                job = (staging, capture, rules, ctx, fmts, id_channel, index, sources)
                for frame_id, done, error in map_frames(todo, job, resolve_jobs(jobs, todo), _export_task,
                                                        scheduler=scheduler):
                    if error is not None:
                        if fail_fast:
                            raise error
                        log.warning("frame %s failed: %s", frame_id, error)
                        failed.append((frame_id, str(error)))
                        skipped.update([f"images/{frame_id}.png",
                                        *(n for fmt in fmts for n in fmt.frame_files(frame_id))])
                        continue
                    entries[frame_id], frame_records = done
                    for fmt_name, record in frame_records.items():
                        records.setdefault(fmt_name, {})[frame_id] = record
                    if progress:
                        progress(frame_id)
                exported = [f for f in cap.frames if f.frame_id in entries]
                for fmt in fmts:
                    if fmt.aggregates:
                        fmt.write_aggregates(staging, [(None, f.frame_id, index[f.frame_id],
                                                        records.get(fmt.name, {}).get(f.frame_id))
                                                       for f in exported], ctx)
                write_json(staging / CLASSES, classes_document(rules))
                frames = [entries[f.frame_id] for f in exported]
                manifest = {
                    "format": "gbuftools-export", "format_version": 1,
                    "writer": {"name": "gbuftools", "version": __version__},
                    "capture": str(path), "settings": settings,
                    "instances": _instance_doc(id_channel),
                    "image": _image_doc(frames),
                    "totals": {"frames": len(frames), "instances": sum(f["instances"] for f in frames)},
                    "frames": frames,
                    "failed_frames": [{"frame": frame_id, "error": error} for frame_id, error in failed],
                    "aggregates": {a: _sha256(staging / a) for a in aggregates},
                }
                write_json(staging / MANIFEST, manifest)
                # Folders appear in ``out`` only now that every file is ready.
                for name in [*written, *aggregates]:
                    if name not in skipped:
                        (out / name).parent.mkdir(parents=True, exist_ok=True)
            except GbufError as err:
                # staged_output turns any OSError raised inside it into "cannot write outputs";
                # a capture error (an OSError) keeps its own message by leaving as _Failed.
                raise _Failed(err) from err
    except _Failed as failed:
        _clean(out, existed)
        raise failed.error from failed.error.__cause__
    except BaseException:
        _clean(out, existed)
        raise
    _remove_stale(out, old, manifest)
    files = sorted({out / rel for f in frames for rel in f["files"]} | {out / a for a in aggregates} | {out / MANIFEST})
    return ExportResult(out, files, tuple(f.frame_id for f in redo if f.frame_id in entries), tuple(f for f in kept),
                        manifest["totals"]["instances"], manifest["instances"]["source"], tuple(failed))


class _Failed(Exception):
    """Carries a GbufError out of staged_output unchanged."""

    def __init__(self, error: GbufError) -> None:
        super().__init__(str(error))
        self.error = error


def _clean(out: Path, existed: bool) -> None:
    if not existed and out.is_dir() and not any(out.iterdir()):
        out.rmdir()


def _frame_sources(capture: Path, profile: Profile, frame: FrameFiles) -> dict[str, str]:
    from gbuftools.export.images import find_image

    files = sorted(frame.files.values())
    image = find_image(profile, frame, capture)
    if image is not None:
        files.append(image)
    return {_rel(p, capture): _sha256(p) for p in files}


def _remote_sources(cap: Capture, frame: FrameFiles, listed: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """A URL capture's frame sources as ``size:version`` tokens: its targets and final image (the first
    of its extra names that is no camera file, as find_image picks it)."""
    images = [n for n in cap.extras.get(frame.frame_id, ()) if not n.endswith("camera.json")][:1]
    names = sorted([p.as_posix() for p in frame.files.values()] + images)
    return {n: f"{listed[n]['size']}:{listed[n]['version']}" for n in names if n in listed}


def _keepable(out: Path, old: dict[str, Any], fmts: list[Format],
              sources: Mapping[str, dict[str, str]]) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Record]]]:
    """Frames of an existing export that are unchanged, and their aggregate records read back."""
    if not _valid(out, old.get("aggregates", {})):
        log.info("resume: the aggregate files changed since the last export; redoing every frame")
        return {}, {}
    kept = {}
    for entry in old.get("frames", []):
        fid = entry.get("id")
        if fid in sources and entry.get("sources") == sources[fid] and _valid(out, entry.get("files", {})):
            kept[fid] = entry
    records: dict[str, dict[str, Record]] = {}
    for fmt in fmts:
        if fmt.records:
            found = fmt.read_records(out)
            kept = {fid: e for fid, e in kept.items() if fid in found}
            records[fmt.name] = {fid: found[fid] for fid in kept}
    return kept, records


def _export_task(cap: Any, job: tuple[Any, ...], i: int) -> tuple[str, Any, CaptureError | None]:
    """One frame of an export, in this process or a worker: its manifest entry and format
    records, or the error that stops the export."""
    staging, capture, rules, ctx, fmts, id_channel, index, sources = job
    ff = cap.frames[i]
    records: dict[str, dict[str, Record]] = {}
    try:
        # A URL capture's frame is exported from local copies of its files (one fetch for all it reads).
        with cap.local(ff) as (lcap, lff):
            entry = _export_frame(lcap, lff, staging, lcap.path if cap.remote is not None else capture, rules, ctx,
                                  fmts, id_channel, index[ff.frame_id], records, sources[ff.frame_id])
    except CaptureError as err:
        return ff.frame_id, None, err
    return ff.frame_id, (entry, {name: r[ff.frame_id] for name, r in records.items()}), None


def _export_frame(cap: Any, ff: FrameFiles, staging: Path, capture: Path, rules: RuleSet, ctx: ExportContext,
                  fmts: list[Format], id_channel: str | None, index: int,
                  records: dict[str, dict[str, Record]], sources: dict[str, str]) -> dict[str, Any]:
    decoded = cap.read(ff)
    label_map, _ = classify(decoded, rules)
    labels = label_map.labels
    ids = decoded.channels[id_channel] if id_channel else None
    found = find_instances(labels, ctx.things, ids)
    image = frame_image(cap.profile, ff, capture, decoded)
    image_rel = f"images/{ff.frame_id}.png"
    (staging / "images").mkdir(parents=True, exist_ok=True)
    write_image(staging / image_rel, image.pixels)
    frame = FrameLabels(ff.frame_id, index, labels, found, image_rel)
    files = [image_rel]
    for fmt in fmts:
        record = fmt.write_frame(staging, frame, ctx)
        if record is not None:
            records.setdefault(fmt.name, {})[ff.frame_id] = record
        files += fmt.frame_files(ff.frame_id)
    return {"id": ff.frame_id, "sources": sources, "image": image.info, "instances": len(found),
            "files": {rel: _sha256(staging / rel) for rel in files}}


def _image_doc(frames: list[dict[str, Any]]) -> dict[str, Any]:
    kinds = sorted({f["image"]["source"] for f in frames})
    doc: dict[str, Any] = {"sources": kinds}
    if any(f["image"]["tonemap"] for f in frames):
        doc["tonemap"] = TONEMAP_DOC
    if "base_color preview" in kinds:
        doc["preview"] = PREVIEW_DOC
    return doc


def _remove_stale(out: Path, old: dict[str, Any] | None, new: dict[str, Any]) -> None:
    """Delete files the previous export listed that this one no longer has (a frame gone from the capture)."""
    if old is None:
        return
    keep = {rel for f in new["frames"] for rel in f["files"]} | set(new["aggregates"]) | {MANIFEST}
    listed = {rel for f in old.get("frames", []) for rel in f.get("files", {})} | set(old.get("aggregates", {}))
    for rel in sorted(listed - keep):
        target = out / rel
        if target.is_file() and target.resolve().is_relative_to(out.resolve()):
            target.unlink()
