"""The frames a baseline keeps beside its numbers, and how far a run's synthesis drifted from them.

``check --update-baseline`` writes, next to the baseline JSON ``<stem>.json``, one file ``<stem>.frames.npz``
(`store_path`): one file rather than a folder of PNGs, because one rename replaces it whole (a folder would be
half old, half new after an interrupted rewrite), the JSON names it by its sha256 (`STORE_KEY`), so a stale or
edited store is found before it is read, and a reviewer sees one binary file change in a commit, not hundreds.
It holds (`FrameStore`):

- ``frames``: the kept frame indices, all of a path of at most `KEEP` frames, else `KEEP` evenly spaced ones
  and the run's worst frames (`kept_frames`; the worst come from the run's picture strips, which carry every
  strategy's image of them);
- ``images``: every strategy's display image of each kept frame in 8-bit sRGB (`ibr.display.quantize`: the
  8 bits ``--save-images`` writes), and ``truth``, the truth's, compressed (``numpy.savez_compressed``);
- ``digests``: per frame of the path (kept or not) and strategy, the sha256 of the exact float32 synthesis
  (`digest`), so "identical" means bit-identical, not only equal at 8 bits.

The store is untrusted on read (`read_store`): its sha256 must be the one its baseline names, its members'
sizes are checked before they are decompressed, and its shapes, dtypes and indices against the baseline's
frames, resolution and strategies; any fault is one `UserError` line whose fix is ``--update-baseline``.

A check collects the same numbers as it runs (`FrameCollector`, a `harness.evaluate.config.FrameWriter`) and
`compare_frames` turns the two into a `Drift`: per kept frame and strategy, FLIP and PSNR between the old and
the new synthesis and the changed-pixel fraction (at 8 bits), and per strategy how many frames of the path
are bit-identical.
"""
from __future__ import annotations

import hashlib
import io
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Mapping, Sequence

import numpy as np

from harness.errors import UserError
from ibr.atomic import atomic_path
from ibr.display import quantize
from ibr.files import read_regular

if TYPE_CHECKING:
    from harness.evaluate.results import RunResult
    from harness.evaluate.scoring import FrameSynthesis

SUFFIX = ".frames.npz"
"""What replaces a baseline's ``.json`` in the name of its frames store."""
STORE_KEY = "frames_store"
"""The baseline JSON's key naming its store: ``{"file": name, "sha256": hex, "platform": label}``."""
STORE_FORMAT = 1
"""Version of the store's layout."""
KEEP = 64
"""Frames a store keeps evenly spaced along a longer path (beside its worst frames)."""
MOVED = 4
"""Frames the report pictures: those that moved most."""
_DIGEST = 32
_FIX = "rewrite the baseline and its frames with --update-baseline"


def store_path(baseline: Path) -> Path:
    """The frames store of the baseline ``baseline`` (``b.json`` -> ``b.frames.npz``, in the same folder)."""
    baseline = Path(baseline)
    stem = baseline.name[:-len(".json")] if baseline.name.endswith(".json") else baseline.name
    return baseline.with_name(stem + SUFFIX)


def kept_frames(n: int, worst: Iterable[int] = ()) -> tuple[int, ...]:
    """The frames a store of an ``n``-frame path keeps: all of at most `KEEP`, else `KEEP` evenly spaced ones
    (first and last included) and ``worst``; sorted, each once."""
    if n <= KEEP:
        return tuple(range(n))
    even = np.rint(np.linspace(0, n - 1, KEEP)).astype(int)
    return tuple(sorted({*map(int, even), *(int(w) for w in worst if 0 <= w < n)}))


def digest(color: np.ndarray) -> bytes:
    """sha256 of a synthesis as float32, its shape included (two images of other shapes never match)."""
    a = np.ascontiguousarray(color, dtype=np.float32)
    return hashlib.sha256(repr(a.shape).encode() + a.tobytes()).digest()


class FrameCollector:
    """Keeps each frame's digests, and the 8-bit images of the frames in ``keep``, as the run synthesizes them."""

    def __init__(self, strategies: Sequence[str], keep: Iterable[int]) -> None:
        self.strategies = tuple(strategies)
        """The strategies in the order the frame's views come."""
        self.keep = frozenset(keep)
        """The frames whose images are kept."""
        self.digests: dict[int, tuple[bytes, ...]] = {}
        """Per frame, each strategy's `digest`."""
        self.images: dict[int, np.ndarray] = {}
        """Per kept frame, every strategy's display image, uint8 (S, H, W, 3)."""
        self.truth: dict[int, np.ndarray] = {}
        """Per kept frame, the truth's display image, uint8 (H, W, 3)."""

    def write(self, frame: int, synthesis: FrameSynthesis) -> None:
        """Keep frame ``frame``'s digests, and its images where it is kept."""
        views = synthesis.views[:len(self.strategies)]
        self.digests[frame] = tuple(digest(v.color) for v in views)
        if frame in self.keep:
            self.images[frame] = np.stack([quantize(d) for d in synthesis.job.images[:len(self.strategies)]])
            self.truth[frame] = quantize(synthesis.job.truth)


