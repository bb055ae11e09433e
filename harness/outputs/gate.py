"""The regression gate: a run's metrics against a committed baseline.

``ibr-harness check`` exits 0 when the run is comparable with the baseline and no metric worsened
past its tolerance, and 1 only when it is comparable and worse (a regression). Everything else is
bad input (`UserError`, exit 2), because a run that is not comparable proves nothing either way:

- a malformed or empty baseline (`parse_baseline`: checked whole, before any rendering);
- a baseline of another scene, path or scene content (`check_identity`);
- a baseline strategy this run leaves out (`check_strategies`: include it in ``--strategies``);
- other settings (`SETTINGS`, the GL renderer included: another driver rasterizes other pixels),
  found after the run, where the run's own settings are known (`check_settings`); a baseline older than
  a setting (`ADDED_SETTINGS`: ``supersample``) was made as runs without it were (one sample per pixel);
- a negative or non-finite tolerance (`Tolerances`) or an output path that cannot be written.

Strategies this run adds beyond the baseline's are not checked: the baseline has nothing to hold
them to. A metric that is null in the baseline (undefined there, with a ``<metric>_reason``) is not
checked either; one that is defined in the baseline but undefined in the run fails.
"""
from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Iterable, Mapping, Sequence

from harness.errors import UserError
from ibr.atomic import write_text_atomic


@dataclass(frozen=True)
class Tolerances:
    """How far each metric may worsen before the gate fails (improvements always pass)."""

    psnr_db: float = field(default=0.5, metadata={"option": "--tolerance-db", "help": "allowed PSNR drop in dB"})
    """PSNR may fall by this many dB."""
    ssim: float = field(default=0.005, metadata={"option": "--tolerance-ssim", "help": "allowed SSIM drop"})
    """SSIM may fall by this much."""
    flip: float = field(default=0.005, metadata={"option": "--tolerance-flip", "help": "allowed FLIP rise"})
    """FLIP may rise by this much."""
    tear_coverage: float = field(default=0.002, metadata={
        "option": "--tolerance-tears", "help": "allowed rise of tear coverage, a fraction of the geometry pixels"})
    """Tear coverage may rise by this fraction of the geometry pixels."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                option = f.metadata["option"]
                raise UserError(f"{option} must be a finite number >= 0, got {v!r}; pass e.g. {option} {f.default:g}")


@dataclass(frozen=True)
class Finding:
    """One comparison of the gate."""

    strategy: str
    """Strategy name."""
    metric: str
    """Metric name."""
    baseline: float
    """Baseline value."""
    current: float | None
    """This run's value (None: undefined in this run)."""
    passed: bool
    """Whether it is within tolerance."""
    note: str = ""
    """Why it failed."""


@dataclass(frozen=True)
class BaselineMetric:
    """One metric of one strategy in a baseline."""

    value: float | None
    """The baseline's mean, or None where it was undefined."""
    reason: str = ""
    """Why it is undefined ('' when it is defined)."""


@dataclass(frozen=True)
class Baseline:
    """A validated baseline: what it was measured on, and the numbers a run is held to."""

    source: str
    """The file it was read from, for messages."""
    scene: str
    """Scene name."""
    path: str
    """Camera path name."""
    scene_hash: str
    """Content hash of the scene's files."""
    settings: Mapping[str, object]
    """Each of `SETTINGS` (resolution as a tuple)."""
    strategies: Mapping[str, Mapping[str, BaselineMetric]]
    """Per strategy, each checked metric (`METRICS`)."""


METRICS = (("psnr", -1, "psnr_db"), ("ssim", -1, "ssim"), ("flip", +1, "flip"), ("tear_coverage", +1, "tear_coverage"))
"""Checked metrics: (name, +1 if higher is worse else -1, `Tolerances` field)."""
IDENTITY = ("scene", "path", "scene_hash")
"""What the numbers are of: a baseline of anything else is the wrong file."""
SETTINGS = ("variant", "gl_renderer", "resolution", "spp", "face_resolution", "frames", "triangulation", "supersample")
"""How the numbers were made: a run with other settings is not comparable."""
_SET_BY = {"variant": "set by --variant", "gl_renderer": "this machine's OpenGL driver",
           "resolution": "set by the scene's path", "spp": "set by --spp",
           "face_resolution": "set by --face-resolution", "frames": "set by the scene's path",
           "triangulation": "set by --method and --max-error", "supersample": "set by --supersample"}
