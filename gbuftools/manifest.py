"""Run manifests: a per-frame journal committed as frames finish, compacted into a manifest that ``--resume`` reads."""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import secrets
import shutil
import signal
import socket
import threading
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from gbuftools._hash import HASH, file_hash
from gbuftools._version import __version__
from gbuftools.errors import OutputError, OutputExistsError
from gbuftools.io import write_bytes_atomic

if TYPE_CHECKING:
    from gbuftools.profiles import Profile
    from gbuftools.rules import RuleSet

log = logging.getLogger("gbuftools")

FORMAT = "gbuftools-manifest"
FORMAT_VERSION = 1
MANIFEST = "gbuf-manifest.json"
JOURNAL = ".gbuf-journal.jsonl"
STAGING_PREFIX = ".gbuf-staging-"

# Fields that differ between two runs over the same inputs: how long each stage took.
TIMING_FIELDS = ("seconds", "seconds_per_frame", "timing")

Record = dict[str, Any]


def without_timing(doc: Any) -> Any:
    """A manifest (or any part of one) without its timing fields, which alone differ between two
    runs over the same inputs with the same settings."""
    if isinstance(doc, dict):
        return {k: without_timing(v) for k, v in doc.items() if k not in TIMING_FIELDS}
    if isinstance(doc, list):
        return [without_timing(v) for v in doc]
    return doc


def journal_for(manifest: Path) -> Path:
    """The journal beside a manifest: ``.gbuf-journal.jsonl`` for ``gbuf-manifest.json``,
    ``.r.gbuf-journal.jsonl`` for ``r.gbuf-manifest.json``."""
    name = manifest.name
    stem = name[: -len(MANIFEST)] if name.endswith(MANIFEST) else f"{name}."
    return manifest.with_name(f".{stem}{JOURNAL[1:]}")


def _key(path: Path, root: Path) -> str:
    path, root = Path(path), Path(root)
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else str(path)


def input_facts(root: Path, paths: Iterable[Path]) -> dict[str, dict[str, Any]]:
    """Size, mtime_ns and content hash (xxh3-128) of each input file, keyed by its path relative to ``root``."""
    out = {}
    for path in sorted(set(paths)):
        st = path.stat()
        out[_key(path, root)] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, HASH: file_hash(path)}
    return out


def output_facts(path: Path) -> dict[str, Any]:
    """Size and content hash of an output file."""
    return {"size": path.stat().st_size, HASH: file_hash(path)}


def inputs_unchanged(recorded: Mapping[str, Mapping[str, Any]], root: Path,
                     paths: Iterable[Path]) -> dict[str, dict[str, Any]] | None:
    """The current facts of a frame's inputs when they are the recorded ones, else None.

    A file is unchanged when its size and mtime_ns are the recorded ones, or else when its
    content hash is (a touched but identical file); a file added or gone is a change. Every
    recorded file is checked, also those known only once the frame was decoded (a Cryptomatte
    sidecar manifest), which ``paths`` cannot list beforehand.
    """
    found = {_key(p, root): p for p in set(paths)}
    if not set(found) <= set(recorded):
        return None
    current = {}
    for key in sorted(recorded):
        old = recorded[key]
        path = found.get(key) or (Path(key) if Path(key).is_absolute() else Path(root) / key)
        try:
            st = path.stat()
        except OSError:
            return None
        if st.st_size != old.get("size"):
            return None
        if st.st_mtime_ns != old.get("mtime_ns") and file_hash(path) != old.get(HASH):
            return None
        current[key] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, HASH: old.get(HASH)}
    return current


def outputs_intact(recorded: Mapping[str, Mapping[str, Any]], folder: Path) -> bool:
    """Every recorded output file is present with its recorded size and content hash."""
    for name, facts in recorded.items():
        path = folder / name
        try:
            if path.stat().st_size != facts.get("size"):
                return False
        except OSError:
            return False
        if file_hash(path) != facts.get(HASH):
            return False
    return True


def make_settings(command: str, *, profile: Profile, rules: RuleSet | None = None,
                  options: Mapping[str, Any] | None = None) -> Record:
    """What makes a run's outputs what they are: version, command, profile, rules, options."""
    return {
        "gbuftools": __version__,
        "command": command,
        "profile": {"id": profile.id, "digest": profile.digest, "options": dict(sorted(profile.selected.items()))},
        "rules": None if rules is None else {"id": rules.id, "digest": rules.digest},
        "options": json.loads(json.dumps(dict(options or {}), sort_keys=True)),
    }