@dataclass(frozen=True, eq=False)
class FrameStore:
    """A baseline's frames (the module docstring)."""

    strategies: tuple[str, ...]
    """The strategies, in the order of the images' and digests' second axis."""
    frames: np.ndarray
    """The kept frame indices, sorted, int64 (K,)."""
    images: np.ndarray
    """Every strategy's display image of each kept frame, uint8 (K, S, H, W, 3)."""
    truth: np.ndarray
    """The truth's display image of each kept frame, uint8 (K, H, W, 3)."""
    digests: np.ndarray
    """Per frame of the path and strategy, the `digest` of the float32 synthesis, uint8 (N, S, 32)."""
    platform: str
    """Where the frames were synthesized (`harness.outputs.gate.Platform.label`)."""


def build_store(collector: FrameCollector, result: RunResult, platform: str) -> FrameStore:
    """The store of a run: the collector's frames, and on a path longer than `KEEP` its worst frames from the
    picture strips (they carry every strategy's image)."""
    worst = {s.frame: s for s in result.strips if "worst" in s.reason}
    keep = kept_frames(result.frames, worst)
    images, truth = [], []
    for i in keep:
        if i in collector.images:
            images.append(collector.images[i])
            truth.append(collector.truth[i])
        else:
            strip = worst[i]
            images.append(np.stack([quantize(s.image) for s in strip.strategies[:len(collector.strategies)]]))
            truth.append(quantize(strip.truth))
    digests = np.array([[np.frombuffer(d, np.uint8) for d in collector.digests[i]] for i in range(result.frames)],
                       dtype=np.uint8)
    return FrameStore(strategies=collector.strategies, frames=np.array(keep, dtype=np.int64),
                      images=np.stack(images), truth=np.stack(truth), digests=digests, platform=platform)


def write_store(path: Path, store: FrameStore) -> dict:
    """Write ``store`` atomically to ``path``; the reference the baseline JSON keeps under `STORE_KEY`."""
    buf = io.BytesIO()
    np.savez_compressed(buf, format=np.int64(STORE_FORMAT), strategies=np.array(store.strategies), frames=store.frames,
                        images=store.images, truth=store.truth, digests=store.digests,
                        platform=np.array(store.platform))
    data = buf.getvalue()
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return {"file": Path(path).name, "sha256": hashlib.sha256(data).hexdigest(), "platform": store.platform}


def check_reference(ref, source: str) -> str | None:
    """The sha256 a baseline's `STORE_KEY` entry names (None: it has none); UserError where it is malformed."""
    if ref is None:
        return None
    sha = ref.get("sha256") if isinstance(ref, Mapping) else None
    if not (isinstance(sha, str) and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha)):
        raise UserError(f"baseline {source}: '{STORE_KEY}' must be a table with the store's 'sha256' (64 hex "
                        f"digits); {_FIX}")
    return sha