"""Where each of `SETTINGS` comes from in a run, for the message that says how to match it."""
ADDED_SETTINGS = {"supersample": 1}
"""Settings added after baselines were committed, and what a document without one was made with."""

_FIX = "fix it or rewrite it with --update-baseline"


def _text(v) -> bool:
    return isinstance(v, str) and v != ""


def _count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


def _this_format(v) -> bool:
    from harness.outputs.store import FORMAT  # imported late: the parser imports this module on every command

    return type(v) is int and v == FORMAT


_TOP = {"format": (_this_format, "the format this version writes"),
        **{k: (_text, "a non-empty string") for k in ("scene", "path", "scene_hash", "variant", "gl_renderer",
                                                      "triangulation")},
        **{k: (_count, "a positive integer") for k in ("spp", "face_resolution", "frames", "supersample")},
        "resolution": (lambda v: isinstance(v, list) and len(v) == 2 and all(map(_count, v)),
                       "[width, height], positive integers")}
"""Top-level keys of a baseline, required but for `ADDED_SETTINGS`'s: (validity test, what is expected)."""


def _shown(v) -> str:
    return json.dumps(v)[:60]


def _metric(entry: dict, where: str, metric: str, source: str) -> BaselineMetric:
    key = f"{where}.{metric}"
    if metric not in entry:
        raise UserError(f"baseline {source}: '{key}' is missing (a number, or null with '{metric}_reason'); {_FIX}")
    v = entry[metric]
    if v is None:
        reason = entry.get(f"{metric}_reason", "undefined in the baseline")
        if not isinstance(reason, str):
            raise UserError(f"baseline {source}: '{key}_reason' must be a string, got {_shown(reason)}; {_FIX}")
        return BaselineMetric(value=None, reason=reason)
    try:
        x = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan
    except OverflowError:  # an integer literal beyond float range
        x = math.inf
    if not math.isfinite(x):
        raise UserError(f"baseline {source}: '{key}' must be a finite number or null, got {_shown(v)}; {_FIX}")
    return BaselineMetric(value=x)


def parse_baseline(doc: Mapping, source: str) -> Baseline:
    """Validate a whole baseline document (``source`` names it in messages); UserError on the first fault.

    Parameters
    ----------
    doc : Mapping
        A baseline as `harness.outputs.store.to_document` writes it (``per_frame=False``).
    source : str
        Where it came from, e.g. its file name.

    Returns
    -------
    Baseline
        Its identity, settings and numbers; every checked metric a finite float or None.
    """
    if not isinstance(doc, Mapping) or not isinstance(doc.get("strategies"), Mapping):
        raise UserError(f"baseline {source} has no 'strategies' table; rewrite it with --update-baseline")
    for key, (valid, expected) in _TOP.items():
        if key not in doc and key in ADDED_SETTINGS:
            continue
        if key not in doc:
            raise UserError(f"baseline {source} has no '{key}'; rewrite it with --update-baseline")
        if not valid(doc[key]):
            raise UserError(f"baseline {source}: '{key}' must be {expected}, got {_shown(doc[key])}; {_FIX}")
    if not doc["strategies"]:
        raise UserError(f"baseline {source} has no strategies, so any run would pass it; "
                        "rewrite it with --update-baseline")
    strategies = {}
    for name, entry in doc["strategies"].items():
        where = f"strategies.{name}"
        if not isinstance(entry, Mapping):
            raise UserError(f"baseline {source}: '{where}' must be a table of metrics, got {_shown(entry)}; {_FIX}")
        metrics = {m: _metric(entry, where, m, source) for m, _, _ in METRICS}
        if all(m.value is None for m in metrics.values()):
            raise UserError(f"baseline {source}: '{where}' has no numeric metric, so it holds the run to nothing; "
                            "rewrite it with --update-baseline")
        strategies[name] = MappingProxyType(metrics)
    settings = {k: tuple(doc[k]) if k == "resolution" else doc.get(k, ADDED_SETTINGS.get(k)) for k in SETTINGS}
    return Baseline(source=source, scene=doc["scene"], path=doc["path"], scene_hash=doc["scene_hash"],
                    settings=MappingProxyType(settings), strategies=MappingProxyType(strategies))


