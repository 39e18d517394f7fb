"""Fixtures of the report tests: label images made from the sample capture's stencil."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gbuftools.io import write_image
from gbuftools.pipeline import open_capture
from gbuftools.rules import RuleSet

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
# The sample scene's stencil → class index, straight from sample_scene.toml's [ground_truth].
STENCIL_TO_INDEX = {1: 1, 2: 1, 3: 2, 4: 3}


@pytest.fixture
def stencil_labels(tmp_path: Path) -> Callable[[RuleSet, int | None], Path]:
    """Write ``<frame>.png`` class-id images of the sample capture's stencil, a box set to ``ignore``."""

    def make(rules: RuleSet, ignore: int | None = None) -> Path:
        gt = tmp_path / "gt"
        gt.mkdir(exist_ok=True)
        cap = open_capture(GBUFFER, "unreal-gbuffer", channels=["stencil"])
        for frame in cap.frames:
            stencil = np.asarray(cap.read(frame).channels["stencil"])
            ids = np.zeros(stencil.shape, np.uint16)
            for value, k in STENCIL_TO_INDEX.items():
                ids[stencil == value] = rules.classes[k - 1].id
            if ignore is not None:
                ids[100:140, 40:200] = ignore
            write_image(gt / f"{frame.frame_id}.png", ids)
        return gt

    return make
