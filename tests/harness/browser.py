"""Headless Chromium for the report tests: a page's screenshot, or its DOM once its scripts have run.

`make setup` installs Debian's ``chromium``; `CHROMIUM` is None where it is missing (the tests skip, naming it).
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import matplotlib.image
import numpy as np

CHROMIUM = shutil.which("chromium")
"""The chromium binary, or None."""
MISSING = "needs chromium (make setup installs it; or apt-get install chromium)"
"""The skip reason where `CHROMIUM` is None."""
_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
          "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars")


def _run(url: str, profile: Path, *flags: str) -> subprocess.CompletedProcess:
    cmd = [CHROMIUM, *_FLAGS, f"--user-data-dir={profile}", *flags, url]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def screenshot(page: Path, shot: Path, *, width: int, height: int, query: str = "") -> np.ndarray:
    """The page (``query``: appended to its URL, e.g. ``?v=50``) drawn in a ``width`` x ``height`` window,
    once its scripts ran: RGB in [0, 1], (height, width, 3); the PNG stays at ``shot``."""
    proc = _run(page.resolve().as_uri() + query, shot.parent / "profile", f"--screenshot={shot}", f"--window-size={width},{height}",
                "--virtual-time-budget=5000")
    assert shot.exists(), f"chromium wrote no screenshot (rc {proc.returncode}): {proc.stderr[-2000:]}"
    return matplotlib.image.imread(shot)[..., :3]


def dom_after_scripts(page: Path, profile: Path, *, width: int = 1200, height: int = 900) -> str:
    """The page's DOM (serialized) once its scripts and their timers ran, in a ``width`` x ``height`` window."""
    proc = _run(page.resolve().as_uri(), profile, "--dump-dom", "--virtual-time-budget=5000", f"--window-size={width},{height}")
    assert proc.returncode == 0 and proc.stdout, f"chromium failed (rc {proc.returncode}): {proc.stderr[-2000:]}"
    return proc.stdout
