"""A run ended by a signal says so once: no finaliser traceback from what the signal cut half-way."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

# A command whose run is interrupted while an object is half-built: its finaliser fails when the
# interrupted frame is freed, as llvmlite's PassBuilder did when SIGINT landed while numba compiled
# (the kill test's seed 66051). A gbuf run ends the same way, through exit_on_signal.
SCRIPT = textwrap.dedent("""
    import os, signal, click
    from gbuftools.cli import _Group, ExitCode
    from gbuftools.cli._options import exit_on_signal

    class HalfBuilt:
        def __init__(self):
            os.kill(os.getpid(), signal.{sig})
            self.handle = 1

        def __del__(self):
            del self.handle

    @click.group(cls=_Group)
    def cli():
        pass

    @cli.command()
    @click.pass_context
    def run(ctx):
        with exit_on_signal(ctx):
            HalfBuilt()

    @cli.command()
    def load():
        # Before a run's own handler is in place (a command still importing): Ctrl-C is a KeyboardInterrupt.
        HalfBuilt()

    cli(["{command}"], prog_name="gbuf")
""")


@pytest.mark.parametrize(("command", "sig", "said"), [("run", "SIGINT", "interrupted by SIGINT"),
                                                       ("run", "SIGTERM", "interrupted by SIGTERM"),
                                                       ("load", "SIGINT", "gbuf: interrupted")])
def test_an_interrupted_run_prints_no_finaliser_traceback(command: str, sig: str, said: str) -> None:
    done = subprocess.run([sys.executable, "-c", SCRIPT.format(sig=sig, command=command)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == {"SIGINT": 130, "SIGTERM": 143}[sig], done.stderr
    assert said in done.stderr
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr, done.stderr
