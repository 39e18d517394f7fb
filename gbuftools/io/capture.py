"""Finding frames in a capture folder from a profile's file templates, and their camera values."""

from __future__ import annotations

import json
import math
import re
import stat
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from gbuftools.errors import CaptureError, NoMatchingProfileError


@dataclass(frozen=True, slots=True)
class FrameFiles:
    """The files of one frame: target name → path, and the needed targets not found."""

    frame_id: str
    files: dict[str, Path]
    missing: tuple[str, ...]
    folder: Path


def natural_key(text: str) -> tuple[tuple[int, int | str], ...]:
    """Sort key that puts frame2 before frame10."""
    return tuple((0, int(part)) if part.isdigit() else (1, part)
                 for part in re.split(r"(\d+)", text) if part)


def _template_regex(template: str, extensions: Iterable[str]) -> re.Pattern[str]:
    head, _, tail = template.partition("{frame}")
    exts = "|".join(re.escape(e) for e in extensions)
    # \Z, not $: "$" also matches before a final newline, so "f1_GBufferA.exr\n" was f1's GBufferA.
    return re.compile(rf"^{re.escape(head)}(?P<frame>[^/]+?){re.escape(tail)}\.(?:{exts})\Z",
                      re.IGNORECASE)


def _broken_link(entry: Path) -> bool:
    """A symlink that leads nowhere (dangling, or a loop): listed, so that reading it says so
    instead of the frame's target being reported missing."""
    return entry.is_symlink() and not entry.exists()


def _resolved(path: Path) -> Path:
    try:
        return path.resolve()
    except (RuntimeError, OSError):
        # A symlink loop (Python 3.11 raises RuntimeError): it leads to no file at all,
        # so nothing outside the folder can be read through it; the read names the loop.
        return path.parent.resolve() / path.name


def _listing(capture: Path) -> list[str]:
    """Relative posix paths of files up to one folder deep (the two supported layouts)."""
    try:
        top = list(capture.iterdir())
    except OSError as err:
        raise CaptureError(f"{capture}: cannot list capture folder: {err.strerror or err}") from err
    out = []
    for entry in top:
        if entry.name.startswith("."):
            continue
        if entry.is_file() or _broken_link(entry):
            out.append(entry.name)
        elif entry.is_dir():
            try:
                out.extend(f"{entry.name}/{sub.name}" for sub in entry.iterdir()
                           if (sub.is_file() or _broken_link(sub)) and not sub.name.startswith("."))
            except OSError:
                continue
    return out


def refuse_outside(path: Path, root: Path, frame_id: str) -> None:
    """Refuse a frame's file whose symlink leads outside the capture folder ``root`` (resolved):
    a link may point anywhere, and only files inside the capture folder are read."""
    real = _resolved(path)
    if not real.is_relative_to(root):
        raise CaptureError(f"{path}: frame {frame_id}: a symlink to {real}, outside the capture folder "
                           f"{root}; gbuftools reads only files inside it (copy the file in instead)")


_UNSAFE_IN_ID = re.compile(r"[/\\\x00-\x1f\x7f]")


def check_frame_id(frame_id: str, path: Path | str) -> None:
    """Refuse a frame id that is not one plain file-name part.

    Outputs are named after the frame (``<out>/<frame>.exr``, ``images/<frame>.png``)
    and its final image and label image are looked up by it, so an id holding a path
    separator (``/``, or Windows' ``\\``), a NUL or other control character, or one that
    is empty, ``.``, ``..`` or hidden (a leading dot) could name a file outside the
    capture or the output folder, or one that a listing skips.
    """
    if not frame_id or frame_id.startswith("."):
        why = "is empty" if not frame_id else "starts with a dot (it would name '.', '..' or a hidden file)"
    elif (bad := _UNSAFE_IN_ID.search(frame_id)) is not None:
        why = f"holds the character {bad.group()!r}, a path separator or control character"
    else:
        return
    raise CaptureError(f"{path}: frame {frame_id!r}: the frame id {why}; output files are named after "
                       "the frame, so gbuftools refuses it (rename the file or folder)")


