"""gbuftools: segmentation masks from deferred-renderer G-buffer captures; the public API.

Importing this is cheap: numba, OpenEXR and OpenImageIO load only when a kernel
runs or a file is read.
"""

from __future__ import annotations

import sys
import types
from typing import TYPE_CHECKING

from gbuftools._version import __version__

if TYPE_CHECKING:
    from gbuftools.channels import CHANNELS
    from gbuftools.classify import LabelMap, classify, truth_from_channel, truth_from_labels
    from gbuftools.decode import decode
    from gbuftools.encode import encode
    from gbuftools.errors import GbufError
    from gbuftools.export.run import export_dir
    from gbuftools.fit.learn import fit_rules
    from gbuftools.frame import Frame, FrameMeta
    from gbuftools.metrics import Confusion
    from gbuftools.pipeline import (
        Capture,
        decode_dir,
        evaluate_dir,
        inspect_dir,
        match_profile,
        open_capture,
        segment_dir,
    )
    from gbuftools.profiles import Profile, discover, load_profile
    from gbuftools.report import Report
    from gbuftools.rules import RuleSet, load_rules

# Every name loads on first access (PEP 562), with its module: `import gbuftools` itself
# costs nothing, and the CLI, whose commands import what each needs, starts without numpy.
# The dataset writers and the rule fitter bring scikit-image, pycocotools, scikit-learn and
# matplotlib with them.
_LAZY = {
    "CHANNELS": "gbuftools.channels", "LabelMap": "gbuftools.classify", "classify": "gbuftools.classify",
    "truth_from_channel": "gbuftools.classify", "truth_from_labels": "gbuftools.classify",
    "decode": "gbuftools.decode", "encode": "gbuftools.encode", "GbufError": "gbuftools.errors",
    "Frame": "gbuftools.frame", "FrameMeta": "gbuftools.frame", "Confusion": "gbuftools.metrics",
    "Capture": "gbuftools.pipeline", "decode_dir": "gbuftools.pipeline", "evaluate_dir": "gbuftools.pipeline",
    "inspect_dir": "gbuftools.pipeline", "match_profile": "gbuftools.pipeline", "open_capture": "gbuftools.pipeline",
    "segment_dir": "gbuftools.pipeline", "Profile": "gbuftools.profiles", "discover": "gbuftools.profiles",
    "load_profile": "gbuftools.profiles", "Report": "gbuftools.report", "RuleSet": "gbuftools.rules",
    "load_rules": "gbuftools.rules", "export_dir": "gbuftools.export.run", "fit_rules": "gbuftools.fit.learn",
}


class _Package(types.ModuleType):
    """The package module. The import system binds each submodule on its package when it loads;
    ``decode``, ``encode`` and ``classify`` are also the names of functions those submodules hold,
    and the package's name is the function, as when the package imported them eagerly."""

    def __setattr__(self, name: str, value: object) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType) and hasattr(value, name):
            value = getattr(value, name)
        super().__setattr__(name, value)


_SHADOWED = frozenset({"classify", "decode", "encode"})
sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gbuftools' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    # Kept, so the next access is a plain attribute lookup.
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    # What is bound already (dunders, loaded submodules) and what loads on access.
    return sorted(set(globals()) | set(__all__))


__all__ = [
    "CHANNELS", "Capture", "Confusion", "Frame", "FrameMeta", "GbufError", "LabelMap", "Profile",
    "Report", "RuleSet", "__version__", "classify", "decode", "decode_dir", "discover", "encode",
    "evaluate_dir", "export_dir", "fit_rules", "inspect_dir", "load_profile", "load_rules", "match_profile",
    "open_capture", "segment_dir", "truth_from_channel", "truth_from_labels",
]
