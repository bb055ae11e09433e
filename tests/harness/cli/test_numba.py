"""numba's environment at every command's start (modules call compiled functions at import): a corrupt cache
folder is repaired with a warning line per function, and numba variables numba cannot use are one line, exit 2."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
"""The checkout the subprocesses import from."""
TINY = ("from ibr.jit import jit\n\n\n@jit\ndef add(a, b):\n    return a + b\n\n\n"
        "@jit\ndef mul(a, b):\n    return a * b\n")
"""A module of two compiled functions."""
CALL_TINY = "import tiny; print(tiny.add(2, 3), tiny.mul(2, 3))"


LOAD_FLIP = "import harness.score.flip; from harness.cli import main; main(['run', '--help'])"
"""A process that loads FLIP's compiled functions and then starts a command (``run --help``)."""


def _python(*argv: str, cache: Path, tiny: Path, **env: str) -> subprocess.CompletedProcess:
    """``python argv...`` in the checkout, with numba's cache folder ``cache`` and the module ``tiny`` importable."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(tiny), **env}
    return subprocess.run([sys.executable, *argv], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """The folder of ``tiny.py`` (`TINY`)."""
    folder = tmp_path_factory.mktemp("tiny")
    (folder / "tiny.py").write_text(TINY)
    return folder


@pytest.fixture(scope="module")
def filled(tmp_path_factory, tiny) -> Path:
    """A numba cache folder that every command's start and ``tiny``'s two functions have filled."""
    cache = tmp_path_factory.mktemp("filled") / "numba"
    assert _python("-m", "harness.cli", "run", "--help", cache=cache, tiny=tiny).returncode == 0
    assert _python("-c", LOAD_FLIP, cache=cache, tiny=tiny).returncode == 0
    assert _python("-c", CALL_TINY, cache=cache, tiny=tiny).stdout.split() == ["5", "6"]
    return cache


def _files(cache: Path, function: str) -> tuple[Path, Path]:
    """The index file and the one code file of ``function`` ('module.name') in ``cache``."""
    index, = cache.glob(f"*/{function}-*.nbi")
    code, = index.parent.glob(index.name[:-len(".nbi")] + ".*.nbc")
    return index, code


def _warnings(stderr: str) -> list[str]:
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert all("JitCacheWarning: numba's cache of" in line for line in lines), stderr
    return lines


def test_a_corrupt_numba_cache_is_removed_and_compiled_again(filled, tiny, tmp_path):
    cache = tmp_path / "numba"
    shutil.copytree(filled, cache)
    damaged = {("flip._xyz_over_white", 0): b"garbage\n", ("flip._hunt_lab_kernel", 1): None,
               ("tiny.add", 0): None, ("tiny.mul", 1): b"\x80\x04garbage"}  # None: the file cut in half
    for (function, which), data in damaged.items():
        f = _files(cache, function)[which]
        f.write_bytes(f.read_bytes()[:f.stat().st_size // 2] if data is None else data)
    # Loading the scoring metrics compiles FLIP's two functions (its module runs them at import), as a run does.
    help = _python("-c", LOAD_FLIP, cache=cache, tiny=tiny)
    assert help.returncode == 0 and "usage: ibr-harness run" in help.stdout
    lines = _warnings(help.stderr)
    assert len(lines) == 2 and all(str(cache) in line and "compiling again" in line for line in lines), help.stderr
    call = _python("-c", CALL_TINY, cache=cache, tiny=tiny)
    assert call.returncode == 0 and call.stdout.split() == ["5", "6"] and len(_warnings(call.stderr)) == 2
    # Compiled again and stored afresh: the next start reads them without a word.
    again = _python("-c", "import harness.score.flip; " + CALL_TINY, cache=cache, tiny=tiny)
    assert again.returncode == 0 and again.stdout.split() == ["5", "6"] and again.stderr == ""


def test_a_cache_file_that_is_a_link_is_removed_and_not_what_it_points_to(filled, tiny, tmp_path):
    cache = tmp_path / "numba"
    shutil.copytree(filled, cache)
    outside = tmp_path / "outside.nbi"
    outside.write_bytes(b"garbage")
    index, _ = _files(cache, "tiny.add")
    index.unlink()
    index.symlink_to(outside)
    call = _python("-c", CALL_TINY, cache=cache, tiny=tiny)
    assert call.returncode == 0 and call.stdout.split() == ["5", "6"] and len(_warnings(call.stderr)) == 1
    assert outside.read_bytes() == b"garbage" and not index.is_symlink()


@pytest.mark.parametrize("variable, value", [("NUMBA_NUM_THREADS", "0"), ("NUMBA_NUM_THREADS", "-2"),
                                             ("NUMBA_NUM_THREADS", "abc"), ("NUMBA_OPT", "fast")])
def test_a_numba_variable_numba_cannot_use_is_one_line_exit_2(variable, value, filled, tiny):
    run = _python("-m", "harness.cli", "run", "--help", cache=filled, tiny=tiny, **{variable: value})
    assert run.returncode == 2 and run.stdout == "", run.stderr
    assert run.stderr.count("\n") == 1 and f"ibr-harness: error: ${variable} is {value!r}" in run.stderr, run.stderr
    assert "unset it" in run.stderr