def find_frames(capture: Path, targets: dict[str, tuple[str, ...]], extensions: tuple[str, ...],
                *, needed: Iterable[str], profile_id: str = "", listing: Iterable[str] | None = None,
                where: str | None = None) -> list[FrameFiles]:
    """Find every frame of a capture.

    ``targets`` maps target name → file templates (``"{frame}_GBufferA"``,
    ``"{frame}/GBufferA"``); ``needed`` are the targets this run must read. A
    frame exists when any needed target's file is present; the needed targets
    it lacks are listed in ``missing``. Frames come in natural order.

    With ``listing`` (relative posix names, as ``io.remote.list_capture`` lists a URL) the
    folder is not read: paths are ``capture / name`` (``Path()`` gives paths relative to the
    capture), no symlink is followed (an object store has none), and messages name ``where``
    (the capture's URL) instead of ``capture``.
    """
    capture = Path(capture)
    shown = where or str(capture)
    if listing is None:
        if not capture.is_dir():
            raise CaptureError(f"{capture}: capture folder not found" if not capture.exists()
                               else f"{capture}: not a folder")
        listing = _listing(capture)
    else:
        listing = list(listing)
    needed = list(needed)
    regexes = {t: [_template_regex(tpl, extensions) for tpl in targets[t]] for t in targets}
    hits: dict[str, dict[str, Path]] = {}
    for rel in sorted(listing):
        for target, patterns in regexes.items():
            for rx in patterns:
                m = rx.match(rel)
                if m:
                    # The first template that matches wins, so a folder-per-frame file
                    # never also counts as a flat name.
                    hits.setdefault(m["frame"], {}).setdefault(target, capture / rel)
                    break
    root = capture.resolve() if where is None else None
    frames = []
    for frame_id, files in hits.items():
        if not any(t in files for t in needed):
            continue
        first_file = next(iter(files.values()))
        check_frame_id(frame_id, first_file if where is None else f"{where.rstrip('/')}/{first_file.as_posix()}")
        if root is not None:
            for path in files.values():
                refuse_outside(path, root, frame_id)
        first = files[next(t for t in needed if t in files)]
        folder = first.parent
        frames.append(FrameFiles(frame_id, files, tuple(t for t in needed if t not in files), folder))
    if not frames:
        tried = "; ".join(f"{t}: {', '.join(targets[t])}" for t in needed)
        sample = ", ".join(sorted(listing)[:8]) or "no files"
        raise NoMatchingProfileError(
            f"{shown}: no frames found for profile {profile_id or '?'}: tried {tried} "
            f"(extensions {', '.join(extensions)}); the folder holds {sample}"
            + (" …" if len(listing) > 8 else ""))
    frames.sort(key=lambda f: natural_key(f.frame_id))
    return frames


def _read_camera_json(path: Path) -> dict[str, object]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CaptureError(f"{path}: cannot read camera parameters: {err}") from err
    if not isinstance(data, dict):
        raise CaptureError(f"{path}: camera parameters must be a JSON object, found {type(data).__name__}")
    out: dict[str, object] = {}
    for key, value in data.items():
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise CaptureError(f"{path}: camera parameter {key!r} must be finite, found {value}")
            out[key] = float(value)
        else:
            # Labels and nested pose data may sit beside the numbers; they only
            # matter if a profile asks for them, and then they must be numbers.
            out[key] = value
    return out


# Parsed camera files by path, with the (inode, size, mtime) they were read at: every frame of a
# run looks up the capture's camera.json, and one stat costs less than a read and a parse.
_CAMERA_FILES: dict[str, tuple[tuple[int, int, int], dict[str, object]]] = {}
# A file changed again within its file system's timestamp granularity of the read keeps its
# mtime (and maybe its size): such a fresh file is read every time until it is older than this.
_SETTLED_NS = 2_000_000_000


def _camera_file(path: Path) -> dict[str, object] | None:
    """The parameters in a camera file, or None when there is no such file; the dict is the one
    kept, which callers only read."""
    try:
        st = path.stat()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as err:
        raise CaptureError(f"{path}: cannot read camera parameters: {err}") from err
    if not stat.S_ISREG(st.st_mode):
        return None
    stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
    key = str(path)
    hit = _CAMERA_FILES.get(key)
    if hit is not None and hit[0] == stamp:
        return hit[1]
    found = _read_camera_json(path)
    if time.time_ns() - st.st_mtime_ns > _SETTLED_NS:
        if len(_CAMERA_FILES) >= 256:
            _CAMERA_FILES.clear()
        _CAMERA_FILES[key] = (stamp, found)
    return found


def camera_for(capture: Path, frame: FrameFiles, overrides: dict[str, float] | None = None,
               *, required: Iterable[str] = ()) -> tuple[dict[str, float], list[str]]:
    """Camera parameters for a frame and the files they came from.

    Precedence, lowest first: ``<capture>/camera.json``, then the frame's own
    ``camera.json`` (folder layout) or ``<frame>_camera.json`` (flat layout),
    then ``overrides`` (``--camera near=10``). Only numeric values are returned.
    """
    capture = Path(capture)
    values: dict[str, object] = {}
    origin: dict[str, str] = {}
    used = []
    candidates = [capture / "camera.json"]
    if frame.folder != capture:
        candidates.append(frame.folder / "camera.json")
    candidates.append(capture / f"{frame.frame_id}_camera.json")
    for path in candidates:
        found = _camera_file(path)
        if found is not None:
            values.update(found)
            origin.update(dict.fromkeys(found, str(path)))
            used.append(str(path))
    values.update(overrides or {})
    origin.update(dict.fromkeys(overrides or {}, "--camera"))
    required = list(required)
    missing = [k for k in required if k not in values]
    if missing:
        raise CaptureError(
            f"{capture}: frame {frame.frame_id}: camera parameter(s) {', '.join(missing)} not given; "
            f"put them in {candidates[0]} (all frames) or {candidates[1]} (this frame), "
            f"e.g. {{\"near\": 10.0}}, or pass --camera {missing[0]}=VALUE")
    for key in required:
        if not isinstance(values[key], float):
            raise CaptureError(f"{origin[key]}: camera parameter {key!r} must be a number, found "
                               f"{type(values[key]).__name__} {values[key]!r}")
    return {k: v for k, v in values.items() if isinstance(v, float)}, used
