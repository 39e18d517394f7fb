"""Each crash the fuzz tests found, as a plain test of the input that caused it."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from gbuftools.errors import ProfileError, RulesError
from gbuftools.profiles import load_profile
from gbuftools.profiles.ops import OPS, OpInputError
from gbuftools.rules import load_rules


@pytest.mark.parametrize("value", [-1e-3, 1.0 + 1e-3])
@pytest.mark.parametrize("bits", [8, 16])
def test_unorm_domain_and_check_agree_at_the_tolerance(value: float, bits: int) -> None:
    # float32(-1e-3) lies just below -1e-3: the domain and the code kernel (float32) accepted
    # it and _check_unorm (float64) refused it, so a code table and the array path disagreed
    # on that texel. All three now compare in float32 and accept it.
    x = np.full((1, 3), value, np.float32)
    for name in ("unpack_888_to_1212", "quantize", "unorm_to_uint"):
        spec = OPS[name]
        assert spec.domain is not None
        assert bool(np.asarray(spec.domain(x, {"bits": bits})).all()), name
        spec.decode(x, {"bits": bits})
    beyond = np.nextafter(x, np.float32(np.sign(value) * np.inf))
    for name in ("unpack_888_to_1212", "quantize", "unorm_to_uint"):
        spec = OPS[name]
        assert spec.domain is not None
        assert not bool(np.asarray(spec.domain(beyond, {"bits": bits})).any()), name
        with pytest.raises(OpInputError):
            spec.decode(beyond, {"bits": bits})


@pytest.mark.parametrize("name", ["float_to_uint", "floor_to_uint"])
def test_values_past_uint32_are_refused_not_wrapped(name: str) -> None:
    # 4294967296.0 cast to uint32 wrapped to 0 (or 512 inside an array): a silent wrong id.
    x = np.array([[1.0, 4294967296.0]], np.float32)
    with pytest.raises(OpInputError, match=r"2\^32"):
        OPS[name].decode(x, {})
    domain = OPS[name].domain
    assert domain is not None
    assert domain(x, {}).tolist() == [[True, False]]
    assert OPS[name].decode(np.array([4294967040.0], np.float32), {}).tolist() == [4294967040]


def test_nan_normal_stays_nan_and_zero_stays_zero() -> None:
    out = OPS["normalize"].decode(np.array([[np.nan, 0, 1], [0, 0, 0], [3, 0, 4]], np.float32), {})
    assert np.isnan(out[0]).all()
    assert out[1].tolist() == [0, 0, 0]
    assert out[2].tolist() == pytest.approx([0.6, 0, 0.8])


@pytest.mark.parametrize("value", [np.nan, -np.inf])
def test_far_to_inf_refuses_nan_and_minus_inf(value: float) -> None:
    x = np.array([1.0, value, np.inf, 70000.0], np.float32)
    with pytest.raises(OpInputError, match="NaN or -inf"):
        OPS["far_to_inf"].decode(x, {"threshold": 65504.0})
    assert OPS["far_to_inf"].decode(x[[0, 2, 3]], {"threshold": 65504.0}).tolist() == [1.0, np.inf, np.inf]


@pytest.mark.parametrize("text", ["x = " + "[" * 5000 + "]" * 5000,
                                  "x = " + "{ a = " * 3000 + "1" + " }" * 3000])
def test_nesting_past_the_recursion_limit_is_an_error(text: str, tmp_path: Path) -> None:
    # tomllib recursed into RecursionError, which reached the CLI as an internal error (exit 4).
    path = tmp_path / "deep.toml"
    path.write_text(text)
    with pytest.raises(ProfileError, match="nests arrays or tables too deeply"):
        load_profile(path)
    with pytest.raises(RulesError, match="nests arrays or tables too deeply"):
        load_rules(path)


def test_a_dotted_key_of_50000_parts_is_refused_at_once(tmp_path: Path) -> None:
    # tomllib is quadratic in a dotted key's parts: 50 000 parts (100 KB) took ~25 s.
    path = tmp_path / "long-key.toml"
    path.write_text("format = 1\n" + ".".join(["a"] * 50_000) + " = 1\n")
    start = time.perf_counter()
    with pytest.raises(ProfileError, match="line 2: a dotted key of more than 256 parts"):
        load_profile(path)
    assert time.perf_counter() - start < 1.0
