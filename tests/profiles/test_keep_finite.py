"""Ops that test their output's finiteness from their input: the same mask and range as decoding."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gbuftools.io import read_image_file
from gbuftools.pipeline import open_capture
from gbuftools.profiles import OPS, load_profile
from gbuftools.profiles.ops import OpInputError
from gbuftools.sample_dumps import scene_channels
from gbuftools.synthetic import render_scene

_values = st.one_of(
    st.floats(-2, 2, width=32), st.floats(0, 2.0 ** -120, width=32), st.floats(1024.0, 2.0 ** 127, width=32),
    # float32 values: hypothesis refuses an array element the dtype cannot hold exactly.
    st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-45, 2.9e-38, 3.4028235e38]).map(np.float32))

PARAMS = {
    "reversed_z_to_view_depth": st.fixed_dictionaries({"near": st.one_of(
        st.floats(0.0009765625, 8192.0, width=32), st.sampled_from([10.0, 1.0, 3e38]))}),
    "far_to_inf": st.fixed_dictionaries({"threshold": st.one_of(
        st.floats(0.0009765625, 1073741824.0, width=32), st.sampled_from([0.9999, 65504.0, 1e9]))}),
}


def test_every_op_that_keeps_finite_values_is_tested_here() -> None:
    assert {name for name, op in OPS.items() if op.keep_finite is not None} == set(PARAMS)


def _refusal(decode: Callable[..., Any], x: np.ndarray, params: dict[str, Any]) -> str | None:
    """The message of the OpInputError decoding raises, or None."""
    try:
        decode(x, params)
    except OpInputError as err:
        return str(err)
    return None


@pytest.mark.parametrize("name", sorted(PARAMS))
@settings(max_examples=150, deadline=None)
@given(data=st.data(), n=st.integers(0, 300))
def test_keep_finite_equals_decoding_then_testing(name: str, data: st.DataObject, n: int) -> None:
    op = OPS[name]
    params: dict[str, Any] = data.draw(PARAMS[name])
    x = data.draw(arrays(np.float32, n, elements=_values))
    valid = data.draw(arrays(np.bool_, n))
    got = valid.copy()
    keep_finite = op.keep_finite
    assert keep_finite is not None
    refusal = _refusal(op.decode, x, params)
    if refusal is not None:
        with pytest.raises(OpInputError, match=f"^{re.escape(refusal)}$"):
            keep_finite(x, params, got)
        return
    out = op.decode(x, params)
    want = valid & np.isfinite(out)
    sel = out[want]
    lo, hi = keep_finite(x, params, got)
    assert np.array_equal(got, want)
    assert (lo, hi) == ((float(sel.min()), float(sel.max())) if sel.size else (np.inf, -np.inf))


def test_a_frame_decodes_its_depth_when_read_with_the_values_of_the_array_path(
        make_capture: Callable[..., Path]) -> None:
    """Depth only defines validity for a roughness job; read, it equals the op's own decode
    of the stored values, and the valid mask is the array path's (finite depth, non-zero
    shading model)."""
    profile = load_profile("unreal-gbuffer")
    channels = scene_channels(render_scene(64, 48, frame_index=3, supersample=1))
    channels["depth"][0, :5] = np.inf
    cap = open_capture(make_capture(profile, {"f0": channels}), profile, channels=["roughness"])
    frame = cap.read(cap.frames[0])
    assert "depth" in frame.deferred
    stored = read_image_file(cap.frames[0].files["SceneDepth"]).channels["R"].astype(np.float32)
    depth = OPS["reversed_z_to_view_depth"].decode(stored, {"near": 10.0})
    assert np.array_equal(frame.channels["depth"], depth)
    assert np.array_equal(frame.valid, np.isfinite(depth) & (frame.channels["shading_model"] != 0))
    assert not frame.valid[0, :5].any() and frame.valid.any()


def test_every_op_that_keeps_finite_values_states_its_bounds() -> None:
    assert {name for name, op in OPS.items() if op.keep_bounds is not None} == set(PARAMS)


@pytest.mark.parametrize("name", sorted(PARAMS))
@settings(max_examples=150, deadline=None)
@given(data=st.data(), n=st.integers(0, 300))
def test_keep_bounds_are_those_decoding_keeps_and_checks(name: str, data: st.DataObject, n: int) -> None:
    # The table kernel runs a kept channel's test from these bounds alone: the kept interval
    # must be exactly where decoding is finite, and inside the fine bounds decoding must
    # refuse nothing and give only values within out_lo..out_hi, which decode then shows
    # its channel's range check passes.
    op = OPS[name]
    params: dict[str, Any] = data.draw(PARAMS[name])
    x = data.draw(arrays(np.float32, n, elements=_values))
    assert op.keep_bounds is not None and op.domain is not None
    b = op.keep_bounds(params)
    accepted = op.domain(x, params)
    fine = (x >= np.float32(b.fine_lo)) & (x <= np.float32(b.fine_hi))
    assert accepted[fine].all()
    out = op.decode(x[accepted], params)
    kept = (x[accepted] > np.float32(b.lo)) & (x[accepted] < np.float32(b.hi))
    assert np.array_equal(kept, np.isfinite(out))
    inside = out[fine[accepted] & kept]
    assert ((inside >= np.float32(b.out_lo)) & (inside <= np.float32(b.out_hi))).all()
