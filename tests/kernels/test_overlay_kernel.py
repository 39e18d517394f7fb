"""The preview overlay's step-table kernel against the per-pixel numpy formula, byte for byte."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gbuftools import kernels
from gbuftools.overlay import _KNEE_F32, _steps, blend
from tests.reference import blend_reference

_KNEE = np.float32(_KNEE_F32)
# Base colours a frame can hold: anything in [0, 1], the sRGB knee and its neighbours, tiny and
# subnormal values, and what decode lets through on invalid pixels (NaN, Inf, out of range).
_values = st.one_of(
    st.floats(0, 1, width=32),
    st.floats(-0.5, 1.5, width=32),
    st.integers(-64, 64).map(lambda k: np.float32(np.int32(_KNEE.view(np.int32) + k).view(np.float32))),
    st.integers(0, 255).map(lambda k: np.float32((k / 255) ** 2.2)),
    st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, 1e-45, 1e-38, 0.04045, 0.5]).map(np.float32),
    # NaN with its sign bit set, and the largest finite float: both beyond +inf's or 1's bit pattern.
    st.sampled_from([0xFFC00000, 0x7F7FFFFF, 0x3F800001]).map(lambda b: np.uint32(b).view(np.float32)),
)
_color = st.tuples(*[st.integers(0, 255)] * 3)


@st.composite
def _scenes(draw: st.DrawFn) -> tuple[np.ndarray | None, np.ndarray, list, float]:
    h, w = draw(st.integers(1, 9)), draw(st.integers(1, 9))
    ids = draw(st.lists(st.integers(0, 65535), min_size=0, max_size=5, unique=True))
    classes = [(i, draw(_color)) for i in ids]
    labels = draw(arrays(np.uint16, (h, w), elements=st.sampled_from([*ids, 0, 7, 65535])))
    base = draw(st.none() | arrays(np.float32, (h, w, 3), elements=_values))
    return base, labels, classes, draw(st.floats(0, 1))


@settings(max_examples=200, deadline=None)
@given(scene=_scenes())
def test_blend_matches_the_per_pixel_formula(scene: tuple) -> None:
    base, labels, classes, alpha = scene
    assert np.array_equal(blend(base, labels, classes, alpha=alpha), blend_reference(base, labels, classes, alpha))


@pytest.mark.parametrize("alpha", [0.55, 0.3, 1.0])
def test_every_step_and_its_neighbours_give_the_formula_s_byte(alpha: float) -> None:
    """The values a step table can get wrong, one ulp either side of every threshold and a dense
    run of floats across the knee, where the encoder's two segments meet out of order."""
    classes = [(1, (230, 57, 70)), (2, (42, 157, 143)), (9, (255, 255, 255))]
    steps = _steps(tuple(c for _, c in classes), alpha)
    assert np.all(steps[..., 1:] >= steps[..., :-1])
    below, above = steps[:, :, 0], steps[:, :, 1]
    assert np.all(below[np.isfinite(below)] <= _KNEE) and np.all(above[np.isfinite(above)] > _KNEE)
    found = steps[np.isfinite(steps)].view(np.int32)
    bits = np.unique(np.concatenate([found + d for d in (-1, 0, 1)]))
    knee = int(_KNEE.view(np.int32))
    bits = np.concatenate([bits[(bits >= 0) & (bits <= 0x3F800000)], np.arange(knee - 4096, knee + 4096)])
    values = bits.astype(np.int32).view(np.float32)
    for class_id in (0, 1, 2, 9):
        labels = np.full((1, values.size), class_id, np.uint16)
        base = np.repeat(values[None, :, None], 3, axis=2)
        assert np.array_equal(blend(base, labels, classes, alpha=alpha), blend_reference(base, labels, classes, alpha))


def test_bytes_that_fall_across_the_knee_come_from_the_second_table() -> None:
    """The encoder's linear segment ends 3e-8 above where its power segment starts, so with this
    alpha (found by search) a black class shows the knee as byte 10 and the next float up as 9:
    one table per segment is what keeps such a drop exact."""
    knee = int(_KNEE.view(np.int32))
    base = np.repeat(np.array([knee - 1, knee, knee + 1, knee + 2], np.int32).view(np.float32)[None, :, None], 3, 2)
    labels = np.ones((1, 4), np.uint16)
    classes = [(1, (0, 0, 0))]
    alpha = 0.07898679445382767
    want = blend_reference(base, labels, classes, alpha)
    assert want[0, :, 0].tolist() == [10, 10, 9, 9]
    assert np.array_equal(blend(base, labels, classes, alpha=alpha), want)


def test_a_frame_without_base_colour_is_mid_grey_under_its_classes() -> None:
    labels = np.array([[0, 3]], np.uint16)
    out = blend(None, labels, [(3, (255, 0, 0))], alpha=0.5)
    assert out[0, 0].tolist() == [188, 188, 188]
    assert out[0, 1].tolist() == [221, 94, 94]


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_threads_split_the_pixels_without_changing_a_byte(threads: int) -> None:
    rng = np.random.default_rng(3)
    base = rng.random((37, 53, 3), dtype=np.float32)
    labels = rng.integers(0, 3, (37, 53)).astype(np.uint16)
    classes = [(1, (10, 200, 30)), (2, (90, 0, 250))]
    row_of = np.zeros(65536, np.int32)
    row_of[1], row_of[2] = 1, 2
    got = kernels.step_bytes(base, labels, row_of, _steps(tuple(c for _, c in classes), 0.55), float(_KNEE),
                             n_threads=threads)
    assert np.array_equal(got, blend_reference(base, labels, classes, 0.55))


def test_the_kernel_wrapper_names_what_it_expected() -> None:
    steps = _steps(((1, 2, 3),), 0.5)
    labels = np.zeros((2, 2), np.uint16)
    row_of = np.zeros(65536, np.int32)
    with pytest.raises(TypeError, match="x: expected dtype float32"):
        kernels.step_bytes(np.zeros((2, 2, 3)), labels, row_of, steps, 0.5)
    with pytest.raises(ValueError, match=r"x: expected shape \(2, 2, 3\) or \(3,\)"):
        kernels.step_bytes(np.zeros((2, 3, 3), np.float32), labels, row_of, steps, 0.5)
    row_of[5] = 2
    with pytest.raises(ValueError, match=r"row_of: expected rows in \[0, 1\]"):
        kernels.step_bytes(np.zeros(3, np.float32), labels, row_of, steps, 0.5)
    with pytest.raises(ValueError, match=r"steps: expected shape \(rows, C, 2, 255\)"):
        kernels.step_bytes(np.zeros(3, np.float32), labels, np.zeros(65536, np.int32), steps[:, :, :1].copy(), 0.5)
    unsorted = steps.copy()
    unsorted[0, 0, 0, :2] = (0.5, 0.25)
    with pytest.raises(ValueError, match="steps: expected sorted thresholds"):
        kernels.step_bytes(np.zeros(3, np.float32), labels, np.zeros(65536, np.int32), unsorted, 0.5)
    with pytest.raises(ValueError, match=r"starts: expected step_starts\(steps\)"):
        kernels.step_bytes(np.zeros(3, np.float32), labels, np.zeros(65536, np.int32), steps, 0.5,
                           starts=np.zeros((1, 3, 2, 5), np.uint8))


@pytest.mark.parametrize("alpha", [-0.1, 1.5, float("nan")])
def test_an_alpha_outside_0_1_is_refused(alpha: float) -> None:
    with pytest.raises(ValueError, match="alpha: expected a weight in"):
        blend(None, np.zeros((1, 1), np.uint16), [(1, (1, 2, 3))], alpha=alpha)