def load_baseline(path: Path) -> Baseline:
    """The validated baseline in ``path``; UserError naming the file and the key at fault."""
    from harness.outputs.store import read_json

    return parse_baseline(read_json(path, "baseline"), str(path))


def check_identity(baseline: Baseline, *, scene: str, path: str, scene_hash: str) -> None:
    """UserError unless the baseline was measured on this scene, path and scene content."""
    run = {"scene": scene, "path": path, "scene_hash": scene_hash}
    shown = lambda k, v: repr(v[:12] + "...") if k == "scene_hash" and isinstance(v, str) else repr(v)
    differ = [f"{k} {shown(k, getattr(baseline, k))} (this run {shown(k, run[k])})"
              for k in IDENTITY if getattr(baseline, k) != run[k]]
    if differ:
        raise UserError(f"baseline {baseline.source} is of another scene, path or scene content: {', '.join(differ)}; "
                        f"pass the baseline of {scene}/{path} or rerun with --update-baseline to rewrite it")


def check_strategies(baseline: Baseline, run: Iterable[str]) -> None:
    """UserError unless this run scores every strategy of the baseline."""
    have = set(run)
    missing = [s for s in baseline.strategies if s not in have]
    if missing:
        raise UserError(f"baseline {baseline.source} holds strategies this run leaves out: {', '.join(missing)}; "
                        "include them in --strategies (or leave --strategies out to run all)")


def check_settings(baseline: Baseline, current: Mapping) -> None:
    """UserError listing every setting in which the run (a metrics document) differs from the baseline."""
    run = {k: tuple(v) if isinstance(v := current.get(k, ADDED_SETTINGS.get(k)), list) else v for k in SETTINGS}
    differ = [f"{k} {baseline.settings[k]!r} (this run {run[k]!r}, {_SET_BY[k]})"
              for k in SETTINGS if baseline.settings[k] != run[k]]
    if differ:
        raise UserError(f"baseline {baseline.source} was made with other settings, so the numbers are not "
                        f"comparable: {', '.join(differ)}; rerun with the baseline's settings, pass a baseline made "
                        "with these, or rewrite it with --update-baseline")


def compare(baseline: Baseline | Mapping, current: Mapping, tolerances: Tolerances = Tolerances()) -> list[Finding]:
    """Every check of ``current`` (a metrics document) against ``baseline``; failures have passed=False.

    Raises UserError instead when the two are not comparable (see the module docstring), so a
    returned failure always means "comparable, and worse".
    """
    if not isinstance(baseline, Baseline):
        baseline = parse_baseline(baseline, "(document)")
    check_identity(baseline, scene=current.get("scene"), path=current.get("path"),
                   scene_hash=current.get("scene_hash"))
    check_strategies(baseline, current["strategies"])
    check_settings(baseline, current)
    out = []
    for name, metrics in baseline.strategies.items():
        c = current["strategies"][name]
        for metric, sign, tol_name in METRICS:
            bv, cv = metrics[metric].value, c.get(metric)
            if bv is None:
                continue  # undefined in the baseline: nothing to hold the run to
            if cv is None:
                out.append(Finding(strategy=name, metric=metric, baseline=bv, current=None, passed=False,
                                   note=c.get(f"{metric}_reason", "undefined")))
                continue
            worse, tol = (cv - bv) * sign, getattr(tolerances, tol_name)
            out.append(Finding(strategy=name, metric=metric, baseline=bv, current=cv, passed=worse <= tol,
                               note="" if worse <= tol else f"worse by {abs(cv - bv):.4g} (tolerance {tol:g})"))
    return out