def _members(data: bytes, path: Path, limits: Mapping[str, int]) -> dict[str, np.ndarray]:
    """The arrays of an npz, each member's uncompressed size checked against ``limits`` before it is read."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            infos = {i.filename.removesuffix(".npy"): i for i in z.infolist()}
            if set(infos) != set(limits):
                raise ValueError(f"members {sorted(infos)}, expected {sorted(limits)}")
            for name, info in infos.items():
                if info.file_size > limits[name]:
                    raise ValueError(f"member {name} is {info.file_size} bytes, at most {limits[name]} expected")
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {k: npz[k] for k in limits}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise UserError(f"frames store {path} is not a frames store ({str(e)[:80]}); {_FIX}") from None


def read_store(path: Path, *, sha256: str, strategies: Sequence[str], frames: int,
               resolution: tuple[int, int]) -> FrameStore:
    """The store in ``path``, checked whole against its baseline (the sha256 it names, its strategies, frames
    and (width, height)); UserError on any fault.

    Parameters
    ----------
    path : Path
        The store (`store_path` of the baseline).
    sha256 : str
        The digest the baseline names (`check_reference`).
    strategies : sequence of str
        The baseline's strategies; the store holds each.
    frames : int
        The path's frames.
    resolution : (int, int)
        The frames' (width, height).

    Returns
    -------
    FrameStore
        Its arrays, of the shapes and dtypes `FrameStore` names.
    """
    w, h = resolution
    s = len(strategies)
    image = h * w * 3
    limit = 1024 + frames * (s + 1) * image + frames * s * _DIGEST + 256 * (s + 1)
    try:
        data = read_regular(path, what="frames store", limit=limit, error=UserError)
    except FileNotFoundError:
        raise UserError(f"baseline names the frames store {path}, which does not exist; {_FIX}") from None
    if hashlib.sha256(data).hexdigest() != sha256:
        raise UserError(f"frames store {path} is not the one its baseline names (sha256 differs); {_FIX}")
    a = _members(data, path, {"format": 128 + 8, "strategies": 128 + 4 * 256 * s + 256, "frames": 128 + 8 * frames,
                              "images": 128 + frames * s * image, "truth": 128 + frames * image,
                              "digests": 128 + frames * s * _DIGEST, "platform": 128 + 4 * 4096})
    bad = lambda what: UserError(f"frames store {path}: {what}; {_FIX}")
    if a["format"].shape != () or a["format"].dtype != np.int64 or int(a["format"]) != STORE_FORMAT:
        raise bad(f"format is not {STORE_FORMAT}")
    names = a["strategies"]
    if names.ndim != 1 or names.dtype.kind != "U" or len(set(names.tolist())) != names.size or not set(
            strategies) <= set(names.tolist()):
        raise bad(f"its strategies are not the baseline's ({', '.join(strategies)})")
    idx, k, n_s = a["frames"], a["frames"].shape[0] if a["frames"].ndim == 1 else -1, names.size
    if idx.dtype != np.int64 or k < 1 or np.any(np.diff(idx) <= 0) or idx[0] < 0 or idx[-1] >= frames:
        raise bad(f"its frame indices are not sorted indices of the path's {frames} frames")
    for key, shape in (("images", (k, n_s, h, w, 3)), ("truth", (k, h, w, 3)), ("digests", (frames, n_s, _DIGEST))):
        if a[key].dtype != np.uint8 or a[key].shape != shape:
            raise bad(f"'{key}' is {a[key].dtype} {a[key].shape}, expected uint8 {shape}")
    if a["platform"].shape != () or a["platform"].dtype.kind != "U":
        raise bad("its platform is not a string")
    return FrameStore(strategies=tuple(names.tolist()), frames=idx, images=a["images"], truth=a["truth"],
                      digests=a["digests"], platform=str(a["platform"]))


@dataclass(frozen=True)
class FrameDelta:
    """One strategy on one kept frame: the new synthesis against the baseline's."""

    frame: int
    """Frame index."""
    strategy: str
    """Strategy name."""
    identical: bool
    """Whether the float32 syntheses are bit-identical (their digests agree)."""
    psnr: float | None
    """PSNR (dB) of the new 8-bit image against the baseline's; None where they are equal at 8 bits."""
    flip: float
    """Mean FLIP of the new 8-bit image against the baseline's (0 where equal at 8 bits)."""
    changed: float
    """Share of the frame's pixels whose 8-bit value changed in any channel."""


@dataclass(frozen=True)
class StrategyDrift:
    """One strategy's drift over the path."""

    strategy: str
    """Strategy name."""
    frames: int
    """Frames of the path compared by digest."""
    identical: int
    """Of them, bit-identical."""
    kept: int
    """Kept frames compared image against image."""
    flip_max: float
    """The most FLIP over the kept frames."""
    psnr_min: float | None
    """The least PSNR over the kept frames (None: every one equal at 8 bits)."""
    changed_max: float
    """The largest changed-pixel share over the kept frames."""


