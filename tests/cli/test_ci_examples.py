"""The example CI workflows in examples/ci run as written: their gbuf steps pass and fail as they should."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
CI = ROOT / "examples" / "ci"
pytestmark = pytest.mark.slow


def _env(tmp_path: Path, rules: str) -> dict[str, str]:
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
            "CAPTURES": str(ROOT / "sample_dumps" / "unreal-gbuffer"), "PROFILE": "unreal-gbuffer",
            "RULES": str(ROOT / "examples" / "rules" / rules), "HOME": str(tmp_path)}


def _baseline(tmp_path: Path) -> None:
    """A baseline report made with the hand-tuned rules (mean IoU 0.9714)."""
    subprocess.run([Path(sys.executable).parent / "gbuf", "evaluate", str(ROOT / "sample_dumps" / "unreal-gbuffer"),
                    "-p", "unreal-gbuffer", "-r", str(ROOT / "examples" / "rules" / "sample_scene.toml"),
                    "-o", str(tmp_path / "baseline.json")], check=True, capture_output=True)


def _github_script() -> str:
    job = yaml.safe_load((CI / "github-actions.yml").read_text())["jobs"]["gbuf"]
    steps = [s["run"] for s in job["steps"] if "run" in s and "gbuf " in s["run"]]
    assert len(steps) == 2  # evaluate, then compare
    # Steps run one after the other; the job fails when a step does.
    return "\n".join(["status=0", *(f"{s.strip()} || status=$?" for s in steps), "exit $status"])


def _gitlab_script() -> str:
    job = yaml.safe_load((CI / "gitlab-ci.yml").read_text())["gbuf-regression"]
    return "\n".join(line for line in job["script"] if not line.startswith("pip install"))


@pytest.mark.parametrize("script", [_github_script, _gitlab_script], ids=["github", "gitlab"])
@pytest.mark.parametrize(("rules", "expected"), [("sample_scene.toml", 0), ("cross_engine_roughness.toml", 1)])
def test_example_workflow_gates(script, rules: str, expected: int, tmp_path: Path) -> None:
    _baseline(tmp_path)
    done = subprocess.run(["bash", "-c", script()], cwd=tmp_path, env=_env(tmp_path, rules),
                          capture_output=True, text=True)
    assert done.returncode == expected, done.stdout + done.stderr
    for name in ("candidate.json", "report.html", "evaluate.xml", "compare.xml"):
        assert (tmp_path / name).stat().st_size > 0, name
    if expected:
        # The roughness-only rules lose 0.027 of mean IoU against the baseline.
        assert "FAIL  max-drop   mean_iou" in done.stdout
