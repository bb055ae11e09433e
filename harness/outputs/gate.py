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
from typing import TYPE_CHECKING, Callable, Iterable, Mapping, Sequence

from harness.errors import UserError
from harness.outputs import gate_frames
from ibr.atomic import write_text_atomic

if TYPE_CHECKING:
    from harness.evaluate.results import RunResult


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
            check_level(getattr(self, f.name), f.metadata["option"], f.default)


def check_level(v, option: str, example: float) -> float:
    """``v`` as a float; UserError naming ``option`` unless it is a finite number >= 0."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise UserError(f"{option} must be a finite number >= 0, got {v!r}; pass e.g. {option} {example:g}")
    return float(v)


@dataclass(frozen=True)
class FrameTolerances:
    """How far the per-frame statistics may worsen; checked where the baseline holds per-frame numbers."""

    flip_p95: float = field(default=0.01, metadata={
        "option": "--tolerance-flip-p95", "help": "allowed rise of the 95th-percentile frame's FLIP"})
    """The 95th percentile of the frames' FLIP may rise by this much."""
    psnr_worst_db: float = field(default=1.0, metadata={
        "option": "--tolerance-worst-db", "help": "allowed PSNR drop of the frame that dropped most, dB"})
    """No frame's PSNR may fall by more than this many dB."""

    def __post_init__(self) -> None:
        for f in fields(self):
            check_level(getattr(self, f.name), f.metadata["option"], f.default)


LEVEL_FIELDS = {f.name: f for f in (*fields(Tolerances), *fields(FrameTolerances))}
"""Every threshold of the gate by name: `Tolerances`' and `FrameTolerances`' fields."""
WARN_SHARE = 0.5
"""A warn level not given anywhere is this share of its fail level."""


def warn_option(name: str) -> str:
    """The ``--warn-*`` option of a threshold: ``--tolerance-db``'s is ``--warn-db``."""
    return "--warn-" + LEVEL_FIELDS[name].metadata["option"].removeprefix("--tolerance-")


@dataclass(frozen=True)
class Levels:
    """The gate's thresholds: past a warn level a check warns (exit 0), past its fail level it fails (exit 1)."""

    fail: Tolerances = Tolerances()
    """Fail levels of the means."""
    frames: FrameTolerances = FrameTolerances()
    """Fail levels of the per-frame statistics."""
    warn: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    """Warn level per `LEVEL_FIELDS` name; one left out has no warning band (it warns where it fails)."""

    def fail_of(self, name: str) -> float:
        """The fail level of threshold ``name``."""
        return getattr(self.fail if name in Tolerances.__dataclass_fields__ else self.frames, name)

    def warn_of(self, name: str) -> float:
        """The warn level of threshold ``name``."""
        return self.warn.get(name, self.fail_of(name))


def resolve_levels(file: Mapping[str, Mapping[str, float]], fail: Mapping[str, float],
                   warn: Mapping[str, float]) -> Levels:
    """The levels of a check: each the command line's (``fail``, ``warn``: the options given), else the
    baseline file's (``file``: its ``tolerances``' ``fail`` and ``warn``), else the default (a warn level:
    `WARN_SHARE` of its fail level); UserError where one is bad or a warn level exceeds its fail level."""
    f = {n: check_level(fail.get(n, file.get("fail", {}).get(n, d.default)), d.metadata["option"], d.default)
         for n, d in LEVEL_FIELDS.items()}
    w = {n: check_level(warn.get(n, file.get("warn", {}).get(n, WARN_SHARE * f[n])), warn_option(n),
                        WARN_SHARE * d.default) for n, d in LEVEL_FIELDS.items()}
    over = [n for n in LEVEL_FIELDS if w[n] > f[n]]
    if over:
        n = over[0]
        raise UserError(f"{warn_option(n)} {w[n]:g} is above {LEVEL_FIELDS[n].metadata['option']} {f[n]:g}: a check "
                        f"would fail before it warned; pass a warn level at most the fail level")
    return Levels(fail=Tolerances(**{n: f[n] for n in Tolerances.__dataclass_fields__}),
                  frames=FrameTolerances(**{n: f[n] for n in FrameTolerances.__dataclass_fields__}),
                  warn=MappingProxyType(w))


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
    """Why it failed or warned, or why a worsening past a level did not count."""
    warned: bool = False
    """Whether it passed past its warn level (exit 0, said in the summary, JSON and JUnit)."""
    interval: tuple[float, float] | None = None
    """95% interval of the mean paired per-frame difference, this run minus the baseline (None: no paired
    per-frame numbers, or fewer than two frames); a worsening counts only where it excludes zero."""
    frame: int | None = None
    """The frame the check is of (``psnr_worst``: the frame that dropped most); None for a statistic of all."""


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
    per_frame: Mapping[str, Mapping[str, tuple[float | None, ...]]] | None = None
    """Per strategy, each of `PER_FRAME_METRICS` frame by frame (None: a baseline written without them)."""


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
    per_frame: Mapping[str, Mapping[str, tuple[float | None, ...]]] | None = None
    """The primary platform's per-frame numbers (`PlatformResults.per_frame`)."""
    levels: Mapping[str, Mapping[str, float]] = field(default_factory=lambda: MappingProxyType({}))
    """The file's own thresholds (``tolerances``: ``fail`` and ``warn``, each by `LEVEL_FIELDS` name)."""
    frames_store: str | None = None
    """The sha256 of its frames store (`harness.outputs.gate_frames`); None: it has none."""


