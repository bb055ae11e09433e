"""Running ``ibr-harness`` in the test process, as the command-line tests do, and interrupting it in another."""
from __future__ import annotations

import signal
import subprocess

from harness.cli import main


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of ``ibr-harness argv...`` (arguments turned into strings)."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def interrupt(proc: subprocess.Popen, *, again_s: float = 5.0, times: int = 4) -> None:
    """Press Ctrl-C on ``proc`` (SIGINT), and again every ``again_s`` seconds while it still runs, as a user
    would: Mitsuba's integrator takes SIGINT itself while it renders ("Received interrupt signal, winding
    down.."), and one that lands as a render ends can be used up there without a KeyboardInterrupt (seen in CI:
    the run went on to exit 0). An interrupt that is taken ends a run within about 2 s here, so ``again_s`` is
    well above that: a second Ctrl-C during the clean-up would end it by the signal instead (exit -2)."""
    for _ in range(times):
        if proc.poll() is not None:
            return
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=again_s)
            return
        except subprocess.TimeoutExpired:
            pass