def _describe(key: str, old: Any, new: Any) -> str:
    if key == "gbuftools":
        return f"gbuftools version {old} (now {new})"
    if key in ("profile", "rules") and isinstance(old, dict) and isinstance(new, dict):
        return f"{key} {old.get('id')} digest {str(old.get('digest'))[:12]} (now {new.get('id')} digest " \
               f"{str(new.get('digest'))[:12]})"
    if key == "options" and isinstance(old, dict) and isinstance(new, dict):
        keys = sorted(k for k in {*old, *new} if old.get(k) != new.get(k))
        return "options " + ", ".join(f"{k}={old.get(k)!r} (now {new.get(k)!r})" for k in keys)
    return f"{key} {old!r} (now {new!r})"


def check_settings(where: Path, old: Mapping[str, Any], new: Mapping[str, Any]) -> None:
    """Refuse to resume a run made with other settings, naming each difference."""
    diffs = [_describe(k, old.get(k), new.get(k)) for k in new if old.get(k) != new.get(k)]
    diffs += [f"{k} {old[k]!r}" for k in old if k not in new]
    if diffs:
        raise OutputExistsError(f"{where}: cannot resume: the earlier run was made with other settings: "
                                f"{'; '.join(diffs)}; pass --overwrite to redo every frame")


@dataclass(slots=True)
class RunState:
    """What a manifest and its journal say was done: the settings and the last record of each frame."""

    settings: Record
    frames: dict[str, Record] = field(default_factory=dict)
    complete: bool = False
    files: dict[str, Record] = field(default_factory=dict)


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise OutputError(f"{path}: cannot read the {what}: {err}; pass --overwrite to redo the run") from err


def read_journal(path: Path) -> tuple[Record | None, list[Record]]:
    """The header and records of a journal. A torn last line (a run killed while writing it)
    is ignored; reading stops at any line that does not parse, so the frames after it are redone."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None, []
    except OSError as err:
        raise OutputError(f"{path}: cannot read the run's journal: {err.strerror or err}") from err
    lines = data.split(b"\n")
    header: Record | None = None
    records = []
    for i, line in enumerate(lines[:-1]):  # the part after the last newline is torn or empty
        try:
            doc = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError):
            log.warning("%s: line %d does not parse; the frames recorded after it will be redone", path, i + 1)
            break
        if i == 0:
            header = doc if isinstance(doc, dict) and doc.get("format") == f"{FORMAT}-journal" else None
            if header is None:
                break
        elif isinstance(doc, dict) and isinstance(doc.get("frame"), str):
            records.append(doc)
    return header, records


def load_state(manifest: Path, journal: Path) -> RunState | None:
    """The state of an earlier run in a folder (its manifest, updated by its journal), or None."""
    state = None
    if manifest.exists():
        doc = _read_json(manifest, "run's manifest")
        if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("settings"), dict):
            raise OutputError(f"{manifest}: not a gbuftools run manifest; pass --overwrite to replace it")
        state = RunState(doc["settings"], {r["frame"]: r for r in doc.get("frames", []) if isinstance(r, dict)},
                         bool(doc.get("complete")), dict(doc.get("files", {})))
    header, records = read_journal(journal)
    if header is not None:
        if state is None:
            state = RunState(header["settings"])
        if header.get("settings") == state.settings:
            state.complete = state.complete and not records
            for record in records:
                state.frames[record["frame"]] = record
    return state


def write_manifest(path: Path, state: RunState, order: Iterable[str], *, capture: str,
                   summary: Mapping[str, Any] | None = None) -> None:
    """Write the manifest atomically: the settings and every frame's record in frame order."""
    frames = [state.frames[f] for f in order if f in state.frames]
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION,
           "writer": {"name": "gbuftools", "version": __version__},
           "complete": state.complete, "capture": capture, "settings": state.settings,
           "summary": {"frames": len(frames), "done": sum(f.get("status") == "done" for f in frames),
                       "failed": sum(f.get("status") == "failed" for f in frames), **(summary or {})},
           "files": state.files, "frames": frames}
    text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
    try:
        write_bytes_atomic(path, text.encode())
    except OSError as err:
        raise OutputError(f"{path}: cannot write the run's manifest: {err.strerror or err}") from err


