"""The regression gate: a run's metrics against a committed baseline.

``ibr-harness check`` exits 0 when the run is comparable with the baseline and no metric worsened
past its tolerance, and 1 only when it is comparable and worse (a regression). Everything else is
bad input (`UserError`, exit 2), because a run that is not comparable proves nothing either way:

- a malformed or empty baseline (`parse_baseline`: checked whole, before any rendering);
- a baseline of another scene, path or scene content (`check_identity`);
- a baseline strategy this run leaves out (`check_strategies`: include it in ``--strategies``);
- other settings (`SETTINGS`: what is measured), found after the run, where the run's own settings are
  known (`check_settings`); a baseline older than a setting (`ADDED_SETTINGS`: ``supersample``) was made as
  runs without it were (one sample per pixel);
- with ``--same-platform`` only, another platform (`check_platform`);
- a negative or non-finite tolerance (`Tolerances`) or an output path that cannot be written.

The platform (`PLATFORM`: Mitsuba variant, GL renderer, CPU) is recorded, not refused: another driver
rasterizes slightly other pixels, and the tolerances judge that like any other change. A baseline holds its primary
platform's numbers at the top level and, optionally, other platforms' in a ``platforms`` list of
``{variant, gl_renderer, cpu?, strategies}``; a run is held to its own platform's entry where the baseline
has one, else to the primary's (`match_platform`), and ``--update-baseline`` replaces only this
platform's numbers (`updated_document`).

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
class Platform:
    """Where numbers were made: each of `PLATFORM`."""

    variant: str
    """Mitsuba variant."""
    gl_renderer: str
    """OpenGL renderer string."""
    cpu: str | None
    """CPU model; None where not recorded (a document older than the field)."""

    def differ(self, other: Platform) -> tuple[str, ...]:
        """The fields in which the two differ; one recorded on one side only is not known to differ."""
        return tuple(k for k in PLATFORM
                     if None not in (mine := getattr(self, k), theirs := getattr(other, k)) and mine != theirs)

    def label(self) -> str:
        """E.g. ``llvmpipe (LLVM 15.0.6, 256 bits) / llvm_ad_rgb``, then the CPU where recorded."""
        return " / ".join(v for v in (self.gl_renderer, self.variant, self.cpu) if v is not None)


@dataclass(frozen=True)
class PlatformResults:
    """A baseline's numbers on one platform."""

    platform: Platform
    """Where they were made."""
    strategies: Mapping[str, Mapping[str, BaselineMetric]]
    """Per strategy, each checked metric (`METRICS`)."""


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
    platform: Platform
    """Where the top-level numbers were made: the primary platform."""
    strategies: Mapping[str, Mapping[str, BaselineMetric]]
    """Per strategy, each checked metric (`METRICS`), on the primary platform."""
    platforms: tuple[PlatformResults, ...]
    """Other platforms' numbers (the document's ``platforms``), in file order."""


METRICS = (("psnr", -1, "psnr_db"), ("ssim", -1, "ssim"), ("flip", +1, "flip"), ("tear_coverage", +1, "tear_coverage"))
"""Checked metrics: (name, +1 if higher is worse else -1, `Tolerances` field)."""
IDENTITY = ("scene", "path", "scene_hash")
"""What the numbers are of: a baseline of anything else is the wrong file."""
SETTINGS = ("resolution", "spp", "face_resolution", "frames", "triangulation", "supersample")
"""What was measured: a run with other settings is not comparable."""
PLATFORM = ("variant", "gl_renderer", "cpu")
"""Where it was measured: recorded and reported, the numbers compared with tolerances (`Platform`)."""
ADDED_PLATFORM = ("cpu",)
"""Platform fields added after baselines were committed: a document without one did not record it."""
_SET_BY = {"variant": "set by --variant", "gl_renderer": "this machine's OpenGL driver", "cpu": "this machine's CPU",
           "resolution": "set by the scene's path", "spp": "set by --spp",
           "face_resolution": "set by --face-resolution", "frames": "set by the scene's path",
           "triangulation": "set by --method and --max-error", "supersample": "set by --supersample"}