METRICS = (("psnr", -1, "psnr_db"), ("ssim", -1, "ssim"), ("flip", +1, "flip"), ("tear_coverage", +1, "tear_coverage"))
"""Checked metrics: (name, +1 if higher is worse else -1, `Tolerances` field)."""
FRAME_METRICS = (("flip_p95", +1, "flip_p95", "flip"), ("psnr_worst", -1, "psnr_worst_db", "psnr"))
"""Per-frame statistics checked where both sides have per-frame numbers: (name, sign, `FrameTolerances` field,
the per-frame metric it is of)."""
PER_FRAME_KEY = "per_frame"
"""Where a baseline (and a platform entry) keeps its per-frame numbers: ``{strategy: {metric: [value|null]}}``."""
PER_FRAME_METRICS = ("psnr", "ssim", "flip", "tear_coverage")
"""The metrics kept frame by frame, for paired intervals."""
LEVELS_KEY = "tolerances"
"""Where a baseline keeps its own thresholds: ``{"fail": {name: x}, "warn": {name: x}}`` (`LEVEL_FIELDS`)."""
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


def _series(v, key: str, frames: int, source: str) -> tuple[float | None, ...]:
    ok = isinstance(v, list) and len(v) == frames and all(
        x is None or isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
    if not ok:
        raise UserError(f"baseline {source}: '{key}' must be a list of {frames} finite numbers or nulls, got "
                        f"{_shown(v)}; {_FIX}")
    return tuple(None if x is None else float(x) for x in v)


def _per_frame(entry: Mapping, strategies: Iterable[str], frames: int, prefix: str,
               source: str) -> Mapping[str, Mapping[str, tuple[float | None, ...]]] | None:
    """An entry's validated per-frame numbers (`PER_FRAME_KEY`) of each of its ``strategies``; None without them."""
    table = entry.get(PER_FRAME_KEY)
    if table is None:
        return None
    where = f"{prefix}{PER_FRAME_KEY}"
    if not isinstance(table, Mapping) or set(strategies) - set(table):
        raise UserError(f"baseline {source}: '{where}' must hold every strategy's per-frame numbers; {_FIX}")
    out = {}
    for name in strategies:
        entry_s = table[name]
        if not isinstance(entry_s, Mapping):
            raise UserError(f"baseline {source}: '{where}.{name}' must be a table of metrics; {_FIX}")
        out[name] = MappingProxyType({m: _series(entry_s.get(m), f"{where}.{name}.{m}", frames, source)
                                      for m in PER_FRAME_METRICS})
    return MappingProxyType(out)


def _levels(doc: Mapping, source: str) -> Mapping[str, Mapping[str, float]]:
    """A baseline's own thresholds (`LEVELS_KEY`), each a finite number >= 0 of a known name."""
    table = doc.get(LEVELS_KEY, {})
    shape = f"a table {{\"fail\": {{name: x}}, \"warn\": {{name: x}}}} of {', '.join(LEVEL_FIELDS)}"
    if not isinstance(table, Mapping) or set(table) - {"fail", "warn"}:
        raise UserError(f"baseline {source}: '{LEVELS_KEY}' must be {shape}; {_FIX}")
    out = {}
    for level, values in table.items():
        if not isinstance(values, Mapping) or set(values) - set(LEVEL_FIELDS):
            raise UserError(f"baseline {source}: '{LEVELS_KEY}.{level}' must be {shape}; {_FIX}")
        for n, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise UserError(f"baseline {source}: '{LEVELS_KEY}.{level}.{n}' must be a finite number >= 0, got "
                                f"{_shown(v)}; {_FIX}")
        out[level] = MappingProxyType({n: float(v) for n, v in values.items()})
    return MappingProxyType(out)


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
        table = _strategy_table(entry["strategies"], f"{where}.", source)
        out.append(PlatformResults(platform=platform_of(entry), strategies=table,
                                   per_frame=_per_frame(entry, table, doc["frames"], f"{where}.", source)))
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
                    platforms=_platforms(doc, source),
                    per_frame=_per_frame(doc, strategies, doc["frames"], "", source), levels=_levels(doc, source),
                    frames_store=gate_frames.check_reference(doc.get(gate_frames.STORE_KEY), source))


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
    entries = (PlatformResults(platform=baseline.platform, strategies=baseline.strategies,
                               per_frame=baseline.per_frame), *baseline.platforms)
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


