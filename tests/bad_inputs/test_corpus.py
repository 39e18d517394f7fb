"""Every case of the bad-input corpus through the gbuf CLI: exit code, message, no traceback.

A broken frame of a multi-frame run is checked twice: without ``--fail-fast`` the run exits 5,
names the frame and still scores (evaluate) or writes (decode) the other frames; with it the
run exits 3 with the same message (that it then writes nothing is the case
frames/decode_fail_fast_writes_nothing, a known bug). Inputs that are valid data exit 0, and
where a case says so their results equal those of the unbroken sample capture. Cases marked
xfail are bugs in files this corpus does not own; each reason says what is wrong.
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from gbuftools.cli import ExitCode, cli
from gbuftools.errors import GbufWarning
from tests.bad_inputs.corpus import CASES, FRAMES, SKIP, VIZ_FRAMES, XFAIL, Run, Space

COUNTS = {"cases": 0, "runs": 0}


def _params() -> list[Any]:
    out = []
    for name in CASES:
        marks = [pytest.mark.xfail(strict=True, reason=XFAIL[name])] if name in XFAIL else []
        out.append(pytest.param(name, marks=marks, id=name))
    return out


def _invoke(args: list[str]) -> tuple[int, str, str]:
    # The suite turns warnings into errors; a run of gbuf shows them as log lines instead.
    with warnings.catch_warnings():
        warnings.simplefilter("always", GbufWarning)
        # The CLI's logging.captureWarnings(True) is a no-op once an earlier run in this
        # process turned it on; reset it so that every run shows its warnings on stderr.
        logging.captureWarnings(False)
        result = CliRunner().invoke(cli, args)
        logging.captureWarnings(False)
    COUNTS["runs"] += 1
    return result.exit_code, result.stdout, result.stderr


def _scores(stdout: str) -> dict[str, Any]:
    """What a report says about the pixels, without timings and paths."""
    doc = json.loads(stdout)
    return {"confusion": doc["confusion"], "boundary": doc["boundary"],
            "frames": [(f["frame"], f["confusion"]) for f in doc["frames"]],
            "failed": doc["failed_frames"]}


def _check(run: Run) -> None:
    code, out, err = _invoke(run.args)
    shown = f"exit {code}\nstdout: {out[-2000:]}\nstderr: {err[-3000:]}"
    assert code == run.code, shown
    assert "Traceback" not in out + err, shown
    assert "internal error" not in err, shown
    for phrase in run.phrases:
        assert phrase in err, f"{phrase!r} not on stderr:\n{shown}"
    for phrase in run.absent:
        assert phrase not in err, f"{phrase!r} on stderr:\n{shown}"
    for phrase in run.stdout:
        assert phrase in out, f"{phrase!r} not on stdout:\n{shown}"
    if run.code == ExitCode.BAD_INPUT:
        assert err.startswith("gbuf: error: "), shown
        assert out == "", shown
    if run.frame is not None:
        assert run.code == ExitCode.FRAMES_FAILED
        others = [f for f in (VIZ_FRAMES if run.frame in VIZ_FRAMES else FRAMES) if f != run.frame]
        if run.out is not None:  # decode: the other frames were written, the bad one not
            written = sorted(p.name for p in run.out.iterdir() if p.suffix == ".exr")
            assert written == sorted(f"{f}.exr" for f in others), shown
        else:  # evaluate: the other frames were scored, the bad one listed as failed
            assert "1 frame(s) failed" in out and "2 frame(s)" in out, shown
            for frame in others:
                assert frame in out, shown
    if run.leaves is not None:
        folder, expected = run.leaves
        left = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))
        assert left == sorted(expected), f"the run left {left} in {folder}"
    if run.same_as is not None:
        base_code, base_out, base_err = _invoke(run.same_as)
        assert base_code == ExitCode.OK, base_err
        assert _scores(out) == _scores(base_out)


@pytest.mark.parametrize("name", _params())
def test_corpus_case(name: str, tmp_path: Path) -> None:
    if name in SKIP and (why := SKIP[name]()):
        pytest.skip(why)
    runs = CASES[name](Space(tmp_path))
    assert runs, name
    COUNTS["cases"] += 1
    for run in runs:
        _check(run)
