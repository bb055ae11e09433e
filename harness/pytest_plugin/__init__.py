"""Stage 11, the regression gate in a user's own pytest suite: a pytest plugin (entry point ``pytest11``).

    def test_stonehenge_holds(ibr_check):
        ibr_check("stonehenge", "short", baseline="reports/baselines/stonehenge-short.json", tolerance_db=0.3)

`ibr_check` runs ``ibr-harness check`` in the test's own process through the command line's `harness.cli.main`,
so its exit statuses keep their meaning: 0 passes, 1 (comparable, and worse) fails the test with check's table, 2
(bad input, not comparable) fails it with check's one line. ``--ibr-update-baselines`` runs every check with
``--update-baseline`` (the baseline is written and the test passes); ``--ibr-report-dir DIR`` is where each
check's verdict JSON (and ``check.html``, where check writes one) goes, by default a folder under pytest's
base temporary folder. Each path is also a property of the test's report (JUnit XML ``<property>``).

Only pytest imports this module (the harness never does); the harness is imported when a check runs, so a
suite that loads the plugin and never asks for the fixture pays nothing for it.
"""
from __future__ import annotations

import contextlib
import io
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import pytest

__all__ = ["IbrCheckResult", "ibr_check", "ibr_report_dir", "pytest_addoption", "tolerance_keywords"]

VERDICT_FILE = "verdict.json"
"""The name of each check's verdict JSON (``check --json``) in its report folder."""
HTML_FILE = "check.html"
"""The page ``check --out DIR`` writes, where this ``check`` writes one."""
MANAGED_OPTIONS = ("--baseline", "--update-baseline", "--json", "--out")
"""The check options `ibr_check` sets itself (its ``baseline``, the update flag, the report folder)."""
PROPERTY_PREFIX = "ibr_check"
"""Prefix of the report properties a check attaches (``ibr_check_json``, ``ibr_check_html``, ``ibr_check_baseline``)."""


@dataclass(frozen=True)
class IbrCheckResult:
    """What one `ibr_check` found; a regression or bad input fails the test instead of returning one."""

    verdict: str
    """``"pass"`` (comparable, and not worse) or ``"updated"`` (``--ibr-update-baselines``: the baseline written)."""
    summary: str
    """What check printed: the platform line, the table of failed checks and its summary line."""
    json_path: Path | None
    """The verdict JSON (``check --json``); None when updating, which compares nothing."""
    html_path: Path | None
    """``check.html``, where check wrote one into the report folder; else None."""
    baseline: Path
    """The baseline held to, or written."""


def pytest_addoption(parser) -> None:
    """``--ibr-update-baselines`` and ``--ibr-report-dir``."""
    group = parser.getgroup("ibr-harness", "ibr-harness regression gate (the ibr_check fixture)")
    group.addoption("--ibr-update-baselines", action="store_true", default=False,
                    help="run every ibr_check with --update-baseline: (re)write each baseline; the checks pass")
    group.addoption("--ibr-report-dir", default=None, metavar="DIR",
                    help="where ibr_check writes each check's verdict JSON and report (default: a folder under "
                         "pytest's base temporary folder)")


def tolerance_keywords() -> dict[str, str]:
    """`ibr_check`'s tolerance keywords, each to its ``check`` option: ``tolerance_db`` for ``--tolerance-db``,
    one per `harness.outputs.gate.Tolerances` field, and ``same_platform`` for ``--same-platform``."""
    from harness.outputs.gate import Tolerances

    options = [f.metadata["option"] for f in fields(Tolerances)] + ["--same-platform"]
    return {o.lstrip("-").replace("-", "_"): o for o in options}


@pytest.fixture(scope="session")
def ibr_report_dir(request, tmp_path_factory) -> Path:
    """The folder of every check's report folder: ``--ibr-report-dir`` (relative to where pytest was started),
    else a fresh one under pytest's base temporary folder."""
    given = request.config.getoption("ibr_report_dir")
    if given is None:
        return tmp_path_factory.mktemp("ibr-check")
    return (Path(request.config.invocation_params.dir) / given).absolute()


@pytest.fixture
def ibr_check(request, ibr_report_dir):
    """``ibr_check(scene, path=None, *, baseline, args=(), **tolerances) -> IbrCheckResult``: ``ibr-harness check``
    of ``scene`` (a built-in's name or a scene TOML) on camera ``path`` (None: its first) against ``baseline``.

    ``tolerances`` are check's tolerance options as keywords (`tolerance_keywords`: ``tolerance_db=0.3``,
    ``same_platform=True``; another keyword is a TypeError); ``args`` further check options as on its command
    line (``["--strategies", "mesh_layering", "--spp", "16"]``), but those in `MANAGED_OPTIONS`. A regression
    fails the test with check's table, bad input with check's one line; relative paths are relative to the
    folder pytest runs in, as on the command line.
    """
    update = bool(request.config.getoption("ibr_update_baselines"))
    calls = []

    def check(scene, path=None, *, baseline, args: Sequence[str] = (), **tolerances) -> IbrCheckResult:
        calls.append(scene)
        folder = ibr_report_dir / _folder_name(request.node.nodeid, scene, path, len(calls))
        argv = _argv(scene, path, baseline=baseline, args=args, tolerances=tolerances, folder=folder, update=update)
        folder.mkdir(parents=True, exist_ok=True)
        for stale in (VERDICT_FILE, HTML_FILE):  # an earlier session's, which this check may not rewrite
            (folder / stale).unlink(missing_ok=True)
        status, out, err = _run(argv)
        return _outcome(request.node, status, out, err, folder=folder, baseline=Path(baseline), update=update)

    return check