def compare(baseline: Baseline | Mapping, current: Mapping, tolerances: Tolerances | Levels = Tolerances(), *,
            same_platform: bool = False) -> list[Finding]:
    """Every check of ``current`` (a metrics document) against ``baseline``'s numbers of its platform
    (`match_platform`); failures have passed=False, warnings warned=True.

    ``tolerances`` are the fail levels (`Tolerances`: no warning band, the per-frame statistics at their
    defaults) or every level (`Levels`). Where both sides hold per-frame numbers (`PER_FRAME_KEY`), the
    per-frame statistics (`FRAME_METRICS`) are checked too, and a worsening counts only where the interval
    of the paired per-frame differences excludes zero (`_judge`).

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
    levels = tolerances if isinstance(tolerances, Levels) else Levels(fail=tolerances)
    run_frames = current.get(PER_FRAME_KEY) or {}
    out = []
    for name, metrics in match.held_to.strategies.items():
        b_frames, c_frames = (match.held_to.per_frame or {}).get(name), run_frames.get(name)
        out += _mean_findings(name, metrics, current["strategies"][name], b_frames, c_frames, levels)
        if b_frames is not None and c_frames is not None:
            out += _frame_findings(name, b_frames, c_frames, levels)
    return out


def _paired(b: Sequence, c: Sequence, sign: int) -> tuple[list[int], list[float]]:
    """The frames defined on both sides, and each one's worsening ``(c - b) * sign``."""
    frames = [i for i, (x, y) in enumerate(zip(b, c)) if x is not None and y is not None]
    return frames, [(c[i] - b[i]) * sign for i in frames]


def _describes(series: Sequence, mean: float) -> bool:
    """Whether a baseline's per-frame numbers average to its mean: only then do paired differences describe the
    change of the mean (a baseline edited by hand may hold a mean of something else)."""
    defined = [x for x in series if x is not None]
    return bool(defined) and abs(sum(defined) / len(defined) - mean) <= 1e-6 * max(1.0, abs(mean))


def _mean_findings(name: str, metrics: Mapping[str, BaselineMetric], c: Mapping, b_frames, c_frames,
                   levels: Levels) -> list[Finding]:
    """The checks of one strategy's means (`METRICS`)."""
    out = []
    for metric, sign, tol_name in METRICS:
        bv, cv = metrics[metric].value, c.get(metric)
        if bv is None:
            continue  # undefined in the baseline: nothing to hold the run to
        if cv is None:
            out.append(Finding(strategy=name, metric=metric, baseline=bv, current=None, passed=False,
                               note=c.get(f"{metric}_reason", "undefined")))
            continue
        diffs = None
        if b_frames is not None and c_frames is not None and _describes(b_frames[metric], bv):
            diffs = _paired(b_frames[metric], c_frames[metric], sign)[1]
        out.append(_judge(name, metric, bv, cv, (cv - bv) * sign, diffs, tol_name, sign, levels))
    return out


