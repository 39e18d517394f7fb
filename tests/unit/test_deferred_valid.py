"""Validity left to the table kernel's pass: the scores, masks and errors of computing it at decode."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from gbuftools.classify import classify, coded_truth, truth_from_channel
from gbuftools.errors import InvalidPixelsError
from gbuftools.pipeline import Capture, open_capture, rules_channels, score_frame
from gbuftools.profiles import load_profile
from gbuftools.rules import RuleSet, load_rules
from gbuftools.sample_dumps import DUMPS, scene_channels
from gbuftools.synthetic import render_scene

ROOT = Path(__file__).resolve().parents[2]
SCENE_RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
# The sample dumps whose frames leave validity to the pass, as an evaluate run decodes them.
DEFERRING = {"unreal-gbuffer", "unreal-bufferviz"}


def _rules_for(profile_channels: set[str]) -> RuleSet:
    for name in ("sample_scene", "cross_engine", "cross_engine_roughness"):
        rules = load_rules(ROOT / "examples" / "rules" / f"{name}.toml")
        if set(rules.channels) <= profile_channels:
            return rules
    raise AssertionError("no example rule set fits")


@pytest.mark.parametrize("dump", sorted(DUMPS))
def test_validity_tested_in_the_pass_scores_as_the_mask_decode_computes(dump: str) -> None:
    profile = load_profile(DUMPS[dump].profile)
    rules = _rules_for(set(profile.decodable))
    scored = rules.ground_truth is not None and rules.ground_truth.channel in profile.decodable
    # The channels an evaluate run decodes.
    capture = open_capture(ROOT / "sample_dumps" / dump, profile,
                           channels=rules_channels(rules, gt_dir=None) if scored else rules.channels)
    deferring = 0
    for frame in capture.frames:
        eager = capture.read(frame)
        deferred = capture.read(frame, defer_valid=True)
        assert eager.pending_valid is None
        deferring += deferred.pending_valid is not None
        if scored:
            truth = coded_truth(eager, rules)
            if truth is None:
                truth = truth_from_channel(eager, rules)
        else:
            truth = np.random.default_rng(0).integers(-1, len(rules.classes) + 1, eager.size).astype(np.int32)
        a_labels, a_conf = classify(eager, rules, truth=truth)
        b_labels, b_conf = classify(deferred, rules, truth=truth)
        assert np.array_equal(a_labels.labels, b_labels.labels)
        assert np.array_equal(a_conf.counts, b_conf.counts) and a_conf.ignored == b_conf.ignored
        assert np.array_equal(deferred.valid, eager.valid)
        assert deferred.pending_valid is None
    # Every layout whose validity is coded tests or one interval-tested float plane defers it.
    assert deferring == (len(capture.frames) if dump in DEFERRING else 0), deferring


def test_the_pass_runs_unreal_validity_itself_and_never_computes_the_mask() -> None:
    rules = load_rules(SCENE_RULES)
    capture = open_capture(ROOT / "sample_dumps" / "unreal-gbuffer", "unreal-gbuffer",
                           channels=rules_channels(rules, gt_dir=None))
    frame, labels, result = score_frame(capture, capture.frames[0], rules, boundary_tolerance=None)
    tests = frame.pending_valid
    # The shading model through its codes, depth through its stored device depth.
    assert tests is not None and len(tests.coded) == 1 and tests.plane is not None
    eager = capture.read(capture.frames[0])
    want, conf = classify(eager, rules, truth=coded_truth(eager, rules))
    assert np.array_equal(labels.labels, want.labels) and np.array_equal(result.confusion.counts, conf.counts)
    assert np.array_equal(frame.valid, eager.valid) and frame.pending_valid is None


def _unreal_capture(make_capture: Callable[..., Path], near: float = 10.0) -> tuple[Path, dict[str, np.ndarray]]:
    profile = load_profile("unreal-gbuffer")
    channels = scene_channels(render_scene(64, 48, frame_index=3, supersample=1))
    return make_capture(profile, {"f0": channels}, near=near), channels


def _open(folder: Path) -> Capture:
    return open_capture(folder, "unreal-gbuffer", channels=rules_channels(load_rules(SCENE_RULES), gt_dir=None))


def _rewrite(path: Path, channel: str, change: Callable[[np.ndarray], None]) -> None:
    parts = OpenEXR.File(str(path), separate_channels=True).parts[0]
    data = {k: v.pixels.copy() for k, v in parts.channels.items()}
    change(data[channel])
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, data).write(str(path))


def _first(mask: np.ndarray) -> tuple[int, int]:
    y, x = np.argwhere(mask)[0]
    return int(y), int(x)


@pytest.mark.parametrize(("where", "value", "message"), [
    ("geometry", np.nan, "device depth must be finite and >= 0"),
    ("sky", -0.5, "device depth must be finite and >= 0"),
    ("geometry", np.inf, "device depth must be finite and >= 0"),
])
def test_a_bad_device_depth_raises_the_decoders_error_from_the_pass(
        make_capture: Callable[..., Path], where: str, value: float, message: str) -> None:
    folder, channels = _unreal_capture(make_capture)
    at = _first((channels["shading_model"] != 0) if where == "geometry" else (channels["shading_model"] == 0))

    def spoil(plane: np.ndarray) -> None:
        plane[at] = value

    _rewrite(next(folder.glob("*SceneDepth*.exr")), "R", spoil)
    capture = _open(folder)
    rules = load_rules(SCENE_RULES)
    with pytest.raises(InvalidPixelsError, match=message) as eager:
        capture.read(capture.frames[0])
    deferred = capture.read(capture.frames[0], defer_valid=True)
    assert deferred.pending_valid is not None
    with pytest.raises(InvalidPixelsError) as late:
        classify(deferred, rules, truth=coded_truth(deferred, rules))
    assert str(late.value) == str(eager.value)
    with pytest.raises(InvalidPixelsError) as scored:
        score_frame(capture, capture.frames[0], rules)
    assert str(scored.value) == str(eager.value)


def test_a_value_outside_the_fine_bounds_that_breaks_nothing_gives_the_eager_scores(
        make_capture: Callable[..., Path]) -> None:
    # With a near plane of 1e-30 a device depth above 2**126 * near would make a depth below
    # the smallest normal float32, so the pass flags 1e8 on a sky pixel; the mask is then
    # computed, the pixel is not valid (shading model 0) and its depth, 1e-38, is positive
    # anyway: no error, and the scores are the eager frame's.
    folder, channels = _unreal_capture(make_capture, near=1e-30)
    at = _first(channels["shading_model"] == 0)

    def spoil(plane: np.ndarray) -> None:
        plane[at] = 1e8

    _rewrite(next(folder.glob("*SceneDepth*.exr")), "R", spoil)
    capture = _open(folder)
    rules = load_rules(SCENE_RULES)
    eager = capture.read(capture.frames[0])
    deferred = capture.read(capture.frames[0], defer_valid=True)
    assert deferred.pending_valid is not None and deferred.pending_valid.plane[4] < 1e8
    want, want_conf = classify(eager, rules, truth=coded_truth(eager, rules))
    got, got_conf = classify(deferred, rules, truth=coded_truth(deferred, rules))
    assert np.array_equal(got.labels, want.labels) and np.array_equal(got_conf.counts, want_conf.counts)
    assert deferred.pending_valid is None and not deferred.valid[at]
    # In fine bounds nothing is flagged and the mask is never computed.
    _rewrite(next(folder.glob("*SceneDepth*.exr")), "R", lambda plane: plane.__setitem__(at, 0.5))
    again = _open(folder).read(capture.frames[0], defer_valid=True)
    classify(again, rules, truth=coded_truth(again, rules))
    assert again.pending_valid is not None


def test_a_frame_whose_validity_needs_an_array_computes_it_at_decode(make_capture: Callable[..., Path]) -> None:
    # Blender's depth is float32 and only tested by interval (far_to_inf), but its rule
    # channels are float32 arrays, whose range checks need the mask: it is made at decode.
    profile = load_profile("blender")
    rules = _rules_for(set(profile.decodable))
    capture = open_capture(ROOT / "sample_dumps" / "blender", profile, channels=rules.channels)
    frame = capture.read(capture.frames[0], defer_valid=True)
    assert frame.pending_valid is None
    eager = capture.read(capture.frames[0])
    a, _ = classify(eager, rules, truth=np.zeros(eager.size, np.int32))
    b, _ = classify(frame, rules, truth=np.zeros(frame.size, np.int32))
    assert np.array_equal(a.labels, b.labels) and np.array_equal(frame.valid, eager.valid)


@pytest.mark.parametrize("defer", [True, False])
def test_a_frame_is_freed_by_reference_counting_alone(defer: bool) -> None:
    # A reference cycle between a frame and its channels would keep every frame's stored
    # arrays alive until the garbage collector ran: a long run's memory grew by frames.
    import gc
    import weakref

    rules = load_rules(SCENE_RULES)
    capture = open_capture(ROOT / "sample_dumps" / "unreal-gbuffer", "unreal-gbuffer",
                           channels=rules_channels(rules, gt_dir=None))
    enabled = gc.isenabled()
    gc.disable()
    try:
        frame = capture.read(capture.frames[0], defer_valid=defer)
        assert (frame.pending_valid is not None) == defer
        codes = weakref.ref(frame.coded["roughness"].codes)
        classify(frame, rules, truth=coded_truth(frame, rules))
        del frame
        assert codes() is None
    finally:
        if enabled:
            gc.enable()


def test_a_depth_a_coded_validity_test_marks_raises_the_decoders_error_from_the_pass(tmp_path: Path) -> None:
    # Unreal's buffer visualisation stores depth as half codes, so its validity test is a
    # coded one, run in the pass as one more table channel whose marks carry the spare bit:
    # 0 or a negative depth where there is geometry is decode's range error, -inf a refusal.
    rules = load_rules(SCENE_RULES)
    for value, message in [(-1.0, "depth must be > 0 on valid pixels"), (0.0, "depth must be > 0 on valid pixels"),
                           (-np.inf, "NaN or -inf")]:
        folder = tmp_path / str(value)
        folder.mkdir()
        for p in (ROOT / "sample_dumps" / "unreal-bufferviz").iterdir():
            (folder / p.name).write_bytes(p.read_bytes())
        path = folder / "HighresScreenshot00012_SceneDepthWorldUnits.exr"
        stored = OpenEXR.File(str(path), separate_channels=True).parts[0].channels["R"].pixels

        def spoil(plane: np.ndarray, at: tuple[int, int] = _first(stored < 1000), value: float = value) -> None:
            plane[at] = np.float16(value)

        _rewrite(path, "R", spoil)
        capture = open_capture(folder, "unreal-bufferviz", channels=rules_channels(rules, gt_dir=None))
        frame = next(f for f in capture.frames if f.frame_id == "HighresScreenshot00012")
        with pytest.raises(InvalidPixelsError, match=message) as eager:
            capture.read(frame)
        deferred = capture.read(frame, defer_valid=True)
        assert deferred.pending_valid is not None and deferred.pending_valid.coded
        with pytest.raises(InvalidPixelsError) as late:
            classify(deferred, rules, truth=coded_truth(deferred, rules))
        assert str(late.value) == str(eager.value)
        with pytest.raises(InvalidPixelsError) as scored:
            score_frame(capture, frame, rules)
        assert str(scored.value) == str(eager.value)


def test_a_kept_depth_whose_view_depth_underflows_is_the_range_error_wherever_it_is_read(
        make_capture: Callable[..., Path]) -> None:
    # near 1e-30 over a device depth of 1e20 is 0 in float32: a kept pixel whose depth breaks
    # the range check. The pass flags it (above the fine bound), and reading the depth channel
    # of a frame whose mask is not made yet makes it first: both raise decode's error.
    folder, channels = _unreal_capture(make_capture, near=1e-30)
    at = _first(channels["shading_model"] != 0)
    _rewrite(next(folder.glob("*SceneDepth*.exr")), "R", lambda plane: plane.__setitem__(at, 1e20))
    capture = _open(folder)
    rules = load_rules(SCENE_RULES)
    with pytest.raises(InvalidPixelsError, match="depth must be > 0 on valid pixels") as eager:
        capture.read(capture.frames[0])
    deferred = capture.read(capture.frames[0], defer_valid=True)
    with pytest.raises(InvalidPixelsError) as late:
        classify(deferred, rules, truth=coded_truth(deferred, rules))
    assert str(late.value) == str(eager.value)
    deferred = capture.read(capture.frames[0], defer_valid=True)
    with pytest.raises(InvalidPixelsError) as read:
        deferred["depth"]
    assert str(read.value) == str(eager.value)


def test_a_frame_copies_as_itself() -> None:
    import copy

    capture = open_capture(ROOT / "sample_dumps" / "unreal-gbuffer", "unreal-gbuffer")
    frame = capture.read(capture.frames[0])
    assert copy.copy(frame) is frame and copy.deepcopy(frame) is frame
    with pytest.raises(AttributeError, match="immutable"):
        frame.meta = None  # type: ignore[misc]
