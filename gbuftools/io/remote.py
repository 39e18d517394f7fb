"""Captures and outputs behind fsspec URLs (s3://, gs://, memory://, file://): listing, per-frame fetch, publish.

fsspec is optional (``pip install 'gbuftools[remote]'``) and imported only inside the functions
that use it, so ``import gbuftools`` never loads it.

Reading: :func:`list_capture` lists a capture as ``io/capture.py``'s ``_listing`` lists a
folder, and :meth:`RemoteCapture.fetch` downloads the files of one frame into a private
temporary folder for the length of a ``with`` block, so a worker needs one frame of local disk
whatever the capture's length.

Writing: :class:`RemoteOutput` gives the writers a local staging folder, as for a local run,
and :meth:`RemoteOutput.publish` uploads each finished file so that a reader of the destination
sees the old file or the whole new one, never part of one:

- object stores (``s3``, ``s3a``, ``gs``, ``gcs``, ``az``, ``abfs``, ``abfss``): one upload to
  the final key. S3 adds an object only once its PUT (or multipart upload) completes, GCS
  finalises an upload (simple or resumable) in one step, and an Azure block blob changes only
  when its block list is committed; a failed upload leaves the old object. A rename there is a
  copy and a delete, twice the traffic for no gain.
- every other file system (local ``file``, ``memory``, ``sftp``, ``hdfs``, …): an upload to a
  temporary name in the destination folder (``.<stem>.<hex>.gbuf-upload<suffix>``), then a
  rename onto the final name (``os.replace`` for local paths, atomic on POSIX and Windows;
  ``fs.mv`` elsewhere, whose atomicity is that of the server's rename). A failed upload or
  rename removes the temporary file; :meth:`RemoteOutput.remove_stale` removes those a killed
  run left.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import posixpath
import re
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePosixPath
from typing import Any

from gbuftools._hash import HASH, hasher
from gbuftools.errors import CaptureError, GbufError, OutputError, OutputExistsError, reworded
from gbuftools.io.capture import FrameFiles

# A scheme of two or more letters (a Windows drive letter is one), optionally chained
# (``simplecache::s3://``), then ``://``.
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]+(?:::[A-Za-z][A-Za-z0-9+.\-]+)*://")

# Object stores where one upload replaces an object whole (see the module docstring).
ATOMIC_PUT_PROTOCOLS = frozenset({"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss"})

# pip names of fsspec back ends whose import name differs, or that are worth naming.
_BACKEND_PACKAGES = {"s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs", "az": "adlfs", "abfs": "adlfs",
                     "abfss": "adlfs", "hf": "huggingface_hub", "sftp": "paramiko", "ssh": "paramiko",
                     "http": "aiohttp", "https": "aiohttp"}

_UPLOAD_MARK = ".gbuf-upload"
_STALE_UPLOAD = re.compile(rf"^\..+\.[0-9a-f]{{8}}{re.escape(_UPLOAD_MARK)}(?:\.[^./]*)?\Z")
_CHUNK = 1 << 20
_FETCH_THREADS = 8


def is_url(x: str | os.PathLike[str]) -> bool:
    """True for ``scheme://…`` (``s3://b/cap``, ``file:///data``, ``simplecache::s3://…``); a Windows
    drive (``C:\\cap``, ``C:/cap``) or any plain path is not a URL. A ``Path`` never is one: it
    has already folded ``//`` into ``/``."""
    if not isinstance(x, str):
        return False
    return _URL.match(x) is not None


def _protocols(fs: Any) -> set[str]:
    proto = fs.protocol
    return {proto} if isinstance(proto, str) else set(proto)


def _is_local(fs: Any) -> bool:
    from fsspec.implementations.local import LocalFileSystem

    return isinstance(fs, LocalFileSystem)


def _scheme(url: str) -> str:
    # The last link of a chain is the store that holds the data.
    return url.split("://", 1)[0].split("::")[-1].lower()


def _reason(err: BaseException) -> str:
    text = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
    # Back ends raise their own types (botocore's NoCredentialsError, gcsfs's HttpError,
    # aiohttp's ClientError); the type name tells the user which layer failed.
    return text if isinstance(err, OSError) else f"{type(err).__name__}: {text}"


