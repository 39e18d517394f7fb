"""What the fsspec tests share besides the ``memory`` fixture (tests/conftest.py): uploads to a URL."""

from __future__ import annotations

from pathlib import Path

from gbuftools.io.remote import open_fs


def upload_tree(local: Path, url: str) -> None:
    """Copy every file under ``local`` (hidden ones and deep ones too) to ``url``."""
    fs, root = open_fs(url)
    for path in sorted(local.rglob("*")):
        if path.is_file() and not path.is_symlink():
            fs.pipe_file(f"{root}/{path.relative_to(local).as_posix()}", path.read_bytes())