"""Where each of `SETTINGS` and `PLATFORM` comes from in a run, for the message that says how to match it."""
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
        **{k: (_text, "a non-empty string") for k in ("scene", "path", "scene_hash", *PLATFORM, "triangulation")},
        **{k: (_count, "a positive integer") for k in ("spp", "face_resolution", "frames", "supersample")},
        "resolution": (lambda v: isinstance(v, list) and len(v) == 2 and all(map(_count, v)),
                       "[width, height], positive integers")}
"""Top-level keys of a baseline, required but for `ADDED_SETTINGS`'s and `ADDED_PLATFORM`'s: (validity test, what
is expected)."""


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


def _strategy_table(table: Mapping, prefix: str, source: str) -> Mapping[str, Mapping[str, BaselineMetric]]:
    """A validated ``strategies`` table (``prefix``: where it is, e.g. ``platforms[0].``, for messages)."""
    if not table:
        within = f" in '{prefix}strategies'" if prefix else ""
        raise UserError(f"baseline {source} has no strategies{within}, so any run would pass it; "
                        "rewrite it with --update-baseline")
    strategies = {}
    for name, entry in table.items():
        where = f"{prefix}strategies.{name}"
        if not isinstance(entry, Mapping):
            raise UserError(f"baseline {source}: '{where}' must be a table of metrics, got {_shown(entry)}; {_FIX}")
        metrics = {m: _metric(entry, where, m, source) for m, _, _ in METRICS}
        if all(m.value is None for m in metrics.values()):
            raise UserError(f"baseline {source}: '{where}' has no numeric metric, so it holds the run to nothing; "
                            "rewrite it with --update-baseline")
        strategies[name] = MappingProxyType(metrics)
    return MappingProxyType(strategies)


def platform_of(doc: Mapping) -> Platform:
    """The `Platform` of a metrics document, a baseline's top level or one of its ``platforms``."""
    return Platform(**{k: doc.get(k) for k in PLATFORM})


def _platforms(doc: Mapping, source: str) -> tuple[PlatformResults, ...]:
    """A baseline's validated ``platforms`` list (none where it has none)."""
    entries = doc.get("platforms", [])
    if not isinstance(entries, list):
        raise UserError(f"baseline {source}: 'platforms' must be a list of {{variant, gl_renderer, cpu, strategies}}, "
                        f"got {_shown(entries)}; {_FIX}")
    out = []
    for k, entry in enumerate(entries):
        where = f"platforms[{k}]"
        if not isinstance(entry, Mapping) or not isinstance(entry.get("strategies"), Mapping):
            raise UserError(f"baseline {source}: '{where}' must be a table with a 'strategies' table, got "
                            f"{_shown(entry)}; {_FIX}")
        for key in PLATFORM:
            if not (_text(entry.get(key)) or key in ADDED_PLATFORM and key not in entry):
                raise UserError(f"baseline {source}: '{where}.{key}' must be a non-empty string, got "
                                f"{_shown(entry.get(key))}; {_FIX}")
        out.append(PlatformResults(platform=platform_of(entry),
                                   strategies=_strategy_table(entry["strategies"], f"{where}.", source)))
    return tuple(out)


