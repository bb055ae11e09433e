"""Merge strategies as records in one registry; `ibr.merge_shader` generates the merge shader from the record.

A `Strategy` says what a strategy is (name, source, the paper's fps where the paper gives one),
which nodes a view draws with it (``nodes``) and with what per-node weights (``weights``), and how
it merges them per pixel: ``glsl``, the source of one GLSL function. The six built-ins register
at import through `register`, as plugins do (`load_plugin` imports a Python file that calls
`register`); `get`, `names` and `registered` read the registry in registration order, and
`STRATEGIES`, `PAPER_STRATEGIES`, `SOURCES` and `PAPER_FPS` are live views of it.

A built-in's name is never another strategy's, so no plugin's numbers are scored, or gated, as a built-in's;
``Strategy.digest`` says which code a strategy's numbers are of (metrics.json records it). A plugin's
``nodes`` and ``weights`` fail as `InputError`s naming the file and line where they failed, ibr's own
functions' failures being bugs; `load_plugin` given `ibr.probe.probe` (as the ``ibr-harness`` commands load
plugins) calls them, and runs its GLSL, on tiny views before any work; and `check_merge` holds each view a
plugin's strategy merges to the GLSL contract below: a colour or share that is not finite refuses the
strategy, a share below 0 or shares not summing to 1 warn (`ContractWarning`).

The GLSL contract
-----------------
``glsl`` defines::

    void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS])

The merge shader calls it once per pixel where at least one slot holds real geometry (elsewhere the
shader itself takes the nearest node's gap fill or sky). Slot ``i < n`` holds the ``i``-th nearest
node the view draws (``n``, a ``const int``, is how many; ``SLOTS`` = `MAX_NODES`). Per slot, a
``Sample`` (declared by the shader; `ibr.merge_shader.SAMPLE_GLSL` is its declaration):

- ``rgb``: the node's linear colour at the pixel;
- ``coverage``: its coverage code (``COVERAGE_*`` and ``coverage_is(a, code)`` of `ibr.reproject`);
- ``depth``: planar depth of its surface along the view's axis (eye-space z);
- ``quality``: the paper's static quality |N.V| (section 6.2; V from the node centre), in [0, 1];
- ``stretch``: node samples per view pixel, at most 1 (below 1 the node's texture is magnified);
- ``weight``: the node's weight, from ``Strategy.weights``, >= 0;
- ``real``: real geometry that counts here (a silhouette skirt behind a nearer node's sky does not);
- ``candidate``: real, and of a node with positive weight unless no such node is real here;
- ``close``: a candidate at most ``depth_tol`` (relative) behind ``zmin``, the nearest candidate's depth.

``w`` arrives all zero; the function sets ``w[i]`` for ``i < n``: slot ``i``'s share of the pixel,
>= 0, summing to 1. The shader colours the pixel ``sum(w[i] * s[i].rgb)``, flags it real geometry
and returns ``w`` as the view's per-node contributions. Also in scope: the uniforms ``depth_tol``,
``soft_sigma`` and ``soft_exp`` (`ibr.options.MergeOptions`), the constant ``WEIGHT_EPS``, and
``normalize_weights(w, s)``, which divides ``w`` by its sum or, where the sum is at most
``WEIGHT_EPS``, gives the close samples equal shares. In a compile error, the line numbers up to the
length of ``glsl`` are its own lines. The shader is GLSL 3.30 core (`ibr.glsl`), on every driver.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import inspect
import re
import sys
import traceback
import warnings
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ibr.errors import InputError
from ibr.files import PLUGIN_LIMIT, check_regular, read_regular
from ibr.merge_shader import check_glsl
from ibr.options import MAX_NODES, MergeOptions, WeightParams, knn_node_count, merged_node_count
from ibr.glsl import glsl_constants
from ibr.tolerances import tol

NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]{0,39}")
"""A strategy name: lower case letters, digits and underscores, starting with a letter (at most 40)."""
ENTRY = re.compile(r"\bvoid\s+merge_weights\s*\(")
"""How ``glsl`` must define its entry point."""


Weights = Callable[[np.ndarray, np.ndarray, WeightParams], np.ndarray]
"""``weights(centers, eye, params)``: centres (n, 3) of the nodes nearest the eye, nearest first (those
the view draws, then the rest of the ``params.knn_k`` nearest), the eye (3,), float64; returns one
weight per centre, >= 0."""


def _distances(centers: np.ndarray, eye: np.ndarray) -> tuple[np.ndarray, float]:
    """Eye-to-node distances and the distance under which the eye is at a node centre."""
    d = np.linalg.norm(np.asarray(centers, dtype=np.float64).reshape(-1, 3) - np.asarray(eye, dtype=np.float64),
                       axis=1)
    return d, max(float(d.max()), 1.0) * tol.at_node_rel


def uniform_weights(centers: np.ndarray, eye: np.ndarray, params: WeightParams) -> np.ndarray:
    """Every node weighs 1."""
    return np.ones(len(np.asarray(centers).reshape(-1, 3)))


def inverse_distance_weights(centers: np.ndarray, eye: np.ndarray, params: WeightParams) -> np.ndarray:
    """The paper's t_i (section 6.4): normalised 1 / distance; at a node centre, that node alone (two
    nodes at one centre share it equally)."""
    d, scale = _distances(centers, eye)
    at = d <= scale
    if at.any():
        return at / at.sum()
    w = 1.0 / d
    return w / w.sum()


def camera_distance_weights(centers: np.ndarray, eye: np.ndarray, params: WeightParams) -> np.ndarray:
    """soft_z's camera term: normalised 1 / distance ** ``params.cam_exponent`` (finite at a centre)."""
    d, scale = _distances(centers, eye)
    w = 1.0 / np.maximum(d, scale) ** params.cam_exponent
    return w / w.sum()