def findings_table(findings: Sequence[Finding], *, failures_only: bool = True) -> str:
    """A plain-text table of the findings."""
    rows = [f for f in findings if not (failures_only and f.passed)]
    if not rows:
        return "all checks passed"
    fmt = lambda v: f"{v:.4f}" if isinstance(v, float) else str(v)
    lines = [f"{'strategy':<20} {'metric':<15} {'baseline':>12} {'current':>12}  note"]
    for f in rows:
        lines.append(f"{f.strategy:<20} {f.metric:<15} {fmt(f.baseline):>12} {fmt(f.current):>12}  "
                     f"{'ok' if f.passed else f.note}")
    return "\n".join(lines)


@dataclass(frozen=True)
class Verdict:
    """The gate's outcome for one comparable run."""

    scene: str
    """Scene name."""
    path: str
    """Camera path name."""
    baseline: str
    """The baseline file."""
    tolerances: Tolerances
    """The tolerances applied."""
    findings: tuple[Finding, ...]
    """Every check, in baseline order."""

    @property
    def failed(self) -> tuple[Finding, ...]:
        """The findings out of tolerance."""
        return tuple(f for f in self.findings if not f.passed)

    @property
    def passed(self) -> bool:
        """Whether every check passed (exit status 0)."""
        return not self.failed

    def summary(self) -> str:
        """The one-line summary ``check`` prints."""
        n = len(self.findings)
        return f"{self.scene}/{self.path}: {n - len(self.failed)} of {n} checks passed against {self.baseline}"


VERDICT_FORMAT = 1
"""Version of the ``check --json`` document."""


def verdict_document(v: Verdict) -> dict:
    """The verdict as a JSON document (what ``check --json`` writes)."""
    return {"format": VERDICT_FORMAT, "scene": v.scene, "path": v.path, "baseline": v.baseline,
            "tolerances": asdict(v.tolerances), "passed": v.passed,
            "counts": {"checks": len(v.findings), "passed": len(v.findings) - len(v.failed),
                       "failed": len(v.failed)},
            "findings": [asdict(f) for f in v.findings]}


_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")


def _x(v) -> str:
    # ElementTree escapes markup but writes characters XML 1.0 forbids (names come from user files).
    return _NOT_XML.sub("?", str(v))


def junit_xml(v: Verdict) -> str:
    """The verdict as JUnit XML: one testsuite, one testcase per finding (classname strategy, name metric)."""
    counts = {"tests": str(len(v.findings)), "failures": str(len(v.failed)), "errors": "0", "skipped": "0"}
    root = ET.Element("testsuites", name="ibr-harness check", **counts)
    suite = ET.SubElement(root, "testsuite", name=_x(f"ibr-harness check {v.scene}/{v.path}"), **counts)
    props = ET.SubElement(suite, "properties")
    ET.SubElement(props, "property", name="baseline", value=_x(v.baseline))
    for name, tol in asdict(v.tolerances).items():
        ET.SubElement(props, "property", name=f"tolerance_{name}", value=f"{tol:g}")
    for f in v.findings:
        case = ET.SubElement(suite, "testcase", classname=_x(f.strategy), name=_x(f.metric))
        if not f.passed:
            failure = ET.SubElement(case, "failure", message=_x(f.note), type="regression")
            failure.text = _x(f"{f.strategy} {f.metric}: baseline {f.baseline}, this run {f.current}; {f.note}")
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def write_verdict(v: Verdict, *, json_path: Path | None = None, junit_path: Path | None = None) -> None:
    """Write the verdict atomically as JSON and/or JUnit XML (None: not that one)."""
    from harness.outputs.store import write_json

    if json_path is not None:
        write_json(json_path, verdict_document(v))
    if junit_path is not None:
        write_text_atomic(junit_path, junit_xml(v))