def _frame_findings(name: str, b_frames: Mapping, c_frames: Mapping, levels: Levels) -> list[Finding]:
    """The checks of one strategy's per-frame statistics (`FRAME_METRICS`)."""
    import numpy as np

    out = []
    for metric, sign, tol_name, of in FRAME_METRICS:
        frames, worse = _paired(b_frames[of], c_frames[of], sign)
        if not frames:
            continue
        if metric == "psnr_worst":
            k = max(range(len(frames)), key=lambda j: (worse[j], -j))
            i = frames[k]
            out.append(_judge(name, metric, b_frames[of][i], c_frames[of][i], worse[k], worse, tol_name, sign,
                              levels, frame=i))
            continue
        bv = float(np.percentile([b_frames[of][i] for i in frames], 95))
        cv = float(np.percentile([c_frames[of][i] for i in frames], 95))
        out.append(_judge(name, metric, bv, cv, (cv - bv) * sign, worse, tol_name, sign, levels))
    return out


def _judge(strategy: str, metric: str, bv: float, cv: float, worse: float, diffs: Sequence[float] | None,
           level: str, sign: int, levels: Levels, *, frame: int | None = None) -> Finding:
    """One check: failed past its fail level, warned past its warn level; with paired per-frame worsenings
    ``diffs``, either only where their interval (`harness.score.stats.mean_ci`, serial) excludes zero."""
    interval, real = None, True
    if diffs is not None and len(diffs) >= 2:
        from harness.score.stats import mean_ci

        ci = mean_ci(diffs, serial=True)
        if ci.lo is not None:
            real = ci.lo > 0
            interval = (ci.lo, ci.hi) if sign > 0 else (-ci.hi, -ci.lo)  # as this run minus the baseline
    fail, warn = levels.fail_of(level), levels.warn_of(level)
    at = "" if frame is None else f" at frame {frame}"
    by = f"worse by {abs(cv - bv):.4g}{at}"
    if worse > warn and not real:
        note = f"{by}, but the interval of its paired frame differences [{interval[0]:.4g}, {interval[1]:.4g}] " \
               "includes zero"
        return Finding(strategy=strategy, metric=metric, baseline=bv, current=cv, passed=True, note=note,
                       interval=interval, frame=frame)
    if worse > fail:
        note = f"{by} (tolerance {fail:g})"
        return Finding(strategy=strategy, metric=metric, baseline=bv, current=cv, passed=False, note=note,
                       interval=interval, frame=frame)
    warned = worse > warn
    note = f"{by} (warn level {warn:g}, tolerance {fail:g})" if warned else ""
    return Finding(strategy=strategy, metric=metric, baseline=bv, current=cv, passed=True, note=note,
                   warned=warned, interval=interval, frame=frame)


def per_frame_document(result) -> dict:
    """A run's per-frame numbers as a baseline keeps them (`PER_FRAME_KEY`), of each strategy (not the reference):
    ``{strategy: {metric: [value or null per frame]}}`` (`harness.evaluate.results.RunResult`)."""
    num = lambda v: None if v is None or not math.isfinite(v) else float(v)
    return {s.name: {m: [num(getattr(f, m).value) for f in s.frames] for m in PER_FRAME_METRICS}
            for s in result.strategies}


