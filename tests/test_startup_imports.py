"""What `import gbuftools` and `gbuf --help` load: nothing heavy, checked in fresh interpreters."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("numpy", "numba", "OpenEXR", "OpenImageIO", "sklearn", "skimage", "matplotlib", "dask", "distributed",
         "pycocotools", "fsspec", "scipy")


def _loaded(code: str) -> list[str]:
    """The heavy modules a fresh interpreter holds after running ``code``."""
    probe = f"{code}\nimport sys\nprint(' '.join(m for m in {HEAVY!r} if m in sys.modules), file=sys.stderr)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return out.stderr.split()


def test_importing_the_package_loads_nothing_heavy() -> None:
    assert _loaded("import gbuftools") == []


@pytest.mark.parametrize("args", [["--help"], ["evaluate", "--help"], ["export", "--help"], ["preview", "--help"],
                                  ["bench", "--help"], ["fit", "--help"], ["profiles", "--help"],
                                  ["profiles", "show", "--help"], ["profiles", "ops", "--help"]], ids=" ".join)
def test_cli_help_loads_nothing_heavy(args: list[str]) -> None:
    # Each command imports the library when it runs, not when the group lists it.
    code = f"from gbuftools.cli import cli\ncli({args!r}, prog_name='gbuf', standalone_mode=False)"
    assert _loaded(code) == []


def test_the_package_names_load_on_first_access() -> None:
    import gbuftools
    import gbuftools.decode  # binds the submodule on the package, as any import of it does

    assert callable(gbuftools.decode) and gbuftools.decode.__module__ == "gbuftools.decode"
    assert callable(gbuftools.encode) and callable(gbuftools.classify)
    assert gbuftools.open_capture.__module__ == "gbuftools.pipeline"
    assert set(gbuftools.__all__) <= set(dir(gbuftools)) and {"__path__", "decode"} <= set(dir(gbuftools))
    for name in gbuftools.__all__:
        getattr(gbuftools, name)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        gbuftools.nope  # noqa: B018