class Journal:
    """An append-only JSON-lines file: one header, then one record per frame as it is committed.

    Each record is a single ``write`` of a whole line on an O_APPEND descriptor, so a killed
    process leaves at most a torn last line, which readers ignore. Records are not fsynced:
    a killed process loses nothing the kernel holds; a power cut may lose the last frames,
    which a resumed run then redoes.
    """

    def __init__(self, path: Path, run_settings: Record) -> None:
        self.path = path
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        try:
            self._fd: int | None = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError as err:
            raise OutputError(f"{path}: cannot create the run's journal: {err.strerror or err}") from err
        self.append({"format": f"{FORMAT}-journal", "format_version": FORMAT_VERSION, "settings": run_settings})

    def append(self, record: Record) -> None:
        if self._fd is None:
            raise OutputError(f"{self.path}: the journal is closed")
        line = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode()
        try:
            written = os.write(self._fd, line)
            if written != len(line):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        except OSError as err:
            raise OutputError(f"{self.path}: cannot record frame {record.get('frame', '(header)')} in the "
                              f"run's journal: {err.strerror or err}") from err

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def remove(self) -> None:
        self.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


def staging_name() -> str:
    """A run's staging folder name: the prefix, this host and process, and a random part, so
    that another run cleaning the same output folder can tell a live run's staging from one a
    killed run left."""
    return f"{STAGING_PREFIX}{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(4)}"


def _live_staging(name: str) -> bool:
    """Whether a staging folder belongs to a run still going on this host (another host's is
    taken as live: its process cannot be asked about)."""
    parts = name[len(STAGING_PREFIX):].rsplit("-", 2)
    if len(parts) != 3 or not parts[1].isdigit():
        return False  # an older gbuftools' name, with no owner in it
    host, pid = parts[0], int(parts[1])
    if host != socket.gethostname():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(folder: Path, names: Iterable[str] = ()) -> None:
    """Delete what a killed run may leave in ``folder``: staging folders of runs that are no
    longer running, and the temporary files of atomic writes to ``names``."""
    try:
        entries = list(folder.iterdir())
    except FileNotFoundError:
        return
    temp_of = {(f".{Path(n).stem}.", f"{Path(n).suffix}") for n in names}
    for entry in entries:
        if entry.name.startswith(STAGING_PREFIX) and entry.is_dir() and not entry.is_symlink():
            if _live_staging(entry.name):
                continue
            log.info("removing %s, left by an interrupted run", entry)
            shutil.rmtree(entry, ignore_errors=True)
        elif any(entry.name.startswith(p) and entry.name.endswith(f".tmp{s}") for p, s in temp_of):
            log.info("removing %s, left by an interrupted run", entry)
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived during a run; ``exit_code`` is 128 + the signal number (130, 143)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        self.exit_code = 128 + signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")


# The interruptible block of this process: whether a signal has ended it, and one that
# arrived while it was deferred.
_SIGNALS: dict[str, Any] = {"active": False, "fired": False, "defer": 0, "pending": None}


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Turn SIGINT and SIGTERM into ``Interrupted`` inside the block, so a run unwinds (staging
    removed, journal closed) instead of dying; later signals of the same run are ignored while
    it cleans up. Outside the main thread, where Python cannot set handlers, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        if _SIGNALS["fired"]:
            return
        if _SIGNALS["defer"]:
            _SIGNALS["pending"] = signum
            return
        _SIGNALS["fired"] = True
        raise Interrupted(signum)

    _SIGNALS.update(active=True, fired=False, defer=0, pending=None)
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _SIGNALS.update(active=False)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold a SIGINT or SIGTERM that arrives inside the block until it ends (then raise
    ``Interrupted``): for steps that must not be cut, such as starting worker processes, whose
    bootstrap prints a traceback when its parent stops writing to it half-way."""
    _SIGNALS["defer"] += 1
    try:
        yield
    finally:
        _SIGNALS["defer"] -= 1
        pending = _SIGNALS["pending"]
        if _SIGNALS["active"] and not _SIGNALS["defer"] and pending is not None and not _SIGNALS["fired"]:
            _SIGNALS.update(fired=True, pending=None)
            raise Interrupted(pending)


__all__ = [
    "JOURNAL",
    "MANIFEST",
    "STAGING_PREFIX",
    "TIMING_FIELDS",
    "Interrupted",
    "Journal",
    "RunState",
    "check_settings",
    "input_facts",
    "inputs_unchanged",
    "interruptible",
    "journal_for",
    "load_state",
    "make_settings",
    "output_facts",
    "read_journal",
    "remove_stale",
    "signals_deferred",
    "staging_name",
    "without_timing",
    "write_manifest",
]
