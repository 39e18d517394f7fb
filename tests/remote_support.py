"""What the fsspec tests share besides the ``memory`` fixture (tests/conftest.py): uploads to a URL."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import fsspec
from fsspec.implementations.memory import MemoryFileSystem

from gbuftools.io.remote import open_fs


def upload_tree(local: Path, url: str) -> None:
    """Copy every file under ``local`` (hidden ones and deep ones too) to ``url``."""
    fs, root = open_fs(url)
    for path in sorted(local.rglob("*")):
        if path.is_file() and not path.is_symlink():
            fs.pipe_file(f"{root}/{path.relative_to(local).as_posix()}", path.read_bytes())


class MemoryUnder(MemoryFileSystem):
    """fsspec's memory file system, its store shared, under a protocol of a subclass's own: the
    base of test doubles that fail one call as a store, a network or a full disk would."""

    protocol: tuple[str, ...] = ()

    @classmethod
    def _strip_protocol(cls, path: Any) -> Any:
        return super()._strip_protocol(str(path).removeprefix(f"{cls.protocol[0]}://"))

    @classmethod
    def url(cls, memory_url: str) -> str:
        """``memory_url`` (``memory://…``) through this double, which is registered for it."""
        fsspec.register_implementation(cls.protocol[0], cls, clobber=True)
        return memory_url.replace("memory://", f"{cls.protocol[0]}://", 1)