@dataclass(frozen=True, eq=False)
class Drift:
    """How far a run's synthesis is from its baseline's frames."""

    platform: str
    """Where the baseline's frames were made."""
    strategies: tuple[StrategyDrift, ...]
    """Per strategy of the store the run also synthesized."""
    deltas: tuple[FrameDelta, ...]
    """Per kept frame (outer) and strategy."""
    moved: tuple[int, ...]
    """The kept frames that moved most (by their largest FLIP over the strategies), at most `MOVED`; none where
    nothing moved at 8 bits."""
    store: FrameStore
    """The baseline's frames."""
    collector: FrameCollector
    """This run's."""

    @property
    def identical(self) -> bool:
        """Whether every frame of every strategy is bit-identical."""
        return all(s.identical == s.frames for s in self.strategies)

    def line(self) -> str:
        """The line ``check`` prints."""
        if self.identical:
            n = self.strategies[0].frames if self.strategies else 0
            return f"frames: identical: all {n} frames of {len(self.strategies)} strategies bit-identical to the baseline's"
        parts = []
        for s in self.strategies:
            if s.identical == s.frames:
                parts.append(f"{s.strategy} identical")
                continue
            psnr = "equal at 8 bits" if s.psnr_min is None else f"PSNR >= {s.psnr_min:.1f} dB"
            parts.append(f"{s.strategy} {s.frames - s.identical} of {s.frames} frames differ (FLIP <= "
                         f"{s.flip_max:.4f}, {psnr}, <= {s.changed_max:.2%} pixels changed)")
        return (f"frames: drift from the baseline's synthesis (made on {self.platform}): {'; '.join(parts)}"
                + (f"; moved most: frames {', '.join(map(str, self.moved))}" if self.moved else ""))

    def document(self) -> dict:
        """The drift as JSON (``check --json``'s ``frames``)."""
        num = lambda v: None if v is None or not math.isfinite(v) else v
        return {"available": True, "identical": self.identical, "platform": self.platform,
                "moved": list(self.moved), "line": self.line(),
                "strategies": [{"strategy": s.strategy, "frames": s.frames, "identical": s.identical,
                                "kept": s.kept, "flip_max": s.flip_max, "psnr_min": num(s.psnr_min),
                                "changed_max": s.changed_max} for s in self.strategies],
                "per_frame": [{"frame": d.frame, "strategy": d.strategy, "identical": d.identical,
                               "psnr": num(d.psnr), "flip": d.flip, "changed": d.changed} for d in self.deltas]}


def _delta(frame: int, strategy: str, identical: bool, old: np.ndarray, new: np.ndarray) -> FrameDelta:
    from harness.score import metrics

    changed = np.any(old != new, axis=-1)
    if identical or not changed.any():
        return FrameDelta(frame=frame, strategy=strategy, identical=identical, psnr=None, flip=0.0, changed=0.0)
    a, b = old.astype(np.float64) / 255.0, new.astype(np.float64) / 255.0
    return FrameDelta(frame=frame, strategy=strategy, identical=False,
                      psnr=metrics.psnr(a, b, data_range=1.0).value, flip=float(metrics.flip(a, b)[0].value),
                      changed=float(changed.mean()))


def compare_frames(store: FrameStore, collector: FrameCollector) -> Drift:
    """The drift of ``collector``'s run from ``store`` (the run synthesized every strategy of the baseline)."""
    names = [s for s in store.strategies if s in collector.strategies]
    col = {s: collector.strategies.index(s) for s in names}
    old = {s: store.strategies.index(s) for s in names}
    deltas = []
    for k, i in enumerate(store.frames.tolist()):
        for s in names:
            same = collector.digests[i][col[s]] == store.digests[i, old[s]].tobytes()
            deltas.append(_delta(i, s, same, store.images[k, old[s]], collector.images[i][col[s]]))
    out = []
    for s in names:
        mine = [d for d in deltas if d.strategy == s]
        same = sum(collector.digests[i][col[s]] == store.digests[i, old[s]].tobytes() for i in collector.digests)
        psnrs = [d.psnr for d in mine if d.psnr is not None]
        out.append(StrategyDrift(strategy=s, frames=len(collector.digests), identical=int(same), kept=len(mine),
                                 flip_max=max(d.flip for d in mine), psnr_min=min(psnrs) if psnrs else None,
                                 changed_max=max(d.changed for d in mine)))
    worst: dict[int, float] = {}
    for d in deltas:
        worst[d.frame] = max(worst.get(d.frame, 0.0), d.flip)
    moved = tuple(sorted((i for i in worst if worst[i] > 0), key=lambda i: (-worst[i], i))[:MOVED])
    return Drift(platform=store.platform, strategies=tuple(out), deltas=tuple(deltas), moved=moved, store=store,
                 collector=collector)


def collector_for(strategies: Sequence[str], frames: int, store: FrameStore | None, *,
                  update: bool) -> FrameCollector | None:
    """What a run keeps of its frames: for an update, the store's frames of a ``frames``-frame path (the worst come
    from the picture strips); for a check, the frames ``store`` holds; None for a check without a store, which has
    nothing to compare them with."""
    if not update and store is None:
        return None
    return FrameCollector(strategies, kept_frames(frames) if update else store.frames.tolist())

