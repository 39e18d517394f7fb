"""gbuftools: segmentation masks from deferred-renderer G-buffer captures; the public API.

Importing this is cheap: numba, OpenEXR and OpenImageIO load only when a kernel
runs or a file is read.
"""

from __future__ import annotations

from gbuftools._version import __version__
from gbuftools.channels import CHANNELS
from gbuftools.classify import LabelMap, classify, truth_from_channel, truth_from_labels
from gbuftools.decode import decode
from gbuftools.encode import encode
from gbuftools.errors import GbufError
from gbuftools.frame import Frame, FrameMeta
from gbuftools.metrics import Confusion
from gbuftools.pipeline import Capture, decode_dir, evaluate_dir, inspect_dir, match_profile, open_capture, segment_dir
from gbuftools.profiles import Profile, discover, load_profile
from gbuftools.report import Report
from gbuftools.rules import RuleSet, load_rules

# The dataset writers and the rule fitter bring scikit-image, pycocotools, scikit-learn and
# matplotlib with them when used; they load on first access, not with the package.
_LAZY = {"export_dir": "gbuftools.export.run", "fit_rules": "gbuftools.fit.learn"}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'gbuftools' has no attribute {name!r}")

__all__ = [
    "CHANNELS", "Capture", "Confusion", "Frame", "FrameMeta", "GbufError", "LabelMap", "Profile",
    "Report", "RuleSet", "__version__", "classify", "decode", "decode_dir", "discover", "encode",
    "evaluate_dir", "export_dir", "fit_rules", "inspect_dir", "load_profile", "load_rules", "match_profile",
    "open_capture", "segment_dir", "truth_from_channel", "truth_from_labels",
]