def knn_weights(centers: np.ndarray, eye: np.ndarray, params: WeightParams) -> np.ndarray:
    """The Unstructured Lumigraph's 1 - d_i / d_k, normalised: zero at the k-th nearest node's distance
    (beyond the last node: twice its distance), so a node enters or leaves the k-set with weight 0."""
    d, scale = _distances(centers, eye)
    k = params.knn_k
    thr = d[k - 1] if len(d) >= k else 2.0 * float(d.max()) + scale
    w = np.clip(1.0 - d / max(thr, scale), 0.0, None)
    if w.sum() <= 0:
        w = (d <= d.min() + scale).astype(np.float64)
    return w / w.sum()


@dataclass(frozen=True)
class Strategy:
    """One merge strategy: its identity, the nodes and per-node weights of a view, its GLSL merge."""

    name: str
    """Plain name (`NAME_PATTERN`): how ``--strategies``, metrics.json and the reports call it."""
    source: str
    """Where it comes from (a citation)."""
    glsl: str
    """Its merge: GLSL defining ``merge_weights`` (the module docstring's contract)."""
    weights: Weights = uniform_weights
    """Per-node weights of a view (`Weights`)."""
    nodes: Callable[[MergeOptions], int] = merged_node_count
    """How many of the nearest nodes a view draws, given the options (1 to `MAX_NODES`)."""
    paper_fps: float | None = None
    """Frames per second the paper reports for it (SGI R10000 / Infinite Reality); None if it gives none."""
    layered: bool = False
    """Every node after the first only fills what the nodes before it left without real geometry, so
    the draw may skip a node where they left no gap (mesh layering)."""
    bench_sweep: bool = False
    """``ibr-harness bench`` scores every configuration of its sweep with it (not only the paper's)."""
    digest: str = ""
    """sha256 (hex) of its code, which metrics.json records: of the plugin file that registered it (`load_plugin`
    sets it), else of its GLSL and its functions' own source (`_code_digest`, filled in when left empty)."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not NAME_PATTERN.fullmatch(self.name):
            raise InputError(f"strategy name {self.name!r} is not a plain name; use lower case letters, digits "
                             f"and underscores, starting with a letter (at most 40)")
        if not isinstance(self.source, str) or not self.source.strip():
            raise InputError(f"strategy {self.name!r} has no source; cite where it comes from")
        if not isinstance(self.glsl, str) or not ENTRY.search(self.glsl):
            raise InputError(f"strategy {self.name!r}: its glsl must define void merge_weights(in Sample "
                             f"s[SLOTS], in float zmin, inout float w[SLOTS]) (see ibr.strategies)")
        for field in ("weights", "nodes"):
            if not callable(getattr(self, field)):
                raise InputError(f"strategy {self.name!r}: {field} must be a function, got "
                                 f"{type(getattr(self, field)).__name__}")
        fps = self.paper_fps
        if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps < np.inf):
            raise InputError(f"strategy {self.name!r}: paper_fps must be a positive number or None, got {fps!r}")
        for field in ("layered", "bench_sweep"):
            if not isinstance(getattr(self, field), bool):
                raise InputError(f"strategy {self.name!r}: {field} must be True or False")
        if not isinstance(self.digest, str):
            raise InputError(f"strategy {self.name!r}: digest must be a string (leave it out: it is filled in)")
        if not self.digest:
            object.__setattr__(self, "digest", _code_digest(self))  # frozen: set once, while it is being made

    @property
    def builtin(self) -> bool:
        """Whether it is one of `BUILTINS` (ibr's own code, which keeps the GLSL contract by construction)."""
        return any(self is b for b in BUILTINS)

    def node_count(self, options: MergeOptions) -> int:
        """How many nodes a view draws with ``options`` (``nodes``, checked)."""
        k = self._call("nodes", options)
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_NODES:
            raise InputError(f"strategy {self.name!r} asks for {k!r} nodes per view; its nodes() must return "
                             f"1..{MAX_NODES}")
        return int(k)

    def node_weights(self, centers: np.ndarray, eye, params: WeightParams) -> np.ndarray:
        """``weights`` of ``centers`` seen from ``eye``, checked: one finite weight >= 0 per centre."""
        c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
        w = np.asarray(self._call("weights", c, np.asarray(eye, dtype=np.float64), params), dtype=np.float64)
        if w.shape != (len(c),) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError(f"strategy {self.name!r}: weights() must return {len(c)} finite weights >= 0, got "
                             f"{np.array2string(w, precision=4)}")
        return w

    def _call(self, field: str, *args):
        """Its function ``field`` (``nodes`` or ``weights``) on ``args``. Where a function that is not ibr's own
        fails (a plugin's), an `InputError` naming the strategy, the failure and where it lies; ibr's own
        functions' failures are bugs and keep their traceback."""
        fn = getattr(self, field)
        try:
            return fn(*args)
        except (Exception, SystemExit) as e:  # a plugin's exit is its failure too: never the command's own status
            where = _failure_site(fn, e.__traceback__)
            if where is None:
                raise
            did = (f"exited with sys.exit({e.code!r})" if isinstance(e, SystemExit)
                   else f"raised {type(e).__name__}: {e}")
            raise InputError(f"strategy {self.name!r}: its {field}() {did} ({where}); fix that function") from e


_IBR = Path(__file__).resolve().parent
"""The ``ibr`` package's folder: a function defined under it is ibr's own code."""


def _code_of(fn):
    """The code object Python runs for callable ``fn`` (through a ``functools.partial`` or a ``__call__``), or
    None where it keeps none (a function written in C)."""
    target = fn.func if isinstance(fn, functools.partial) else fn
    return getattr(target, "__code__", None) or getattr(getattr(type(target), "__call__", None), "__code__", None)


def _failure_site(fn, tb) -> str | None:
    """Where the failure ``tb`` of calling ``fn`` lies: "FILE, line N" of its last frame in ``fn``'s own file
    (else of where ``fn`` starts), ``fn`` itself where Python keeps no code for it; None for ibr's own code."""
    code = _code_of(fn)
    if code is None:
        return repr(fn)
    if Path(code.co_filename).resolve().is_relative_to(_IBR):
        return None
    lines = [f.lineno for f in traceback.extract_tb(tb) if f.filename == code.co_filename]
    return f"{code.co_filename}, line {lines[-1] if lines else code.co_firstlineno}"


def _code_digest(strategy: Strategy) -> str:
    """sha256 of what a strategy registered in code runs: its GLSL, whether it layers, and the source of its
    functions (their names where Python keeps no source)."""
    h = hashlib.sha256(f"{strategy.glsl}\0{strategy.layered}".encode())
    for fn in (strategy.weights, strategy.nodes):
        try:
            text = inspect.getsource(fn)
        except (OSError, TypeError):  # written in C, or typed in at a prompt
            text = getattr(fn, "__qualname__", type(fn).__qualname__)
        h.update(b"\0" + text.encode())
    return h.hexdigest()


# ---- the GLSL contract, checked ------------------------------------------------------------------

class ContractWarning(UserWarning):
    """A strategy's merge breaks the GLSL contract but stays finite (shares below 0, or a pixel's not summing to
    1): its views are scored, but they are not the blend the contract describes."""


def check_merge(strategy: Strategy, color: np.ndarray, shares: np.ndarray, real: np.ndarray, where: str) -> None:
    """Hold a view that ``strategy`` merged to the GLSL contract.

    Parameters
    ----------
    strategy : Strategy
        Whose merge it is (the messages name it).
    color : ndarray, shape (H, W, 3)
        The view's colour.
    shares : ndarray, shape (H, W, n)
        Each slot's share per pixel (`ibr.merge.View.contributions`).
    real : ndarray of bool, shape (H, W)
        Where the shader ran ``merge_weights`` (real geometry): there the shares must sum to 1.
    where : str
        Which view, for the error's message.

    Raises
    ------
    InputError
        Where a colour or a share is not finite: no score of such a view means anything.

    Warns
    -----
    ContractWarning
        Where a share lies below 0 or a real pixel's shares do not sum to 1, by more than
        ``tol.merge_share_slack``. Its text says only which of these, so Python's warning filter shows it once
        per process, not once per view.
    """
    # Whole-array reductions: per-pixel ones over the slot axis are far slower, so only a failure's count uses them.
    if not (np.isfinite(color).all() and np.isfinite(shares).all()):
        broken = ~(np.isfinite(color).all(-1) & np.isfinite(shares).all(-1))
        raise InputError(f"strategy {strategy.name!r} merges {int(broken.sum())} of {broken.size} pixels {where} to "
                         f"non-finite colour or weights; merge_weights must set finite w[i] >= 0 summing to 1 (the "
                         f"contract in ibr.strategies)")
    sums = (shares @ np.ones(shares.shape[-1], shares.dtype))[real]
    slack = tol.merge_share_slack
    faults = [what for what, found in (("negative shares", shares.min() < -slack),
                                       ("shares summing to more than 1", np.any(sums > 1.0 + slack)),
                                       ("shares summing to less than 1", np.any(sums < 1.0 - slack)))
              if found]
    if faults:
        warnings.warn(f"strategy {strategy.name!r} merges views to {' and '.join(faults)}, outside the GLSL contract "
                      f"(shares >= 0 summing to 1 per pixel), so its scores are not a blend's; fix merge_weights "
                      f"(normalize_weights makes them sum to 1)", ContractWarning)


# ---- the registry ----------------------------------------------------------------------------

_REGISTRY: dict[str, Strategy] = {}


def register(strategy: Strategy) -> Strategy:
    """Add ``strategy`` to the registry (after the ones there) and return it.

    Raises
    ------
    InputError
        If it is no `Strategy` or its name is taken; a built-in's name stays taken even where the built-in was
        taken out of the registry, so nothing else is ever scored (and gated) under it. Its GLSL compiles on
        first use (`check_glsl` compiles it now).
    """
    if not isinstance(strategy, Strategy):
        raise InputError(f"register takes an ibr.Strategy, got {type(strategy).__name__}")
    builtin = next((b for b in BUILTINS if b.name == strategy.name), strategy)
    if builtin is not strategy:
        raise InputError(f"a strategy named {strategy.name!r} is already registered: the built-in ({builtin.source}), "
                         f"which cannot be replaced or unregistered; pick another name")
    old = _REGISTRY.get(strategy.name)
    if old is not None:
        raise InputError(f"a strategy named {strategy.name!r} is already registered ({old.source}); give the "
                         f"new one another name")
    _REGISTRY[strategy.name] = strategy
    return strategy


def get(name: str) -> Strategy:
    """The registered strategy ``name``."""
    s = _REGISTRY.get(name)
    if s is None:
        raise InputError(f"unknown strategy {name!r}; choose one of {', '.join(_REGISTRY)}")
    return s


def names() -> tuple[str, ...]:
    """Names of the registered strategies, in registration order."""
    return tuple(_REGISTRY)


def registered() -> tuple[Strategy, ...]:
    """The registered strategies, in registration order."""
    return tuple(_REGISTRY.values())


@contextlib.contextmanager
def registry_scope() -> Iterator[None]:
    """The registry as it was before the block once the block ends: what was registered inside it is gone, what
    was unregistered is back, in its old place (a plugin's strategies otherwise stay for the process's life)."""
    before = dict(_REGISTRY)
    try:
        yield
    finally:
        _REGISTRY.clear()
        _REGISTRY.update(before)


class _Names(Sequence):
    """Names of the registered strategies that ``keep`` accepts, in registration order, read live."""

    def __init__(self, keep: Callable[[Strategy], bool]) -> None:
        self._keep = keep

    def _now(self) -> tuple[str, ...]:
        return tuple(s.name for s in _REGISTRY.values() if self._keep(s))

    def __getitem__(self, i):
        return self._now()[i]

    def __len__(self) -> int:
        return len(self._now())

    def __eq__(self, other) -> bool:
        return isinstance(other, Sequence) and not isinstance(other, str) and self._now() == tuple(other)

    def __hash__(self) -> int:
        return hash(self._now())

    def __repr__(self) -> str:
        return repr(self._now())


class _Field(Mapping):
    """Name -> ``field`` of the registered strategies where it is not None, in registration order, read live."""

    def __init__(self, field: str) -> None:
        self._field = field

    def _now(self) -> dict:
        return {s.name: getattr(s, self._field) for s in _REGISTRY.values() if getattr(s, self._field) is not None}

    def __getitem__(self, name: str):
        return self._now()[name]

    def __iter__(self):
        return iter(self._now())

    def __len__(self) -> int:
        return len(self._now())

    def __repr__(self) -> str:
        return repr(self._now())


STRATEGIES = _Names(lambda s: True)
"""Names of every registered strategy (the built-ins first), in registration order; a live view."""
PAPER_STRATEGIES = _Names(lambda s: s.paper_fps is not None)
"""The strategies the paper gives an fps for: its section 6's four, in its order; a live view."""
SOURCES = _Field("source")
"""Name -> source of every registered strategy; a live view."""
PAPER_FPS = _Field("paper_fps")
"""Name -> the paper's fps, for the strategies it gives one for; a live view."""


# ---- plugins -----------------------------------------------------------------------------------

def load_plugin(path, *, reserved: Collection[str] = (),
                probe: Callable[[Strategy], None] | None = None) -> tuple[str, ...]:
    """Import the Python file ``path``, which registers strategies (`register`); check each one's GLSL and, given
    ``probe``, run it on each.

    Parameters
    ----------
    path : str or Path
        A ``.py`` file.
    reserved : collection of str, keyword-only
        Names the caller uses for rows of its own (the harness's reference row), which a plugin may not take.
    probe : callable or None, keyword-only
        Run on each strategy it registered, once registered and its GLSL compiled: `ibr.probe.probe` (which
        the ``ibr-harness`` commands pass) calls its functions and renders its merge on tiny views, so that
        they fail now rather than in a run. It lives above this module (it renders through `ibr.merge`).

    Returns
    -------
    tuple of str
        The names it registered, in its order.

    Raises
    ------
    InputError
        The file is missing, not a regular file of at most `ibr.files.PLUGIN_LIMIT` bytes, fails to import,
        registers nothing, an invalid, clashing or reserved strategy, or GLSL that does not compile; it takes
        out or replaces a strategy registered before it (a built-in above all); or ``probe`` raises one
        (`ibr.probe.probe`: the strategy's ``nodes`` or ``weights`` fail, or its merge is not finite). The
        registry is then as it was before.
    """
    p = Path(path)
    if not p.exists() or p.suffix != ".py":
        raise InputError(f"plugin {p} is not a Python file; pass the path of a .py file that calls "
                         f"ibr.register_strategy")
    before = dict(_REGISTRY)
    try:
        _import_file(p)
        gone = next((n for n, s in before.items() if _REGISTRY.get(n) is not s), None)
        if gone is not None:
            raise InputError(f"plugin {p} took out or replaced the strategy {gone!r} ({before[gone].source}); a "
                             f"plugin only adds strategies: pick another name for yours")
        added = tuple(n for n in _REGISTRY if n not in before)
        if not added:
            raise InputError(f"plugin {p} registered no strategy; call ibr.register_strategy(ibr.Strategy(...)) in it")
        digest = hashlib.sha256(read_regular(p, what="plugin", limit=PLUGIN_LIMIT)).hexdigest()
        for name in added:
            if name in reserved:
                raise InputError(f"plugin {p}: the name {name!r} is taken by a row of the harness's own; rename it")
            _REGISTRY[name] = replace(_REGISTRY[name], digest=digest)
        _check_plugin(p, [_REGISTRY[name] for name in added], probe)
    except BaseException:
        _REGISTRY.clear()
        _REGISTRY.update(before)
        raise
    return added


def _check_plugin(p: Path, added: Sequence[Strategy], probe: Callable[[Strategy], None] | None) -> None:
    """Compile the GLSL of each of plugin ``p``'s strategies ``added``, then run ``probe`` (if any) on each;
    their failures become `InputError`s naming ``p``."""
    checks = [(check_glsl, "")] + ([] if probe is None else [(probe, ", on the load probe")])
    for strategy in added:
        for check, stage in checks:
            try:
                check(strategy)
            except InputError as e:
                raise InputError(f"plugin {p}{stage}: {e}") from None


def _import_file(p: Path) -> None:
    """Run the module in file ``p``; its failures become one-line `InputError`s naming the file and line."""
    check_regular(p, what="plugin", limit=PLUGIN_LIMIT)
    module_name = f"ibr_plugin_{re.sub(r'[^0-9a-zA-Z_]', '_', p.stem)}_{abs(hash(str(p.resolve()))):x}"
    spec = importlib.util.spec_from_file_location(module_name, p)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module  # dataclasses and pickling look their module up here
    try:
        spec.loader.exec_module(module)
    except InputError as e:
        sys.modules.pop(module_name, None)
        raise InputError(f"plugin {p}: {e}") from None
    except (Exception, SystemExit) as e:  # a plugin's exit is its failure too: never the command's own status
        sys.modules.pop(module_name, None)
        frames = [f for f in traceback.extract_tb(e.__traceback__) if Path(f.filename) == p]
        line = getattr(e, "lineno", None) if isinstance(e, SyntaxError) else (frames[-1].lineno if frames else None)
        where = f" (line {line})" if line else ""
        if isinstance(e, SystemExit):
            raise InputError(f"plugin {p} exited while being imported{where} (sys.exit({e.code!r})); a plugin only "
                             "registers strategies: remove the exit") from None
        raise InputError(f"plugin {p} failed to import{where}: {type(e).__name__}: {e}; fix the file") from None


# ---- the built-ins -----------------------------------------------------------------------------

_LAYERING_GLSL = """\
// Layering: the first node (nearest first) with real geometry.
void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {
    for (int i = 0; i < n; ++i)
        if (s[i].real) { w[i] = 1.0; break; }
}
"""

_BINARY_GLSL = """\
// Of the close samples, the highest triangle quality |N.V| wins.
void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {
    int best = -1;
    float qb = -1.0;
    for (int i = 0; i < n; ++i)
        if (s[i].close && s[i].quality > qb) { qb = s[i].quality; best = i; }
    // A select per slot, not w[best]: softpipe writes an array element whose index differs between the
    // pixels of a 2x2 quad at one pixel's index for all four.
    for (int i = 0; i < n; ++i) w[i] = i == best ? 1.0 : 0.0;
}
"""

_QUALITY_GLSL = """\
// The close samples blend as sum(q p) / sum(q).
void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {
    for (int i = 0; i < n; ++i) w[i] = s[i].close ? s[i].quality : 0.0;
    normalize_weights(w, s);
}
"""

_QUALITY_NODE_GLSL = """\
// The close samples blend by quality times their node's weight.
void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {
    for (int i = 0; i < n; ++i) w[i] = s[i].close ? s[i].quality * s[i].weight : 0.0;
    normalize_weights(w, s);
}
"""

_SOFT_Z_GLSL = glsl_constants(SOFT_WEIGHT_FLOOR=tol.soft_weight_floor) + """\
// Every candidate: a soft depth test times (stretch x quality, nearest depth / depth) raised to
// exponents, times the node's weight (1 / camera distance, raised to its exponent).
void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {
    for (int i = 0; i < n; ++i) {
        if (!s[i].candidate) continue;
        float r = (s[i].depth - zmin) / (soft_sigma * zmin);
        w[i] = exp(-r * r) * pow(max(s[i].stretch * s[i].quality, SOFT_WEIGHT_FLOOR), soft_exp.x)
             * pow(zmin / s[i].depth, soft_exp.y) * s[i].weight;
    }
    normalize_weights(w, s);
}
"""

_DARSA = "Darsa et al. 1997, section "
BUILTINS = (
    Strategy("mesh_layering", _DARSA + "6.1", _LAYERING_GLSL, paper_fps=9.59, layered=True, bench_sweep=True),
    Strategy("binary_merge", _DARSA + "6.2", _BINARY_GLSL, paper_fps=4.27),
    Strategy("weighted_blending", _DARSA + "6.3", _QUALITY_GLSL, paper_fps=3.58),
    Strategy("positional_weighted", _DARSA + "6.4", _QUALITY_NODE_GLSL, weights=inverse_distance_weights,
             paper_fps=3.53, bench_sweep=True),
    Strategy("soft_z", "MPEG RVS (Fachada et al., ICIP 2018) / TMIV blending weights", _SOFT_Z_GLSL,
             weights=camera_distance_weights),
    Strategy("smooth_knn", "Unstructured Lumigraph Rendering (Buehler et al., SIGGRAPH 2001)", _QUALITY_NODE_GLSL,
             weights=knn_weights, nodes=knn_node_count),
)
"""The paper's four strategies (section 6), then two later ones; `ibr.merge` describes them."""
for _builtin in BUILTINS:
    register(_builtin)