def open_fs(url: str, *, storage_options: Mapping[str, Any] | None = None,
            error: type[GbufError] = CaptureError) -> tuple[Any, str]:
    """The fsspec file system of ``url`` and the path inside it (no trailing slash).

    ``storage_options`` go to the file system (credentials, endpoint, …); without them each back
    end reads its usual configuration (``AWS_*`` variables, ``~/.aws``, gcloud's credentials).
    ``error`` is the GbufError raised, naming the URL, when fsspec or the protocol's back end is
    not installed or the protocol is unknown: CaptureError for inputs, OutputError for outputs.
    """
    scheme = _scheme(url)
    try:
        import fsspec.core
    except ImportError as err:
        extra = _BACKEND_PACKAGES.get(scheme, "")
        raise error(f"{url}: reading and writing URLs needs fsspec, which is not installed: "
                    f"pip install 'gbuftools[remote]'{' ' + extra if extra else ''}") from err
    try:
        fs, root = fsspec.core.url_to_fs(url, **dict(storage_options or {}))
    except ImportError as err:
        raise error(f"{url}: the {scheme}:// protocol needs the {_backend_package(scheme)} package, which is not "
                    f"installed: pip install 'gbuftools[remote]' {_backend_package(scheme)} ({err})") from err
    except ValueError as err:
        if "Protocol not known" not in str(err):
            raise error(f"{url}: not a URL fsspec can open: {err}") from err
        raise error(f"{url}: unknown protocol {scheme!r}; expected one fsspec knows, such as file, memory, s3, gs, "
                    "az, http (python -c 'import fsspec; print(fsspec.available_protocols())' lists them)") from err
    except (OSError, TypeError) as err:
        raise error(f"{url}: cannot open: {_reason(err)}") from err
    root = str(root)
    return fs, (root.rstrip("/") or root)


def _backend_package(scheme: str) -> str:
    if scheme in _BACKEND_PACKAGES:
        return _BACKEND_PACKAGES[scheme]
    from fsspec.registry import known_implementations

    cls = known_implementations.get(scheme, {}).get("class", "")
    return cls.split(".", 1)[0] or scheme


def local_path(url: str) -> Path | None:
    """The local folder a ``file://`` (or ``local://``) URL names, else None: such a capture or
    output is best handled by the local code, which also checks symlinks."""
    if _scheme(url) not in {"file", "local"} or "::" in url.split("://", 1)[0]:
        return None
    fs, root = open_fs(url)
    return Path(root) if _is_local(fs) else None


def _join(root: str, rel: str) -> str:
    return posixpath.join(root, rel) if root else rel


def is_relative_name(rel: str) -> bool:
    """Whether ``rel`` is a relative posix name inside a folder: not absolute, no ``..``, ``.``,
    empty part or backslash."""
    parts = PurePosixPath(rel).parts
    return bool(rel) and not rel.startswith("/") and "\\" not in rel and "/".join(parts) == rel \
        and not any(p in ("", ".", "..") for p in parts)


def _check_rel(url: str, rel: str, error: type[GbufError]) -> str:
    """A relative posix name inside the URL's folder (:func:`is_relative_name`), else ``error``."""
    if not is_relative_name(rel):
        raise error(f"{url}: {rel!r} is not a relative file name inside it (expected 'name' or 'folder/name')")
    return rel


def split_url(url: str) -> tuple[str, str]:
    """The folder URL and the name of a file's URL."""
    head, _, name = url.rstrip("/").rpartition("/")
    # memory://report.json: the folder is the file system's root.
    return (f"{head}/" if head.endswith(":/") else head), name


def _where(url: str, rel: str) -> str:
    return f"{url.rstrip('/')}/{rel}"


def _entries(fs: Any, path: str) -> list[tuple[str, str, Mapping[str, Any]]]:
    """(name, kind, info) of a folder's entries, kind ``file`` or ``directory`` (anything else: ``other``)."""
    out = []
    for info in fs.ls(path, detail=True):
        full = str(info["name"]).rstrip("/")
        name = posixpath.basename(full)
        # Some stores list a folder's own marker object among its entries.
        if not name or full == path.rstrip("/"):
            continue
        kind = info.get("type")
        out.append((name, kind if kind in ("file", "directory") else "other", info))
    return out


