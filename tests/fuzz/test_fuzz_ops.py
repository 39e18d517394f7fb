"""Every decode op over arbitrary arrays: a well-formed result or OpInputError, nothing else.

The decoder (decode.py) passes each op float32 or uint32 arrays whose last axis has the
op's component count, and turns an ``OpInputError`` into an ``InvalidPixelsError`` naming the
frame, channel and file. So, for any values (NaN, +-inf, denormals, huge, negative) and any
leading shape (empty included), an op must return an array of the declared shape and kind,
or raise ``OpInputError``. Where an op states its ``domain``, input wholly inside it must
decode, and input with an element outside it must be refused; element-wise ops must give
each element the value it gets alone, since code tables decode one code at a time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gbuftools.profiles.ops import OPS, OpInputError, OpSpec, Param
from tests.fuzz.conftest import count_example, fuzz_settings

FLOAT_DTYPES = (np.float32, np.float16, np.float64)
UINT_DTYPES = (np.uint32, np.uint16, np.uint8)


def _param(p: Param) -> st.SearchStrategy[Any]:
    if p.type is int:
        lo = int(p.lo) if p.lo is not None else -(2**31)
        hi = int(p.hi) if p.hi is not None else 2**31
        if p.positive:
            lo = max(lo, 1)
        strat: st.SearchStrategy[Any] = st.integers(lo, hi)
    else:
        strat = st.floats(p.lo if p.lo is not None else -1e6, p.hi if p.hi is not None else 1e6,
                          allow_nan=False, allow_infinity=False, width=32)
        if p.positive:
            strat = strat.filter(lambda v: v > 0)
    if p.nonzero:
        strat = strat.filter(lambda v: v != 0)
    return strat


def _params(spec: OpSpec) -> st.SearchStrategy[dict[str, Any]]:
    # Parameters reach an op only after the profile loader accepted them (Param.problem).
    fields = {p.name: _param(p) for p in spec.params if p.required}
    optional = {p.name: _param(p) for p in spec.params if not p.required}
    return st.fixed_dictionaries(fields, optional=optional).filter(
        lambda d: all(p.problem(d[p.name]) is None for p in spec.params if p.name in d))


def _full(spec: OpSpec, given_params: dict[str, Any]) -> dict[str, Any]:
    out = {p.name: p.default for p in spec.params if not p.required}
    out.update(given_params)
    return out


def _shape(spec: OpSpec) -> st.SearchStrategy[tuple[int, ...]]:
    # Frames are (H, W) or (H, W, C): at least one leading axis, possibly empty.
    lead = hnp.array_shapes(min_dims=1, max_dims=2, min_side=0, max_side=6)
    n = spec.in_components
    if n is None:
        return st.one_of(lead, lead.map(lambda s: (*s, 3)))
    return lead.map(lambda s: (*s, n))


def _elements(dtype: np.dtype[Any]) -> st.SearchStrategy[Any]:
    if dtype.kind == "u":
        return st.integers(0, int(np.iinfo(dtype).max))
    width = dtype.itemsize * 8
    with np.errstate(over="ignore"):
        values = np.array([0.0, -0.0, 1.0, -1.0, 0.5, 1e-3, -1e-3, 1.0 + 1e-3, 65504.0, 1e9, math.inf,
                           -math.inf, math.nan, float(np.finfo(dtype).tiny) / 4]).astype(dtype)
    special = st.sampled_from(list(values))
    return st.one_of(special, st.floats(width=width, allow_subnormal=True),
                     st.floats(-2.0, 2.0, width=width))


@st.composite
def _inputs(draw: st.DrawFn, spec: OpSpec) -> tuple[np.ndarray, dict[str, Any]]:
    kinds = [k for k in spec.in_kind]
    kind = draw(st.sampled_from(kinds))
    dtype = np.dtype(draw(st.sampled_from(FLOAT_DTYPES if kind == "float" else UINT_DTYPES)))
    x = draw(hnp.arrays(dtype, _shape(spec), elements=_elements(dtype)))
    return x, _full(spec, draw(_params(spec)))


def _check_result(spec: OpSpec, x: np.ndarray, out: Any) -> None:
    assert isinstance(out, np.ndarray), type(out)
    want_kind = "f" if spec.out_kind == "float" else "u"
    assert out.dtype.kind == want_kind, (spec.name, out.dtype)
    assert out.dtype in (np.float32, np.uint32), (spec.name, out.dtype)
    if spec.in_components is None:
        assert out.shape == x.shape, (spec.name, x.shape, out.shape)
    else:
        assert out.shape == (*x.shape[:-1], spec.output_components(spec.in_components)), (spec.name, out.shape)


def _decode(spec: OpSpec, x: np.ndarray, params: dict[str, Any]) -> np.ndarray | None:
    """The op's output, or None when it refused the input with OpInputError."""
    with np.errstate(all="ignore"):
        try:
            out = spec.decode(x, params)
        except OpInputError:
            return None
    _check_result(spec, x, out)
    return out


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))


@pytest.mark.parametrize("name", sorted(OPS))
@fuzz_settings(0.5)
@given(data=st.data())
def test_op_returns_a_well_formed_array_or_raises_op_input_error(name: str, data: st.DataObject) -> None:
    spec = OPS[name]
    x, params = data.draw(_inputs(spec))
    count_example()
    _decode(spec, x, params)


DOMAIN_OPS = sorted(n for n, s in OPS.items() if s.domain is not None)


@pytest.mark.parametrize("name", DOMAIN_OPS)
@fuzz_settings(0.5)
@given(data=st.data())
def test_domain_says_exactly_what_decode_accepts(name: str, data: st.DataObject) -> None:
    # Code tables mark the codes outside an op's domain as refused and keep the others, so
    # the domain must agree with the array path on the float32/uint32 data decode passes.
    spec = OPS[name]
    assert spec.domain is not None
    x, params = data.draw(_inputs(spec))
    count_example()
    with np.errstate(all="ignore"):
        x = x.astype(np.float32 if x.dtype.kind == "f" else np.uint32)
        inside = np.asarray(spec.domain(x, params), bool)
    out = _decode(spec, x, params)
    if spec.in_components is not None:
        inside = inside.all(axis=-1) if inside.shape == x.shape else inside
    if bool(inside.all()):
        assert out is not None, f"{name} refused input inside its domain: {x!r}"
    else:
        assert out is None, f"{name} accepted input outside its domain: {x[~inside]!r}"


ELEMENTWISE = sorted(n for n, s in OPS.items() if s.in_components in (None, 1) and s.out_components in (None, 1))


@pytest.mark.parametrize("name", ELEMENTWISE)
@fuzz_settings(0.3)
@given(data=st.data())
def test_elementwise_ops_decode_each_element_as_alone(name: str, data: st.DataObject) -> None:
    spec = OPS[name]
    x, params = data.draw(_inputs(spec))
    count_example()
    with np.errstate(all="ignore"):
        x = x.astype(np.float32 if x.dtype.kind == "f" else np.uint32)
    whole = _decode(spec, x, params)
    alone = [_decode(spec, x[index].reshape((1,) * x.ndim), params) for index in np.ndindex(x.shape)]
    if whole is None:
        # A refused array holds an element that is refused alone: a code table, which
        # decodes code by code, refuses the same frames as the array path.
        assert any(a is None for a in alone), f"{name} refused {x!r} but none of its elements alone"
        return
    for index, one in zip(np.ndindex(x.shape), alone, strict=True):
        assert one is not None, f"{name} refused {x[index]!r} alone but not in an array"
        assert _same(one.reshape(()), whole[index].reshape(())), (name, x[index], one, whole[index])
