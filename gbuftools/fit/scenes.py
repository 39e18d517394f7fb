"""Synthetic captures for fitting evidence: the overlap scene written in an engine profile's layout."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from gbuftools.encode import encode, write_targets
from gbuftools.io import write_bytes_atomic
from gbuftools.profiles import load_profile
from gbuftools.sample_dumps import DUMPS, camera_of, scene_channels
from gbuftools.synthetic import render_scene

# Truth of the synthetic scene's stencil as fitting classes: both plants are foliage.
SCENE_CLASSES = (("foliage", (1, 2)), ("metal", (3,)), ("crate", (4,)))


def write_overlap_capture(out: Path, *, profile: str = "unreal-gbuffer", frames: Sequence[int] = (0, 8, 16, 24),
                          width: int = 160, height: int = 90, seed: int = 0, supersample: int = 3,
                          foliage_overlap: bool = True) -> Path:
    """Render frames of the synthetic scene (by default its overlap variant, where one box per
    class is not enough) and write them as the sample dump of ``profile`` is written."""
    spec = replace(DUMPS[profile], width=width, height=height, seed=seed, frames=tuple(frames))
    prof = load_profile(spec.profile, options=dict(spec.options))
    out.mkdir(parents=True, exist_ok=True)
    for index in spec.frames:
        frame = render_scene(width, height, frame_index=index, seed=seed, supersample=supersample,
                             foliage_overlap=foliage_overlap)
        name = spec.frame_name.format(index=index)
        camera = camera_of(frame, spec)
        targets = encode(prof, scene_channels(frame, spec), camera=camera)
        write_targets(out, name, prof, targets, layout=spec.layout, formats=spec.formats)
        if prof.camera_required:
            where = out / name / "camera.json" if spec.layout == "folder" else out / f"{name}_camera.json"
            write_bytes_atomic(where, (json.dumps(camera, indent=2, sort_keys=True) + "\n").encode())
    return out
