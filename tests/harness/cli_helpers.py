"""Running ``ibr-harness`` in the test process, as the command-line tests do."""
from __future__ import annotations

from harness.cli import main


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of ``ibr-harness argv...`` (arguments turned into strings)."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err