def _folder_name(nodeid: str, scene, path, k: int) -> str:
    """``<test>/<scene>-<path>`` (``-<k>`` for the k-th check of a test), in plain characters."""
    plain = lambda s: re.sub(r"[^A-Za-z0-9_.-]+", "_", str(s)).strip("._") or "_"
    name = f"{Path(str(scene)).stem}-{path or 'default'}" + (f"-{k}" if k > 1 else "")
    return f"{plain(nodeid)[-120:]}/{plain(name)}"


def _argv(scene, path, *, baseline, args: Sequence[str], tolerances: dict, folder: Path, update: bool) -> list[str]:
    """The ``ibr-harness`` command line of one check (TypeError for a keyword or an option it does not take)."""
    known = tolerance_keywords()
    unknown = sorted(set(tolerances) - set(known))
    if unknown:
        raise TypeError(f"ibr_check() got unexpected keyword argument(s) {', '.join(unknown)}; the tolerances it "
                        f"takes are {', '.join(known)}")
    if isinstance(args, (str, bytes)):
        raise TypeError("ibr_check(args=...) takes a list of command-line words, not one string")
    args = [str(a) for a in args]
    managed = sorted({a.split("=", 1)[0] for a in args} & set(MANAGED_OPTIONS))
    if managed:
        raise TypeError(f"ibr_check(args=...) may not hold {', '.join(managed)}: the fixture sets them (baseline=, "
                        f"--ibr-update-baselines, --ibr-report-dir)")
    argv = ["check", str(scene), "--baseline", str(baseline), *(["--path", str(path)] if path is not None else [])]
    if not {"-q", "--quiet", "--verbose"} & set(args) and not any(re.fullmatch(r"-v+", a) for a in args):
        argv.append("-q")  # no progress bars in a test's output
    for key, value in tolerances.items():
        if known[key] == "--same-platform":
            argv += [known[key]] if value else []
        else:
            argv.append(f"{known[key]}={value}")  # '=': a negative number is not taken for an option
    argv += ["--update-baseline"] if update else ["--json", str(folder / VERDICT_FILE)]
    if "--save-images" in args or not update:  # check.html, on a warning or failure; --save-images' images
        argv += ["--out", str(folder)]
    return argv + args


def _run(argv: list[str]) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of ``ibr-harness argv`` run in this process; both also printed, so pytest
    shows them with the test."""
    from harness.cli import main
    from ibr.strategies import registry_scope

    out, err = io.StringIO(), io.StringIO()
    # --plugin registers a plugin's strategies for the process's life, a command's; here one process runs every
    # check of a session, and a second check loading the same plugin would find its names taken.
    with registry_scope(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except SystemExit as e:  # argparse's own refusals (an option in args check does not take)
            status = e.code if isinstance(e.code, int) else 2
    sys.stdout.write(out.getvalue())
    sys.stderr.write(err.getvalue())
    return status, out.getvalue(), err.getvalue()


def _outcome(node, status: int, out: str, err: str, *, folder: Path, baseline: Path, update: bool) -> IbrCheckResult:
    """The result of a check that passed; the test failed (or interrupted) for any other exit status."""
    if status == 130:
        raise KeyboardInterrupt
    json_path = None if update or not (folder / VERDICT_FILE).is_file() else folder / VERDICT_FILE
    html_path = folder / HTML_FILE if (folder / HTML_FILE).is_file() else None
    found = {"json": json_path, "html": html_path, "baseline": baseline}
    # Properties first: a failing test's report carries them too, and that is where CI needs them.
    node.user_properties.extend((f"{PROPERTY_PREFIX}_{k}", str(v)) for k, v in found.items() if v is not None)
    if status == 1:
        where = "" if json_path is None else f"\nverdict: {json_path}"
        pytest.fail(f"ibr-harness check: a regression against {baseline}\n{out.strip()}{where}", pytrace=False)
    if status != 0:
        lines = [s for s in err.splitlines() if s.strip()]
        line = next((s for s in reversed(lines) if "error:" in s), lines[-1] if lines else f"exit status {status}")
        pytest.fail(line.strip(), pytrace=False)
    return IbrCheckResult(verdict="updated" if update else "pass", summary=out.strip(), json_path=json_path,
                          html_path=html_path, baseline=baseline)
