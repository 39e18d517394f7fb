"""numba's probe for SciPy's BLAS: skipped when asked (the gbuf command asks), numba's default otherwise."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

# In a fresh process: load a kernel and run it, then report whether scipy.linalg was imported
# along the way, and check that numba code and SciPy still work as usual afterwards.
SCRIPT = r"""
import json, sys
import numpy as np
from gbuftools import kernels
codes = np.arange(6, dtype=np.uint8).reshape(2, 3)
assert kernels.gather_int(np.arange(256, dtype=np.int32), codes).tolist() == codes.tolist()
loaded = "scipy.linalg" in sys.modules
import numba, scipy.linalg
dot = numba.njit(lambda a, b: np.dot(a, b))
a = np.arange(4.0).reshape(2, 2)
assert np.allclose(dot(a, a), a @ a) and np.allclose(scipy.linalg.inv(a + np.eye(2)) @ (a + np.eye(2)), np.eye(2))
print(json.dumps({"scipy_loaded_by_kernels": loaded}))
"""


@pytest.mark.parametrize(("setting", "loaded"), [("0", False), ("1", True), (None, True)])
def test_the_blas_probe_is_skipped_only_when_asked(setting: str | None, loaded: bool) -> None:
    env = {k: v for k, v in os.environ.items() if k != "GBUFTOOLS_NUMBA_BLAS"}
    if setting is not None:
        env["GBUFTOOLS_NUMBA_BLAS"] = setting
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == {"scipy_loaded_by_kernels": loaded}


def test_the_gbuf_command_asks_for_it(monkeypatch: pytest.MonkeyPatch) -> None:
    from gbuftools import cli

    # Set first, so that the variable main() sets is taken back after the test.
    monkeypatch.setenv("GBUFTOOLS_NUMBA_BLAS", "")
    monkeypatch.delenv("GBUFTOOLS_NUMBA_BLAS")
    monkeypatch.setattr(sys, "argv", ["gbuf", "--help"])
    with pytest.raises(SystemExit):
        cli.main()
    assert os.environ["GBUFTOOLS_NUMBA_BLAS"] == "0"
