"""``export_dir``: label a capture and write training datasets to a folder or URL, staged, resumable, deterministic."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import posixpath
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gbuftools._defaults import FORMAT_NAMES, ID_CHANNELS, INSTANCE_MODES
from gbuftools._version import __version__
from gbuftools.classify import classify
from gbuftools.errors import CaptureError, ExportError, GbufError, OutputError, OutputExistsError, reworded
from gbuftools.export.formats import ExportContext, Format, FrameLabels, Record, registry, write_json
from gbuftools.export.images import PREVIEW_DOC, TONEMAP_DOC, frame_image
from gbuftools.export.instances import CONNECTIVITY, find_instances
from gbuftools.export.yolo import DEFAULT_TOLERANCE
from gbuftools.io import write_image
from gbuftools.io.capture import FrameFiles
from gbuftools.pipeline import (
    Capture,
    classes_document,
    local_or_url,
    map_frames,
    open_capture,
    ordered_window,
    refuse_undecodable,
    remote_output,
    resolve_jobs,
    staged_output,
)
from gbuftools.profiles import Profile
from gbuftools.rules import RuleSet

if TYPE_CHECKING:
    from gbuftools.io.remote import RemoteOutput

log = logging.getLogger("gbuftools")

MANIFEST = "export.json"
CLASSES = "classes.json"
Progress = Callable[[str], None]
# Uploads (and read-backs of a resume) at once to a URL export: each is a round trip to the store.
_URL_THREADS = 8


@dataclass(frozen=True, slots=True)
class ExportResult:
    """What an export wrote: every file of it, the frames redone and kept, the instances found.
    For an export at a URL ``out`` is the URL and ``files`` are relative to it."""

    out: Path | str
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


def _old_manifest(dest: _Folder | _Url, *, overwrite: bool) -> dict[str, Any] | None:
    """The existing export's manifest, None when there is none. With ``overwrite`` one that is not
    an export manifest is replaced like any other file (what it lists is then not known, so no file
    is removed as stale); one that cannot be read (I/O, network) is an error either way."""
    where = dest.where(MANIFEST)
    data = dest.manifest()
    if data is None:
        return None
    try:
        try:
            doc = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise OutputError(f"{where}: cannot read the existing export's manifest: {err}; pass --overwrite "
                              "to replace the export") from err
        if not isinstance(doc, dict) or doc.get("format") != "gbuftools-export":
            raise OutputError(f"{where}: not a gbuf export manifest; pass --overwrite to replace it")
    except OutputError as err:
        if not overwrite:
            raise
        log.warning("%s; replacing it (--overwrite)", err)
        return None
    return doc


def _plain(rel: str) -> bool:
    """Whether a name an export.json lists is a relative posix name inside the export: a
    hand-edited manifest must not make a resume read, or a stale-file removal delete, anything
    outside it."""
    from gbuftools.io.remote import is_relative_name

    return is_relative_name(rel)


class _Folder:
    """An export folder: staged in a folder inside it, moved into place by renames at the end."""

    def __init__(self, out: Path) -> None:
        self.target: Path | str = out
        self.out = out
        self.shown = str(out)
        self.existed = out.exists()

    def where(self, rel: str) -> str:
        return str(self.out / rel)

    def manifest(self) -> bytes | None:
        path = self.out / MANIFEST
        if not path.exists():
            return None
        try:
            return path.read_bytes()
        except OSError as err:
            raise OutputError(f"{path}: cannot read the existing export's manifest: {err.strerror or err}") from err

    def intact(self, maps: list[Mapping[str, str]], *, keep: bool = False) -> list[bool]:
        """Per map of name → sha256, whether every file is there with that hash."""
        return [all(_plain(rel) and (self.out / rel).is_file() and _sha256(self.out / rel) == sha
                    for rel, sha in files.items()) for files in maps]

    def records(self, fmt: Format) -> dict[str, Record]:
        return fmt.read_records(self.out)

    @contextlib.contextmanager
    def staged(self, names: list[str], *, overwrite: bool, skipped: set[str]) -> Iterator[Path]:
        with staged_output(self.out, names, overwrite=overwrite, skipped=skipped) as staging:
            yield staging
            # Folders appear in ``out`` only now that every file is ready.
            for name in names:
                if name not in skipped:
                    (self.out / name).parent.mkdir(parents=True, exist_ok=True)

    def named(self, err: GbufError) -> GbufError:
        return err

    def clean(self) -> None:
        if not self.existed and self.out.is_dir() and not any(self.out.iterdir()):
            self.out.rmdir()

    def remove(self, rel: str) -> None:
        target = self.out / rel
        if target.is_file() and target.resolve().is_relative_to(self.out.resolve()):
            try:
                target.unlink()
            except OSError as err:
                raise OutputError(f"{target}: cannot remove this file of the previous export, which the new "
                                  f"export.json no longer lists: {err.strerror or err}") from err

    def files(self, rels: Iterable[str]) -> list[Path]:
        return sorted(self.out / rel for rel in rels)


class _Url:
    """An export at an fsspec URL: staged whole in a local folder of a RemoteOutput, each file then
    uploaded whole (see :mod:`gbuftools.io.remote`), ``export.json`` last."""

    def __init__(self, remote: RemoteOutput) -> None:
        self.remote = remote
        self.target: Path | str = remote.url
        self.shown = remote.url
        # Local copies of the previous export's aggregate files, read back by a resume.
        self.previous = remote.work / "previous"

    def where(self, rel: str) -> str:
        return self.remote.where(rel)

    def manifest(self) -> bytes | None:
        return self.remote.read_bytes(MANIFEST)

    def _sha256(self, rel: str, copy: Path | None) -> str | None:
        """The sha256 of ``rel`` at the URL, streamed (and saved to ``copy`` when given); None when absent."""
        fs, h = self.remote.fs, hashlib.sha256()
        try:
            with contextlib.ExitStack() as stack:
                src = stack.enter_context(fs.open(posixpath.join(self.remote.root, rel), "rb"))
                if copy is not None:
                    copy.parent.mkdir(parents=True, exist_ok=True)
                    dst = stack.enter_context(copy.open("wb"))
                for block in iter(lambda: src.read(1 << 20), b""):
                    h.update(block)
                    if copy is not None:
                        dst.write(block)
        except Exception as err:
            if copy is not None:
                # A part copy must not pass for the file later.
                with contextlib.suppress(OSError):
                    copy.unlink()
            if isinstance(err, (FileNotFoundError, IsADirectoryError)):
                return None
            reason = err.strerror if isinstance(err, OSError) and err.strerror else f"{type(err).__name__}: {err}"
            raise OutputError(f"{self.where(rel)}: cannot read back the previous export's file: {reason}") from err
        return h.hexdigest()

    def intact(self, maps: list[Mapping[str, str]], *, keep: bool = False) -> list[bool]:
        """Per map of name → sha256, whether every file at the URL has that hash: each file is
        streamed from the store and hashed (a resume reads the kept files once); ``keep`` saves
        the copies for :meth:`records`."""
        import concurrent.futures

        names = sorted({rel for files in maps for rel in files if _plain(rel)})
        with concurrent.futures.ThreadPoolExecutor(_URL_THREADS) as pool:
            hashes = dict(zip(names, ordered_window(
                pool, lambda i: self._sha256(names[i], self.previous.joinpath(*names[i].split("/")) if keep else None),
                len(names), 2 * _URL_THREADS), strict=True))
        return [all(hashes.get(rel) == sha for rel, sha in files.items()) for files in maps]

    def records(self, fmt: Format) -> dict[str, Record]:
        for rel in fmt.aggregates:
            copy = self.previous.joinpath(*rel.split("/"))
            if not copy.is_file():
                self._sha256(rel, copy)
        try:
            return fmt.read_records(self.previous)
        except GbufError as err:
            named = self.named(err)
            if named is err:
                raise
            raise named from err

    @contextlib.contextmanager
    def staged(self, names: list[str], *, overwrite: bool, skipped: set[str]) -> Iterator[Path]:
        """Yield the local staging folder; when the block ends well, upload every file not skipped,
        export.json last. A block that fails uploads nothing."""
        url = self.remote.url
        if not overwrite:
            existing = self._existing()
            clash = [n for n in names if n in existing]
            if clash:
                raise OutputExistsError(f"{url}: {len(clash)} output file(s) exist already (e.g. {clash[0]}); "
                                        "pass --overwrite to replace them")
        try:
            yield self.remote.staging
            self.remote.remove_stale()
            self._publish([n for n in names if n != MANIFEST and n not in skipped])
            # What marks the export complete, so only once every file it lists is in place.
            self.remote.publish(MANIFEST)
        except GbufError as err:
            named = self.named(err)
            if named is err:
                raise
            raise named from err
        except OSError as err:
            raise OutputError(f"{url}: cannot stage the export on local disk: {err.strerror or err}; an export to "
                              f"a URL is staged whole in {tempfile.gettempdir()} before it is uploaded: free space "
                              "there or set TMPDIR") from err

    def _publish(self, names: list[str]) -> None:
        import concurrent.futures

        pool = concurrent.futures.ThreadPoolExecutor(_URL_THREADS)
        done = 0
        try:
            # A few uploads queued at a time: an export of 100 000 frames has ~10^6 files.
            for _ in ordered_window(pool, lambda i: self.remote.publish(names[i]), len(names), 2 * _URL_THREADS):
                done += 1
        except OutputError as err:
            raise OutputError(f"{err} ({done} of {len(names)} file(s) were uploaded before it; export.json was not: "
                              "the URL keeps the previous export's, some of whose files may now be replaced; "
                              "--resume redoes the frames whose files do not match it)") from err
        finally:
            # After a failed upload the others not started are not worth starting.
            pool.shutdown(cancel_futures=True)

    def _existing(self) -> set[str]:
        """Every file name under the URL (all depths: voc/SegmentationClass/… is two deep), in one listing."""
        return set(self.remote.all_files())

    def named(self, err: GbufError) -> GbufError:
        """``err`` naming the URL instead of the local staging folder or copies; a writer's failure
        in the staging folder is said to be the local disk's, not the store's."""
        url = self.remote.url.rstrip("/")
        text = str(err)
        if isinstance(err, OutputError) and str(self.remote.staging) in text and "cannot upload" not in text:
            return OutputError(f"{url}: cannot stage the export on local disk ({text}); an export to a URL is "
                               f"staged whole in {tempfile.gettempdir()} before it is uploaded: free space there "
                               "or set TMPDIR")
        for local in (self.remote.staging, self.previous, self.remote.staging.parent):
            text = text.replace(str(local), url)
        return reworded(err, text)

    def clean(self) -> None:
        """Nothing to undo: nothing reaches the URL before the run has finished."""

    def remove(self, rel: str) -> None:
        try:
            self.remote.remove(rel)
        except OutputError as err:
            raise OutputError(f"{err}; it is a file of the previous export, which the new export.json no longer "
                              "lists") from err

    def files(self, rels: Iterable[str]) -> list[Path]:
        return sorted(Path(rel) for rel in rels)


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
        The capture folder and the export folder; either may be an fsspec URL (``s3://b/ds``,
        ``memory://…``; ``file://`` ones are local paths). An export at a URL is staged whole on
        local disk (in ``TMPDIR``, which must hold it) and uploaded when the run ends, each file
        replacing the one at the URL whole, ``export.json`` last.
    profile, rules
        The engine profile and the rules that label the pixels.
    formats
        Format names (``"ids,coco"`` or a list): ids, voc, cityscapes, coco,
        coco-panoptic, yolo-seg.
    overwrite, resume
        An existing export is refused unless one is given. ``overwrite``
        rewrites every frame; ``resume`` keeps frames whose sources and files are
        unchanged since the last export (checked by sha256; at a URL each kept file is
        streamed back from the store and hashed, so a resume reads the kept files once) and
        redoes the rest; files that cover every frame are always rebuilt.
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
        ``out``, which must be on a file system the workers share; the files are the same. An
        ``out`` URL is refused with a scheduler (OutputError): its staging folder is on this machine.

    fail_fast
        Stop at the first frame that cannot be read (its CaptureError), leaving ``out`` as it
        was. Without it such a frame is logged, listed in the result's ``failed`` and in
        ``export.json``, and left out of the export (a ``resume`` tries it again).

    Every file is written to a staging folder inside ``out`` (at a URL: a local one) and moved
    (uploaded) into place only when the run ends, so an export that fails (a bad rules file, a
    full disk, ``fail_fast``) leaves ``out`` as it was; ``export.json``, which marks a complete
    export, comes last, and files the previous export listed and this one does not are removed
    after it. The same inputs give byte-identical files, in a folder or at a URL.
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
    # An output URL (file:// ones are folders) is staged locally; remote_output refuses it with a scheduler.
    with remote_output(out, scheduler=scheduler) as (folder, remote):
        dest: _Folder | _Url = _Folder(folder) if remote is None else _Url(remote)
        old = _old_manifest(dest, overwrite=overwrite)
        if old is not None and not (overwrite or resume):
            raise OutputExistsError(f"{dest.shown}: holds an export already ({MANIFEST}); pass --overwrite to "
                                    "replace it or --resume to keep its finished frames")
        if resume and old is not None and old.get("settings") != settings:
            changed = sorted(k for k in settings if old.get("settings", {}).get(k) != settings[k])
            raise OutputExistsError(f"{dest.shown}: the existing export was made with other settings "
                                    f"({', '.join(changed)}); --resume keeps frames only of the same export; pass "
                                    "--overwrite to redo it")

        if cap.remote is None:
            sources = {f.frame_id: _frame_sources(cap.path, profile, f) for f in cap.frames}
        else:
            # Hashing every frame's inputs here would download the capture once more: the store's
            # listing gives each file's size and version in one request.
            listed = cap.remote.listing_facts()
            sources = {f.frame_id: _remote_sources(cap, f, listed) for f in cap.frames}
        kept, records = _keepable(dest, old, fmts, sources) if resume and old is not None else ({}, {})
        redo = [f for f in cap.frames if f.frame_id not in kept]
        written = [f"images/{f.frame_id}.png" for f in redo]
        written += [n for f in redo for fmt in fmts for n in fmt.frame_files(f.frame_id)]
        aggregates = [CLASSES, *(a for fmt in fmts for a in fmt.aggregates)]
        index = {f.frame_id: i for i, f in enumerate(cap.frames, start=1)}
        entries: dict[str, dict[str, Any]] = dict(kept)
        failed: list[tuple[str, str]] = []
        skipped: set[str] = set()

        try:
            with dest.staged([*written, *aggregates, MANIFEST], overwrite=overwrite or resume,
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
                except GbufError as err:
                    # staged_output turns any OSError raised inside it into "cannot write outputs";
                    # a capture error (an OSError) keeps its own message by leaving as _Failed.
                    raise _Failed(err) from err
        except _Failed as failure:
            dest.clean()
            named = dest.named(failure.error)
            if named is failure.error:
                raise failure.error from failure.error.__cause__
            raise named from failure.error
        except BaseException:
            dest.clean()
            raise
        _remove_stale(dest, old, manifest)
        files = dest.files({rel for f in frames for rel in f["files"]} | set(aggregates) | {MANIFEST})
    return ExportResult(dest.target, files, tuple(f.frame_id for f in redo if f.frame_id in entries),
                        tuple(f for f in kept), manifest["totals"]["instances"], manifest["instances"]["source"],
                        tuple(failed))


class _Failed(Exception):
    """Carries a GbufError out of staged_output unchanged."""

    def __init__(self, error: GbufError) -> None:
        super().__init__(str(error))
        self.error = error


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


def _keepable(dest: _Folder | _Url, old: dict[str, Any], fmts: list[Format],
              sources: Mapping[str, dict[str, str]]) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Record]]]:
    """Frames of an existing export that are unchanged, and their aggregate records read back."""
    if not dest.intact([old.get("aggregates", {})], keep=True)[0]:
        log.info("resume: the aggregate files changed since the last export; redoing every frame")
        return {}, {}
    candidates = [e for e in old.get("frames", []) if e.get("id") in sources and e.get("sources") == sources[e["id"]]]
    intact = dest.intact([e.get("files", {}) for e in candidates])
    kept = {e["id"]: e for e, ok in zip(candidates, intact, strict=True) if ok}
    records: dict[str, dict[str, Record]] = {}
    for fmt in fmts:
        if fmt.records:
            found = dest.records(fmt)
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


def _remove_stale(dest: _Folder | _Url, old: dict[str, Any] | None, new: dict[str, Any]) -> None:
    """Delete files the previous export listed that this one no longer has (a frame gone from the
    capture), once the new export.json is in place; only files the old export.json listed."""
    if old is None:
        return
    keep = {rel for f in new["frames"] for rel in f["files"]} | set(new["aggregates"]) | {MANIFEST}
    listed = {rel for f in old.get("frames", []) for rel in f.get("files", {})} | set(old.get("aggregates", {}))
    # Every file is tried: one left now is listed by no manifest, and no later run would remove it.
    failures = []
    for rel in sorted(listed - keep):
        if _plain(rel):
            try:
                dest.remove(rel)
            except OutputError as err:
                failures.append(str(err))
    if failures:
        raise OutputError(f"the export is complete and published, but {len(failures)} file(s) of the previous "
                          f"export could not be removed: {'; '.join(failures)}")
