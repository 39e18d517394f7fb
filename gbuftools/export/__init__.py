"""Training-dataset exports of label maps, previews, and the HTML evaluation report."""

from __future__ import annotations

import importlib

# Each writer loads on first use: the HTML report brings matplotlib, COCO pycocotools.
_WHERE = {"FORMAT_NAMES": "gbuftools._defaults", "ExportResult": "gbuftools.export.run",
          "export_dir": "gbuftools.export.run", "preview_dir": "gbuftools.export.preview",
          "write_html_report": "gbuftools.export.html"}


def __getattr__(name: str) -> object:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'gbuftools.export' has no attribute {name!r}")


__all__ = ["FORMAT_NAMES", "ExportResult", "export_dir", "preview_dir", "write_html_report"]