def findings_table(findings: Sequence[Finding], *, failures_only: bool = True) -> str:
    """A plain-text table of the findings (``failures_only``: those that failed or warned)."""
    rows = [f for f in findings if not (failures_only and f.passed and not f.warned)]
    if not rows:
        return "all checks passed"
    fmt = lambda v: f"{v:.4f}" if isinstance(v, float) else str(v)
    lines = [f"{'strategy':<20} {'metric':<15} {'baseline':>12} {'current':>12}  note"]
    for f in rows:
        note = f"warning: {f.note}" if f.warned else "ok" if f.passed else f.note
        lines.append(f"{f.strategy:<20} {f.metric:<15} {fmt(f.baseline):>12} {fmt(f.current):>12}  {note}")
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
    levels: Levels | None = None
    """Every level applied (None: ``tolerances`` alone, no warning band)."""
    frames: Mapping | None = None
    """The per-frame drift from the baseline's frames (`harness.outputs.gate_frames.Drift.document`), or
    ``{"available": False, "line": why}``; None where nobody looked."""

    @property
    def failed(self) -> tuple[Finding, ...]:
        """The findings out of tolerance."""
        return tuple(f for f in self.findings if not f.passed)

    @property
    def warned(self) -> tuple[Finding, ...]:
        """The findings past their warn level but within tolerance."""
        return tuple(f for f in self.findings if f.warned)

    @property
    def passed(self) -> bool:
        """Whether every check passed (exit status 0)."""
        return not self.failed

    def summary(self) -> str:
        """The one-line summary ``check`` prints."""
        n, w = len(self.findings), len(self.warned)
        warned = f" ({w} with a warning)" if w else ""
        return (f"{self.scene}/{self.path}: {n - len(self.failed)} of {n} checks passed{warned} against "
                f"{self.baseline}")


def verdict(baseline: Baseline, current: Mapping, tolerances: Tolerances | Levels, *, same_platform: bool) -> Verdict:
    """`compare` as a `Verdict` (UserError where not comparable)."""
    findings = tuple(compare(baseline, current, tolerances, same_platform=same_platform))
    levels = tolerances if isinstance(tolerances, Levels) else None
    return Verdict(scene=baseline.scene, path=baseline.path, baseline=baseline.source,
                   tolerances=tolerances.fail if levels else tolerances, findings=findings,
                   platform=match_platform(baseline, current), levels=levels)


VERDICT_FORMAT = 1
"""Version of the ``check --json`` document."""


_FINDING_KEYS = ("strategy", "metric", "baseline", "current", "passed", "note")
"""The keys every finding of ``check --json`` has; ``warned``, ``interval`` and ``frame`` appear where they hold
something (true, an interval, a frame)."""


def _finding_document(f: Finding) -> dict:
    d = asdict(f)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()
            if k in _FINDING_KEYS or v not in (None, False)}