def _facts(info: Mapping[str, Any]) -> dict[str, Any]:
    return {"size": int(info.get("size") or 0), "version": _version(info)}


def list_capture_facts(url: str, *, storage_options: Mapping[str, Any] | None = None,
                       what: str = "capture folder") -> dict[str, dict[str, Any]]:
    """The files :func:`list_capture` lists, each with its size and version token (as
    :meth:`RemoteCapture.stat`), from the same listing: an object store's listing carries its
    ETag or modification time, so a manifest can record and a resume can check every input
    without a request per file. For a local folder the version is its mtime_ns. ``what`` names
    the folder in messages."""
    fs, root = open_fs(url, storage_options=storage_options)
    if _is_local(fs):
        from gbuftools.io.capture import _listing

        folder = Path(root)
        if not folder.is_dir():
            raise CaptureError(f"{url}: {what} not found" if not folder.exists() else f"{url}: not a folder")
        out = {}
        for rel in sorted(_listing(folder)):
            try:
                st = (folder / rel).stat()
                out[rel] = {"size": st.st_size, "version": f"mtime_ns:{st.st_mtime_ns}"}
            except OSError:
                # A broken link is listed, as locally, so that reading it says what is wrong.
                out[rel] = {"size": 0, "version": None}
        return out
    # A listing cached by an earlier call in this process may predate files added since.
    fs.invalidate_cache(root)
    try:
        if not fs.isdir(root):
            raise CaptureError(f"{url}: {what} not found" if not fs.exists(root) else f"{url}: not a folder")
        top = _entries(fs, root)
    except GbufError:
        raise
    except Exception as err:
        raise CaptureError(f"{url}: cannot list {what}: {_reason(err)}") from err
    found = {name: _facts(info) for name, kind, info in top if kind == "file" and not name.startswith(".")}
    folders = [name for name, kind, _ in top if kind == "directory" and not name.startswith(".")]

    def sub(name: str) -> dict[str, dict[str, Any]]:
        try:
            return {f"{name}/{n}": _facts(info) for n, kind, info in _entries(fs, _join(root, name))
                    if kind == "file" and not n.startswith(".")}
        except (FileNotFoundError, PermissionError):
            return {}
        except Exception as err:
            raise CaptureError(f"{_where(url, name)}: cannot list frame folder: {_reason(err)}") from err

    if len(folders) > 1:
        import concurrent.futures

        # One request per frame folder: a round trip each, so several at once.
        with concurrent.futures.ThreadPoolExecutor(_FETCH_THREADS) as pool:
            for facts in pool.map(sub, folders):
                found.update(facts)
    else:
        for name in folders:
            found.update(sub(name))
    return dict(sorted(found.items()))


def list_capture(url: str, *, storage_options: Mapping[str, Any] | None = None) -> list[str]:
    """Relative posix paths of the files of a capture URL up to one folder deep, sorted; names that
    start with ``.`` are skipped, as ``io/capture.py`` lists a local folder.

    A subfolder that vanished or may not be listed is skipped as locally; any other failure
    (network, credentials) is a CaptureError naming the URL, since skipping it would silently
    drop frames.
    """
    return list(list_capture_facts(url, storage_options=storage_options))


@dataclass(frozen=True, slots=True)
class Fetched:
    """Local copies of some files of a capture: ``root`` mirrors the capture's layout, ``paths``
    maps each fetched relative name to its copy."""

    url: str
    root: Path
    paths: dict[str, Path]
    # Downloads one more file of the capture into ``root`` (see :meth:`more`).
    get: Callable[[str], Path] | None = None

    def __getitem__(self, rel: str) -> Path:
        return self.paths[rel]

    def more(self, rel: str) -> Path:
        """Fetch another file of the capture (``rel`` as listed) into ``root``, once: a file that
        a fetched one names, as a Cryptomatte header names its sidecar manifest."""
        if rel not in self.paths:
            if self.get is None:
                raise CaptureError(f"{_where(self.url, rel)}: cannot be fetched outside its frame's block")
            self.paths[rel] = self.get(rel)
        return self.paths[rel]

    def frame(self, frame: FrameFiles) -> FrameFiles:
        """A frame whose paths are relative to the capture (as listed from its URL), with every
        path put under ``root``: what the local readers take."""
        return replace(frame, files={t: self.root / p for t, p in frame.files.items()}, folder=self.root / frame.folder)

    def message(self, text: str) -> str:
        """``text`` with the local copies' folder replaced by the capture's URL."""
        return text.replace(str(self.root), self.url.rstrip("/"))