def parse_baseline(doc: Mapping, source: str) -> Baseline:
    """Validate a whole baseline document (``source`` names it in messages); UserError on the first fault.

    Parameters
    ----------
    doc : Mapping
        A baseline as `harness.outputs.store.to_document` writes it (``per_frame=False``), with other platforms'
        numbers in an optional ``platforms`` list (`updated_document`).
    source : str
        Where it came from, e.g. its file name.

    Returns
    -------
    Baseline
        Its identity, settings, platforms and numbers; every checked metric a finite float or None.
    """
    if not isinstance(doc, Mapping) or not isinstance(doc.get("strategies"), Mapping):
        raise UserError(f"baseline {source} has no 'strategies' table; rewrite it with --update-baseline")
    for key, (valid, expected) in _TOP.items():
        if key not in doc and (key in ADDED_SETTINGS or key in ADDED_PLATFORM):
            continue
        if key not in doc:
            raise UserError(f"baseline {source} has no '{key}'; rewrite it with --update-baseline")
        if not valid(doc[key]):
            raise UserError(f"baseline {source}: '{key}' must be {expected}, got {_shown(doc[key])}; {_FIX}")
    strategies = _strategy_table(doc["strategies"], "", source)
    settings = {k: tuple(doc[k]) if k == "resolution" else doc.get(k, ADDED_SETTINGS.get(k)) for k in SETTINGS}
    return Baseline(source=source, scene=doc["scene"], path=doc["path"], scene_hash=doc["scene_hash"],
                    settings=MappingProxyType(settings), platform=platform_of(doc), strategies=strategies,
                    platforms=_platforms(doc, source))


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
    """UserError unless this run scores every strategy of the baseline, on any of its platforms (which one the run
    is held to is known only once it ran)."""
    have = set(run)
    every = dict.fromkeys(s for e in (baseline.strategies, *(p.strategies for p in baseline.platforms)) for s in e)
    missing = [s for s in every if s not in have]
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


@dataclass(frozen=True)
class PlatformMatch:
    """Which of a baseline's platforms a run is held to (`match_platform`)."""

    held_to: PlatformResults
    """The numbers compared with, and where they were made."""
    run: Platform
    """Where this run was made."""
    matched: bool
    """Whether the baseline holds numbers of this run's platform."""
    primary: bool
    """Whether they are the baseline's top-level numbers."""

    def line(self) -> str:
        """The line ``check`` prints: which platform the numbers compared came from."""
        if self.matched:
            entry = "" if self.primary else " (its entry for this platform)"
            return f"baseline made on this run's platform, {self.run.label()}{entry}"
        differ = self.held_to.platform.differ(self.run)
        verb = "differs" if len(differ) == 1 else "differ"
        return (f"baseline made on {self.held_to.platform.label()}; this run {self.run.label()}: numbers compared with "
                f"tolerances ({', '.join(differ)} {verb}; --update-baseline adds this platform's entry, "
                "--same-platform refuses it)")


def match_platform(baseline: Baseline, current: Mapping) -> PlatformMatch:
    """The baseline's numbers of the run's platform (``current``, a metrics document), else its primary ones."""
    run = platform_of(current)
    entries = (PlatformResults(platform=baseline.platform, strategies=baseline.strategies), *baseline.platforms)
    found = next((k for k, e in enumerate(entries) if not e.platform.differ(run)), None)
    return PlatformMatch(held_to=entries[found or 0], run=run, matched=found is not None, primary=found in (None, 0))


def check_platform(baseline: Baseline, match: PlatformMatch) -> None:
    """``--same-platform``: UserError naming each platform field of the run the baseline holds no numbers for."""
    if match.matched:
        return
    b, r = match.held_to.platform, match.run
    differ = [f"{k} {getattr(b, k)!r} (this run {getattr(r, k)!r}, {_SET_BY[k]})" for k in b.differ(r)]
    raise UserError(f"baseline {baseline.source} was made on another platform and --same-platform refuses it: "
                    f"{', '.join(differ)}; drop --same-platform to compare the numbers with tolerances, or add this "
                    "platform's entry with --update-baseline")


def compare(baseline: Baseline | Mapping, current: Mapping, tolerances: Tolerances = Tolerances(), *,
            same_platform: bool = False) -> list[Finding]:
    """Every check of ``current`` (a metrics document) against ``baseline``'s numbers of its platform
    (`match_platform`); failures have passed=False.

    Raises UserError instead when the two are not comparable (see the module docstring; ``same_platform``: a
    baseline without numbers of this platform is not either), so a returned failure always means "comparable,
    and worse".
    """
    if not isinstance(baseline, Baseline):
        baseline = parse_baseline(baseline, "(document)")
    check_identity(baseline, scene=current.get("scene"), path=current.get("path"),
                   scene_hash=current.get("scene_hash"))
    check_strategies(baseline, current["strategies"])
    check_settings(baseline, current)
    match = match_platform(baseline, current)
    if same_platform:
        check_platform(baseline, match)
    out = []
    for name, metrics in match.held_to.strategies.items():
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
    platform: PlatformMatch
    """The platform of the numbers compared, and this run's."""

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