def verdict_document(v: Verdict) -> dict:
    """The verdict as a JSON document (what ``check --json`` writes): ``warned`` counts the warnings, and
    ``levels`` (with `Levels`) and ``frames`` (with a drift) are there where the verdict has them."""
    extra = {}
    if v.levels is not None:
        extra["levels"] = {"fail": {n: v.levels.fail_of(n) for n in LEVEL_FIELDS},
                           "warn": {n: v.levels.warn_of(n) for n in LEVEL_FIELDS}}
    if v.frames is not None:
        extra["frames"] = dict(v.frames)
    return {"format": VERDICT_FORMAT, "scene": v.scene, "path": v.path, "baseline": v.baseline,
            "tolerances": asdict(v.tolerances), "passed": v.passed, "warned": len(v.warned),
            "counts": {"checks": len(v.findings), "passed": len(v.findings) - len(v.failed),
                       "failed": len(v.failed)},
            "findings": [_finding_document(f) for f in v.findings], **extra,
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
    if v.levels is not None:
        for name in LEVEL_FIELDS:
            ET.SubElement(props, "property", name=f"warn_{name}", value=f"{v.levels.warn_of(name):g}")
    ET.SubElement(props, "property", name="warnings", value=str(len(v.warned)))
    if v.frames is not None:
        ET.SubElement(props, "property", name="frames", value=_x(v.frames.get("line", "")))
    for f in v.findings:
        case = ET.SubElement(suite, "testcase", classname=_x(f.strategy), name=_x(f.metric))
        text = _x(f"{f.strategy} {f.metric}: baseline {f.baseline}, this run {f.current}; {f.note}")
        if not f.passed:
            failure = ET.SubElement(case, "failure", message=_x(f.note), type="regression")
            failure.text = text
        elif f.warned:  # JUnit has no warning: the case passes and says so in its output
            ET.SubElement(case, "system-out").text = f"warning: {text}"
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
    levels = _kept_levels(old, doc)
    if base is None:
        return {**doc, **levels}, f"made on {run.label()}"
    raw = list(old.get("platforms", []))
    if not base.platform.differ(run):
        kept = [e for e, p in zip(raw, base.platforms) if p.platform.differ(run)]
        others = f"; {len(kept)} other platforms' entries kept" if kept else ""
        return {**doc, **levels, **({"platforms": kept} if kept else {})}, f"made on {run.label()}{others}"
    entry = {**{k: doc[k] for k in PLATFORM if doc.get(k) is not None}, "strategies": doc["strategies"],
             **({PER_FRAME_KEY: doc[PER_FRAME_KEY]} if PER_FRAME_KEY in doc else {})}
    k = next((i for i, p in enumerate(base.platforms) if not p.platform.differ(run)), None)
    if k is None:
        raw.append(entry)
    else:
        raw[k] = entry
    done = "added" if k is None else "replaced"
    return {**old, "platforms": raw}, (f"entry for {run.label()} {done}; the primary platform's numbers "
                                       f"({base.platform.label()}) kept")


def _kept_levels(old: Mapping | None, doc: Mapping) -> dict:
    """``old``'s own thresholds (`LEVELS_KEY`) where it has valid ones and ``doc`` none: a rewrite of the numbers
    keeps the policy they are held to."""
    if not isinstance(old, Mapping) or LEVELS_KEY not in old or LEVELS_KEY in doc:
        return {}
    try:
        _levels(old, "(the baseline being rewritten)")
    except UserError:
        return {}
    return {LEVELS_KEY: old[LEVELS_KEY]}


def rewrites_top_level(old: Mapping | None, doc: Mapping) -> bool:
    """Whether `updated_document` of ``old`` and ``doc`` takes its top level (the primary platform's numbers)
    from ``doc``, rather than only this platform's entry of ``platforms``."""
    base = None if old is None else _same_measurement(old, doc)
    return base is None or not base.platform.differ(platform_of(doc))


def update_baseline(path: Path, doc: Mapping, frames: Callable[[], Mapping] | None = None) -> str:
    """Write `updated_document` of the baseline in ``path`` atomically; what it did, in words.

    ``frames`` writes the run's frames store and returns its reference (`harness.outputs.gate_frames.STORE_KEY`);
    it is called only where the top level is rewritten (`rewrites_top_level`), as the store is of the primary
    platform, and before the JSON is, so the JSON never names a store that is not there.
    """
    from harness.outputs.store import read_json, write_json

    try:
        old = read_json(path, "baseline")
    except UserError:  # missing or unreadable: written anew, as a rewrite always was
        old = None
    if frames is not None and rewrites_top_level(old, doc):
        doc = {**doc, gate_frames.STORE_KEY: dict(frames())}
    new, done = updated_document(old, doc)
    write_json(path, new)
    return done


def baseline_store(path: Path, baseline: Baseline) -> tuple[gate_frames.FrameStore | None, str]:
    """The frames store of the baseline read from ``path``, checked against it, or None and why there is none (the
    line ``check`` prints); a store that is there but not the one the baseline names is bad input."""
    fix = "rewrite it with --update-baseline to keep them"
    if baseline.frames_store is None:
        return None, f"frames: per-frame drift unavailable: baseline {baseline.source} keeps no frames; {fix}"
    store = gate_frames.store_path(path)
    if not store.exists():  # a baseline copied or renamed without its store: its numbers still gate
        return None, f"frames: per-frame drift unavailable: baseline {baseline.source} names a frames store, and " \
                     f"{store} is not there; {fix}"
    w, h = baseline.settings["resolution"]
    return gate_frames.read_store(store, sha256=baseline.frames_store, strategies=list(baseline.strategies),
                      frames=baseline.settings["frames"], resolution=(w, h)), ""


def update_with_frames(path: Path, doc: Mapping, collector: gate_frames.FrameCollector,
                       result: RunResult) -> tuple[str, Path | None]:
    """`update_baseline` of ``path`` with the run's frames store beside it where the top level
    is rewritten; what it did in words, and the store written (None: left as it is)."""
    target, wrote = gate_frames.store_path(path), []

    def frames() -> dict:
        wrote.append(target)
        return gate_frames.write_store(target, gate_frames.build_store(collector, result, platform_of(doc).label()))

    done = update_baseline(path, doc, frames)
    return done, (target if wrote else None)