def _renamed(err: GbufError, fetched: Fetched) -> GbufError:
    return reworded(err, fetched.message(str(err)))


@dataclass(frozen=True, slots=True)
class RemoteCapture:
    """A capture folder behind an fsspec URL, read one frame at a time through local copies.

    It holds only the URL, the storage options and where to put copies, so it pickles to worker
    processes; each process opens the file system itself (fsspec caches instances). A
    ``memory://`` capture lives in one process's memory: spawned workers see it empty.
    """

    url: str
    storage_options: Mapping[str, Any] = field(default_factory=dict)
    cache: Path | None = None

    def open(self) -> tuple[Any, str]:
        """The file system and the capture's path inside it."""
        return open_fs(self.url, storage_options=self.storage_options)

    def listing(self) -> list[str]:
        """Relative names of the capture's files, as :func:`list_capture`."""
        return list_capture(self.url, storage_options=self.storage_options)

    def listing_facts(self) -> dict[str, dict[str, Any]]:
        """The same names with their size and version token, as :func:`list_capture_facts`."""
        return list_capture_facts(self.url, storage_options=self.storage_options)

    def where(self, rel: str) -> str:
        """The URL of a file of the capture, for messages."""
        return _where(self.url, rel)

    def stat(self, rel_names: Iterable[str]) -> dict[str, dict[str, Any]]:
        """Size and a version token of each file, without downloading it: the store's ETag,
        generation or modification time, whichever it gives (None when it gives none): what a
        resume compares to tell whether a file changed."""
        fs, root = self.open()
        out = {}
        for rel in rel_names:
            _check_rel(self.url, rel, CaptureError)
            try:
                info = fs.info(_join(root, rel))
            except FileNotFoundError as err:
                raise CaptureError(f"{self.where(rel)}: file not found") from err
            except Exception as err:
                raise CaptureError(f"{self.where(rel)}: cannot read its size and version: {_reason(err)}") from err
            out[rel] = _facts(info)
        return out

    @contextlib.contextmanager
    def fetch(self, rel_names: Iterable[str]) -> Iterator[Fetched]:
        """Download just these files (relative names as listed) into a fresh temporary folder,
        each to a temporary name then renamed, and yield their local copies; the folder is removed
        when the block ends, however it ends.

        A file missing, forbidden or lost to the network is a CaptureError naming its URL. A
        GbufError raised inside the block that names a local copy is raised again (same class,
        the original as its cause) naming the file's URL instead, so a corrupt frame's message
        points at the capture, not at a temporary folder.
        """
        names = [_check_rel(self.url, rel, CaptureError) for rel in dict.fromkeys(rel_names)]
        fs, root = self.open()
        try:
            if self.cache is not None:
                self.cache.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix="gbuf-fetch-", dir=self.cache))
        except OSError as err:
            raise CaptureError(f"{self.url}: cannot make a local folder for a frame's copies in "
                               f"{self.cache or tempfile.gettempdir()}: {err.strerror or err}") from err
        try:
            def get(rel: str) -> Path:
                local = tmp.joinpath(*rel.split("/"))
                part = local.with_name(f".{local.stem}.{secrets.token_hex(4)}.part{local.suffix}")
                try:
                    local.parent.mkdir(parents=True, exist_ok=True)
                except OSError as err:
                    # A name another file of the frame is a folder of (frame0000.exr/x.json), or too long.
                    raise CaptureError(f"{self.where(rel)}: cannot make its local copy: {_reason(err)}") from err
                try:
                    fs.get_file(_join(root, rel), str(part))
                    part.replace(local)
                except FileNotFoundError as err:
                    raise CaptureError(f"{self.where(rel)}: file not found") from err
                except PermissionError as err:
                    raise CaptureError(f"{self.where(rel)}: permission denied: {_reason(err)}") from err
                except Exception as err:
                    raise CaptureError(f"{self.where(rel)}: cannot download: {_reason(err)}") from err
                return local

            def _check_and_get(rel: str) -> Path:
                return get(_check_rel(self.url, rel, CaptureError))

            if len(names) > 1:
                import concurrent.futures

                # A frame's targets are several files; on an object store each is a round trip.
                with concurrent.futures.ThreadPoolExecutor(min(_FETCH_THREADS, len(names))) as pool:
                    paths = dict(zip(names, pool.map(get, names), strict=True))
            else:
                paths = {rel: get(rel) for rel in names}
            fetched = Fetched(self.url, tmp, paths, _check_and_get)
            try:
                yield fetched
            except GbufError as err:
                renamed = _renamed(err, fetched)
                if renamed is err:
                    raise
                raise renamed from err
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