def verdict(baseline: Baseline, current: Mapping, tolerances: Tolerances, *, same_platform: bool) -> Verdict:
    """`compare` as a `Verdict` (UserError where not comparable)."""
    findings = tuple(compare(baseline, current, tolerances, same_platform=same_platform))
    return Verdict(scene=baseline.scene, path=baseline.path, baseline=baseline.source, tolerances=tolerances,
                   findings=findings, platform=match_platform(baseline, current))


VERDICT_FORMAT = 1
"""Version of the ``check --json`` document."""


def verdict_document(v: Verdict) -> dict:
    """The verdict as a JSON document (what ``check --json`` writes)."""
    return {"format": VERDICT_FORMAT, "scene": v.scene, "path": v.path, "baseline": v.baseline,
            "tolerances": asdict(v.tolerances), "passed": v.passed,
            "counts": {"checks": len(v.findings), "passed": len(v.findings) - len(v.failed),
                       "failed": len(v.failed)},
            "findings": [asdict(f) for f in v.findings],
            "platform": {"baseline": asdict(v.platform.held_to.platform), "run": asdict(v.platform.run),
                         "matched": v.platform.matched, "primary": v.platform.primary,
                         "differ": list(v.platform.held_to.platform.differ(v.platform.run))}}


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
    ET.SubElement(props, "property", name="baseline_platform", value=_x(v.platform.held_to.platform.label()))
    ET.SubElement(props, "property", name="run_platform", value=_x(v.platform.run.label()))
    ET.SubElement(props, "property", name="platform_matched", value=str(v.platform.matched).lower())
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


def _same_measurement(old: Mapping, doc: Mapping) -> Baseline | None:
    """``old`` parsed, where it is a valid baseline of what ``doc`` measured (scene, content, settings); else None."""
    try:
        base = parse_baseline(old, "(the baseline being rewritten)")
        check_identity(base, scene=doc.get("scene"), path=doc.get("path"), scene_hash=doc.get("scene_hash"))
        check_settings(base, doc)
    except UserError:
        return None
    return base


def updated_document(old: Mapping | None, doc: Mapping) -> tuple[dict, str]:
    """The baseline ``--update-baseline`` writes from this run's ``doc`` (a baseline document) over ``old`` (None:
    none readable), and what it did, in words.

    Where ``old`` is a baseline of what ``doc`` measured, only this platform's numbers are replaced: on the primary
    platform the top level (other platforms' entries kept), elsewhere this platform's entry of ``platforms``
    (added where it has none; the top level kept as it is). Any other ``old`` is replaced whole, as its other
    platforms' numbers measured something else.
    """
    run = platform_of(doc)
    base = None if old is None else _same_measurement(old, doc)
    if base is None:
        return dict(doc), f"made on {run.label()}"
    raw = list(old.get("platforms", []))
    if not base.platform.differ(run):
        kept = [e for e, p in zip(raw, base.platforms) if p.platform.differ(run)]
        others = f"; {len(kept)} other platforms' entries kept" if kept else ""
        return {**doc, **({"platforms": kept} if kept else {})}, f"made on {run.label()}{others}"
    entry = {**{k: doc[k] for k in PLATFORM if doc.get(k) is not None}, "strategies": doc["strategies"]}
    k = next((i for i, p in enumerate(base.platforms) if not p.platform.differ(run)), None)
    if k is None:
        raw.append(entry)
    else:
        raw[k] = entry
    done = "added" if k is None else "replaced"
    return {**old, "platforms": raw}, (f"entry for {run.label()} {done}; the primary platform's numbers "
                                       f"({base.platform.label()}) kept")


def update_baseline(path: Path, doc: Mapping) -> str:
    """Write `updated_document` of the baseline in ``path`` atomically; what it did, in words."""
    from harness.outputs.store import read_json, write_json

    try:
        old = read_json(path, "baseline")
    except UserError:  # missing or unreadable: written anew, as a rewrite always was
        old = None
    new, done = updated_document(old, doc)
    write_json(path, new)
    return done
