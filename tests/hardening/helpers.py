"""Shared pieces of the hardening tests: sample captures copied into tmp, CLI runs, edited profile copies."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner

from gbuftools.cli import ExitCode, cli

ROOT = Path(__file__).resolve().parents[2]
GBUFFER = ROOT / "sample_dumps" / "unreal-gbuffer"
RULES = ROOT / "examples" / "rules" / "sample_scene.toml"
UNREAL_TOML = ROOT / "engine_profiles" / "unreal-gbuffer.toml"
# Two of the three sample frames keep every CLI run short and still make a multi-frame run.
FRAMES = ("frame0000", "frame0012")


def copy_capture(dest: Path, frames: tuple[str, ...] = FRAMES) -> Path:
    """A folder-per-frame copy of the Unreal sample capture (real EXR and PNG files)."""
    dest.mkdir(parents=True)
    for frame in frames:
        shutil.copytree(GBUFFER / frame, dest / frame)
    return dest


def run(*args: str | Path) -> tuple[int, str, str]:
    """``gbuf ARGS`` in this process; returns exit code, stdout and stderr."""
    result = CliRunner().invoke(cli, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


# Runs several gbuf commands in one fresh interpreter (one start-up, one numba cache load)
# and prints each one's exit code, stdout and stderr as JSON.
_RUNNER = """
import json, sys
from click.testing import CliRunner
from gbuftools.cli import cli
results = []
for args in json.loads(sys.argv[1]):
    r = CliRunner().invoke(cli, args)
    results.append([r.exit_code, r.stdout, r.stderr])
print(json.dumps(results))
"""


def run_in_fresh_python(*commands: list[str | Path], pythonpath: Path | None = None,
                        env: dict[str, str] | None = None) -> list[tuple[int, str, str]]:
    """``gbuf`` commands in a new interpreter, for what a process decides once: the entry
    points on its ``sys.path``, its ``PYTHONHASHSEED``. Returns (code, stdout, stderr) each."""
    full = {**os.environ, **(env or {})}
    if pythonpath is not None:
        full["PYTHONPATH"] = os.pathsep.join(p for p in (str(pythonpath), full.get("PYTHONPATH", "")) if p)
    done = subprocess.run([sys.executable, "-c", _RUNNER, json.dumps([[str(a) for a in c] for c in commands])],
                          capture_output=True, text=True, env=full, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    return [(code, out, err) for code, out, err in json.loads(done.stdout)]


def assert_refused(code: int, out: str, err: str, *phrases: str) -> None:
    """Bad input: exit 3, a ``gbuf: error:`` line holding every phrase, no traceback."""
    assert code == ExitCode.BAD_INPUT, (code, out, err)
    assert err.startswith("gbuf: error: "), err
    for phrase in phrases:
        assert phrase in err, f"{phrase!r} not in: {err}"
    assert "Traceback" not in out + err


def edited_profile(dest: Path, replacements: dict[str, str], *, profile_id: str = "escape-test") -> Path:
    """A copy of the shipped Unreal profile under another id with exact text replacements.

    Each old text must occur in the profile, so a test cannot silently stop testing
    what it says when the shipped file changes.
    """
    text = UNREAL_TOML.read_text(encoding="utf-8")
    replacements = {'id = "unreal-gbuffer"': f'id = "{profile_id}"', **replacements}
    for old, new in replacements.items():
        assert text.count(old) == 1, f"{old!r} is not once in {UNREAL_TOML}: the test needs updating"
        text = text.replace(old, new)
    dest.write_text(text, encoding="utf-8")
    return dest


def tree_bytes(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative posix path → content)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
