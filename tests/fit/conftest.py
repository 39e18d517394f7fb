"""Fixtures for the fitting tests: the overlap scene and the sample scene written as real captures."""

from __future__ import annotations

from pathlib import Path

import pytest

from gbuftools.fit.scenes import write_overlap_capture

OVERLAP_FRAMES = tuple(range(0, 48, 6))


@pytest.fixture(scope="session")
def overlap_capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Eight 160x90 frames of the overlap scene in Unreal's G-buffer layout (EXR + PNG, as the sample dump)."""
    return write_overlap_capture(tmp_path_factory.mktemp("overlap") / "unreal-gbuffer", frames=OVERLAP_FRAMES,
                                 width=160, height=90)