_TIME_KEYS = ("LastModified", "last_modified", "updated", "mtime", "modified", "created")


def _version(info: Mapping[str, Any]) -> str | None:
    """A token that changes when the file does: the store's ETag or generation, else its time."""
    import datetime

    for key in ("ETag", "etag", "generation", "version_id", "VersionId", *_TIME_KEYS):
        value = info.get(key)
        if value is None:
            continue
        # A listing and a single look-up may give one time as a number or as a datetime
        # (fsspec's memory file system does): whole microseconds either way.
        if isinstance(value, datetime.datetime):
            epoch = datetime.datetime(1970, 1, 1, tzinfo=value.tzinfo)
            value = (value - epoch) // datetime.timedelta(microseconds=1)
        elif key in _TIME_KEYS and isinstance(value, float):
            value = round(value * 1_000_000)
        return f"{key}:{value}"
    return None


class RemoteOutput:
    """An output folder behind an fsspec URL: writers write into ``staging`` (a local temporary
    folder) as for a local run, and :meth:`publish` uploads each finished file into place.
    ``work`` is a second local folder, never published, for a run's own files (the local copy
    of its manifest and journal).

    Use it as a context manager, or call :meth:`close`, to remove the staging folder. Nothing
    of it needs to reach a worker process: workers write into ``staging``, which is local to
    the machine, and the parent publishes.
    """

    def __init__(self, url: str, *, storage_options: Mapping[str, Any] | None = None,
                 staging_parent: Path | None = None) -> None:
        self.url = url
        self.storage_options = dict(storage_options or {})
        self.fs, self.root = open_fs(url, storage_options=self.storage_options, error=OutputError)
        self.atomic_put = bool(_protocols(self.fs) & ATOMIC_PUT_PROTOCOLS)
        self.local = _is_local(self.fs)
        try:
            if staging_parent is not None:
                staging_parent.mkdir(parents=True, exist_ok=True)
            self._base = Path(tempfile.mkdtemp(prefix="gbuf-out-", dir=staging_parent))
            self.staging = self._base / "staging"
            self.work = self._base / "work"
            self.staging.mkdir()
            self.work.mkdir()
        except OSError as err:
            raise OutputError(f"{url}: cannot create a local staging folder in "
                              f"{staging_parent or tempfile.gettempdir()}: {err.strerror or err}") from err

    def __enter__(self) -> RemoteOutput:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Remove the staging and work folders and whatever is still in them."""
        shutil.rmtree(self._base, ignore_errors=True)

    def where(self, rel: str) -> str:
        """The URL of an output file, for messages."""
        return _where(self.url, rel)

    def staged(self, rel: str) -> Path:
        """The local path a writer writes ``rel`` to (its folder made)."""
        _check_rel(self.url, rel, OutputError)
        path = self.staging.joinpath(*rel.split("/"))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"{path.parent}: cannot create a staging folder for {self.where(rel)}: "
                              f"{err.strerror or err}") from err
        return path

    def publish(self, rel: str, *, keep: bool = False) -> None:
        """Upload the finished staged file ``rel`` to its place under the URL, replacing any file
        there whole (see the module docstring for how, per protocol). The staged copy is then
        removed, so local disk holds only files not yet published, unless ``keep``.
        A failure leaves the destination as it was and is an OutputError naming the URL."""
        _check_rel(self.url, rel, OutputError)
        source = self.staging.joinpath(*rel.split("/"))
        if not source.is_file():
            raise OutputError(f"{self.where(rel)}: nothing to upload: {source} was not written")
        dest = _join(self.root, rel)
        if self.atomic_put:
            try:
                self.fs.put_file(str(source), dest)
            except Exception as err:
                raise OutputError(f"{self.where(rel)}: cannot upload: {_reason(err)}") from err
        else:
            parent, name = posixpath.split(dest)
            stem, suffix = posixpath.splitext(name)
            tmp = _join(parent, f".{stem}.{secrets.token_hex(4)}{_UPLOAD_MARK}{suffix}")
            try:
                self.fs.makedirs(parent or self.root, exist_ok=True)
                self.fs.put_file(str(source), tmp)
                if self.local:
                    Path(tmp).replace(dest)
                elif type(self.fs).mv is _generic_mv():
                    # fsspec's generic mv expands its paths as globs: a frame named shot[1]
                    # would copy nothing and then fail to delete. cp_file and rm_file take names.
                    self.fs.cp_file(tmp, dest)
                    self.fs.rm_file(tmp)
                else:
                    self.fs.mv(tmp, dest)
            except Exception as err:
                # The upload's error is the one to report; a temporary name that cannot be
                # removed now is removed by the next run's remove_stale.
                with contextlib.suppress(Exception):
                    if self.fs.exists(tmp):
                        self.fs.rm_file(tmp)
                raise OutputError(f"{self.where(rel)}: cannot upload: {_reason(err)}") from err
        if not keep:
            with contextlib.suppress(FileNotFoundError):
                source.unlink()

    def publish_bytes(self, rel: str, data: bytes) -> None:
        """Stage ``data`` as ``rel`` and publish it (a manifest, a COCO JSON)."""
        path = self.staged(rel)
        try:
            path.write_bytes(data)
        except OSError as err:
            raise OutputError(f"{path}: cannot stage {self.where(rel)}: {err.strerror or err}") from err
        self.publish(rel)

    def exists(self, rel: str) -> bool:
        """Whether the destination holds ``rel``."""
        _check_rel(self.url, rel, OutputError)
        try:
            return bool(self.fs.exists(_join(self.root, rel)))
        except Exception as err:
            raise OutputError(f"{self.where(rel)}: cannot tell whether it exists: {_reason(err)}") from err

    def read_bytes(self, rel: str) -> bytes | None:
        """The content of ``rel`` at the destination (a resume manifest, its journal), None when absent."""
        _check_rel(self.url, rel, OutputError)
        try:
            return bytes(self.fs.cat_file(_join(self.root, rel)))
        except FileNotFoundError:
            return None
        except Exception as err:
            raise OutputError(f"{self.where(rel)}: cannot read: {_reason(err)}") from err

    def facts(self, rel: str) -> dict[str, Any] | None:
        """Size and content hash of ``rel`` at the destination, streamed (no local copy), in the form of
        ``manifest.output_facts``; None when absent. A resume checks kept outputs with it."""
        _check_rel(self.url, rel, OutputError)
        h = hasher()
        size = 0
        try:
            with self.fs.open(_join(self.root, rel), "rb") as f:
                for block in iter(lambda: f.read(_CHUNK), b""):
                    h.update(block)
                    size += len(block)
        except FileNotFoundError:
            return None
        except Exception as err:
            raise OutputError(f"{self.where(rel)}: cannot read: {_reason(err)}") from err
        return {"size": size, HASH: str(h.hexdigest())}

    def remove(self, rel: str) -> None:
        """Delete ``rel`` at the destination (an output of a frame gone from the capture); absent is fine."""
        _check_rel(self.url, rel, OutputError)
        try:
            self.fs.rm_file(_join(self.root, rel))
        except FileNotFoundError:
            return
        except Exception as err:
            raise OutputError(f"{self.where(rel)}: cannot delete: {_reason(err)}") from err

    def files(self) -> list[str]:
        """Relative names of the destination's files up to one folder deep, hidden ones skipped (as
        :func:`list_capture`), none when it does not exist: the existing-output check of a run,
        in one listing rather than a request per name."""
        try:
            if not self.fs.isdir(self.root):
                return []
        except Exception as err:
            raise OutputError(f"{self.url}: cannot list the output folder: {_reason(err)}") from err
        try:
            return list_capture(self.url, storage_options=self.storage_options)
        except CaptureError as err:
            raise OutputError(str(err).replace("capture folder", "output folder")) from err

    def names(self, prefix: str = "") -> list[str]:
        """Sorted names of the files at the top of the destination that start with ``prefix``
        (hidden ones included: a run's journal segments are hidden); none when it does not exist."""
        try:
            if not self.fs.isdir(self.root):
                return []
            return sorted(n for n, kind, _ in _entries(self.fs, self.root) if kind == "file" and n.startswith(prefix))
        except Exception as err:
            raise OutputError(f"{self.url}: cannot list the output folder: {_reason(err)}") from err

    def all_files(self) -> list[str]:
        """Relative names of every file under the destination, at any depth and hidden ones
        included, in one listing; none when it does not exist."""
        prefix = self.root.rstrip("/") + "/" if self.root else ""
        try:
            found = self.fs.find(self.root) if self.fs.isdir(self.root) else []
        except Exception as err:
            raise OutputError(f"{self.url}: cannot list the output folder: {_reason(err)}") from err
        return [p[len(prefix):] if p.startswith(prefix) else p for p in map(str, found)]

    def remove_stale(self) -> list[str]:
        """Delete the temporary uploads a killed run left, at any depth (voc's files are two
        folders deep), and return their relative names. Object stores have none: they upload to
        the final key."""
        if self.atomic_put:
            return []
        removed = []
        stale = [rel for rel in self.all_files() if _STALE_UPLOAD.match(posixpath.basename(rel))]
        try:
            for rel in stale:
                self.fs.rm_file(_join(self.root, rel))
                removed.append(rel)
        except Exception as err:
            raise OutputError(f"{self.url}: cannot remove the temporary files of an interrupted run: "
                              f"{_reason(err)}") from err
        return removed


@dataclass(frozen=True, slots=True)
class PublishTarget:
    """An output URL as a frame task on a cluster worker gets it, in place of a staging folder:
    the workers' staging is on their own machines, out of the run's reach, so each task stages
    its frame's files in a RemoteOutput of its own and uploads them itself, each whole, before
    it returns; the run then commits only the frame's record."""

    url: str
    storage_options: Mapping[str, Any] = field(default_factory=dict)

    def open(self) -> RemoteOutput:
        """A RemoteOutput on the URL with a local staging folder on this machine (close it)."""
        return RemoteOutput(self.url, storage_options=self.storage_options)


def _generic_mv() -> Any:
    import fsspec

    return fsspec.AbstractFileSystem.mv


_MIRROR_RECORD = ".gbuf-mirror.json"


def cache_root() -> Path:
    """Where gbuftools keeps local copies it reuses between runs: ``GBUFTOOLS_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/gbuftools``, else ``~/.cache/gbuftools``."""
    if os.environ.get("GBUFTOOLS_CACHE_DIR"):
        return Path(os.environ["GBUFTOOLS_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "gbuftools"


def mirror_folder(url: str, suffixes: tuple[str, ...], *, storage_options: Mapping[str, Any] | None = None,
                  cache: Path | None = None) -> Path:
    """A local folder holding the files directly in the folder at ``url`` whose names end in one of
    ``suffixes`` (label images), and nothing else: ``<cache>/folders/<hash of the URL>``.

    Each call lists the URL once and downloads only the files whose size or version token differ
    from the last call's (all of them the first time, or when the store gives no version), each to
    a temporary name then renamed; files gone from the URL are removed, recorded or not (a call
    cut short leaves files it never recorded). A file kept keeps its mtime, so a run manifest that
    recorded it finds it unchanged, and the folder's path is the same on every call, so a resumed
    run keys its files as the first did. Calls on one cache hold a lock from the listing to the
    record: two runs interleaving could otherwise leave an old copy under a new record for good."""
    try:
        import fcntl
    except ImportError:  # not POSIX: calls are not serialised
        fcntl = None  # type: ignore[assignment]

    fs, root = open_fs(url, storage_options=storage_options)
    digest = hasher()
    digest.update(url.rstrip("/").encode())
    dest = (cache or cache_root()) / "folders" / digest.hexdigest()[:32]
    record_path = dest / _MIRROR_RECORD

    def local_failure(err: OSError) -> CaptureError:
        return CaptureError(f"{url}: cannot keep its local copy in {dest}: {err.strerror or err} "
                            "(set GBUFTOOLS_CACHE_DIR to another folder)")

    try:
        dest.mkdir(parents=True, exist_ok=True)
        lock = (dest.parent / f"{dest.name}.lock").open("a")
    except OSError as err:
        raise local_failure(err) from err
    with lock:
        if fcntl is not None:
            fcntl.flock(lock, fcntl.LOCK_EX)
        found = list_capture_facts(url, storage_options=storage_options, what="ground-truth folder")
        listed = {rel: facts for rel, facts in found.items() if "/" not in rel and rel.lower().endswith(suffixes)}
        try:
            record = json.loads(record_path.read_text(encoding="utf-8"))
        except (FileNotFoundError, ValueError):
            record = {}
        except OSError as err:
            raise local_failure(err) from err
        try:
            for rel, facts in listed.items():
                local = dest / rel
                if facts["version"] is not None and record.get(rel) == facts and local.is_file():
                    continue
                record.pop(rel, None)
                part = dest / f".{rel}.{secrets.token_hex(4)}.part"
                try:
                    fs.get_file(_join(root, rel), str(part))
                    part.replace(local)
                except Exception as err:
                    with contextlib.suppress(OSError):
                        part.unlink(missing_ok=True)
                    if isinstance(err, OSError) and (err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS) or
                                                     err.filename in (str(part), str(local))):
                        raise local_failure(err) from err
                    if isinstance(err, FileNotFoundError):
                        raise CaptureError(f"{_where(url, rel)}: file not found (it went while being copied)") from err
                    raise CaptureError(f"{_where(url, rel)}: cannot download: {_reason(err)}") from err
                record[rel] = facts
            for path in dest.iterdir():
                if path.name not in listed and not path.name.startswith(".") and \
                        path.name.lower().endswith(suffixes):
                    path.unlink(missing_ok=True)
            record = {rel: facts for rel, facts in record.items() if rel in listed}
        except CaptureError:
            raise  # an OSError too, and already says what failed
        except OSError as err:
            raise local_failure(err) from err
        finally:
            # What was downloaded stays recorded, so a call cut short is not redone whole.
            with contextlib.suppress(OSError):
                part = dest / f".{_MIRROR_RECORD}.{secrets.token_hex(4)}.part"
                part.write_text(json.dumps(record, sort_keys=True), encoding="utf-8")
                part.replace(record_path)
    return dest


def put_bytes(target: str | os.PathLike[str], data: bytes, *, what: str, overwrite: bool = False) -> None:
    """Write one whole file (a report) to a local path or an fsspec URL, refusing to replace an
    existing one unless ``overwrite``: locally a temporary file renamed into place, at a URL one
    upload a reader sees whole or not at all (see :meth:`RemoteOutput.publish`). ``what`` names
    the file in messages ("HTML report")."""
    url = str(target) if is_url(target) else None
    local = Path(target) if url is None else local_path(url)
    if local is None:
        assert url is not None
        folder, name = split_url(url)
        with RemoteOutput(folder) as out:
            if out.exists(name) and not overwrite:
                raise OutputExistsError(f"{out.where(name)}: exists already; pass --overwrite to replace it")
            out.publish_bytes(name, data)
        return
    from gbuftools.io import write_bytes_atomic

    if local.exists() and not overwrite:
        raise OutputExistsError(f"{local}: exists already; pass --overwrite to replace it")
    try:
        write_bytes_atomic(local, data)
    except OSError as err:
        raise OutputError(f"{local}: cannot write the {what}: {err.strerror or err}") from err


def get_bytes(source: str | os.PathLike[str]) -> bytes:
    """The whole content of a local file or of a file at an fsspec URL (a baseline report in a
    bucket); OSError (FileNotFoundError for a missing one) on failure, naming nothing: the
    caller says what the file was for."""
    url = str(source) if is_url(source) else None
    local = Path(source) if url is None else local_path(url)
    if local is not None:
        return local.read_bytes()
    assert url is not None
    fs, path = open_fs(url)
    try:
        return bytes(fs.cat_file(path))
    except OSError:
        raise
    except Exception as err:
        raise OSError(_reason(err)) from err
