"""What machine a run ran on, beyond the GL renderer (`ibr.gl.renderer_name`) and the Mitsuba variant, and which
checkout."""
from __future__ import annotations

import platform
import subprocess
from pathlib import Path

from harness import REPO_ROOT


def cpu_name() -> str:
    """The CPU model (``/proc/cpuinfo``'s ``model name``, else what `platform` knows of it)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> str | None:
    """The checkout's HEAD commit; None outside a git checkout."""
    try:
        r = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                           timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None if r.returncode == 0 else None
