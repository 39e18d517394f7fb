"""The profile [image] table: where a capture's final image is, strictly validated like every other key."""

from __future__ import annotations

import tomllib

import pytest

from gbuftools.errors import ProfileError
from gbuftools.profiles import discover
from gbuftools.profiles.schema import parse_profile
from tests.conftest import ROOT

BASE = tomllib.loads((ROOT / "engine_profiles" / "unreal-gbuffer.toml").read_text())


def with_image(image: object) -> dict:
    return {**BASE, "image": image}


def test_every_shipped_profile_declares_its_final_image() -> None:
    for entry in discover():
        if entry.profile is not None and entry.profile.path.startswith(str(ROOT / "engine_profiles")):
            assert entry.profile.image is not None, entry.id
            assert entry.profile.image.encoding == "srgb"
    blender = next(e.profile for e in discover() if e.id == "blender")
    assert blender is not None and "exr" not in blender.image.extensions  # type: ignore[union-attr]


def test_image_table_parses_with_defaults() -> None:
    p = parse_profile(with_image({"files": ["{frame}/Final"], "encoding": "linear"}), "t.toml")
    assert p.image is not None and p.image.files == ("{frame}/Final",)
    assert p.image.extensions == ("exr", "png", "tif", "tiff") and p.image.encoding == "linear"
    assert parse_profile({k: v for k, v in BASE.items() if k != "image"}, "t.toml").image is None


@pytest.mark.parametrize(("image", "message"), [
    ({"files": ["{frame}"], "encoding": "srgb", "encodng": "x"},
     r"image\.encodng: unknown key \(did you mean 'encoding'\?\)"),
    ({"files": ["{frame}"], "encoding": "gamma22"}, r"image\.encoding: expected one of srgb, linear, found 'gamma22'"),
    ({"files": ["Final"], "encoding": "srgb"}, r"image\.files: item 0: a file template holds exactly the placeholder"),
    ({"files": [], "encoding": "srgb"}, r"image\.files: an empty list names no file"),
    ({"encoding": "srgb"}, r"image\.files: required key is missing"),
    ({"files": ["{frame}"]}, r"image\.encoding: required key is missing"),
    ({"files": ["{frame}"], "encoding": "srgb", "extensions": []}, r"image\.extensions: an empty list"),
    ("FinalImage", r"image: expected table"),
])
def test_bad_image_tables_name_the_key(image: object, message: str) -> None:
    with pytest.raises(ProfileError, match=message):
        parse_profile(with_image(image), "t.toml")
