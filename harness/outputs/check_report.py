"""check.html: what ``check --out DIR`` writes on a warning or failure, self-contained (images as data URIs,
no script, no network).

It holds the table of every check (passed, warned, failed, with the paired interval where there is one), the
per-frame drift from the baseline's frames (`harness.outputs.gate_frames.Drift`) and, for the frames that moved
most, each moved strategy's baseline synthesis, new synthesis and truth under one CSS-only flip toggle (radio
buttons: the three images stacked, one shown), with the difference and the FLIP maps of new against baseline;
and the exact command that rewrites the baseline.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.outputs.gate import Verdict
from harness.outputs.gate_frames import Drift
from harness.outputs.html import ENV, png_data_uri
from ibr.atomic import write_text_atomic
from ibr.display import encode_png, quantize

TEMPLATE = "check.html.j2"
"""The page's template (`harness.outputs.html.ENV`)."""
DIFF_GAIN = 4.0
"""The difference map shows this many times the largest channel's absolute 8-bit difference: drift between
platforms is a few codes, which unscaled reads as black."""
MIN_WIDTH = 256
"""Pictures narrower than this are shown enlarged, pixelated (a 64 px frame would be a thumbnail)."""


@dataclass(frozen=True)
class CheckRow:
    """One check in the table."""

    strategy: str
    """Strategy name."""
    metric: str
    """Metric or statistic."""
    baseline: float | None
    """The baseline's value."""
    current: float | None
    """This run's."""
    interval: str
    """The paired interval, this run minus the baseline, in words ('' without one)."""
    level: str
    """``pass``, ``warn`` or ``fail``."""
    note: str
    """Why."""


@dataclass(frozen=True)
class Moved:
    """One strategy on one frame that moved: the toggle's three images and the two maps, as data URIs."""

    frame: int
    """Frame index."""
    strategy: str
    """Strategy name."""
    caption: str
    """Its numbers against the baseline's synthesis."""
    baseline: str
    """The baseline's synthesis."""
    current: str
    """This run's."""
    truth: str
    """The truth."""
    diff: str
    """`DIFF_GAIN` x |new - baseline| (largest channel), magma."""
    flip: str
    """FLIP of new against baseline, magma."""


def _uri(rgb8: np.ndarray) -> str:
    return png_data_uri(encode_png(rgb8))


def _magma(values: np.ndarray) -> str:
    from matplotlib import colormaps

    return _uri(quantize(colormaps["magma"](np.clip(values, 0.0, 1.0))[..., :3]))


def _rows(v: Verdict) -> list[CheckRow]:
    out = []
    for f in v.findings:
        interval = "" if f.interval is None else f"[{f.interval[0]:+.4g}, {f.interval[1]:+.4g}]"
        level = "fail" if not f.passed else "warn" if f.warned else "pass"
        metric = f.metric if f.frame is None else f"{f.metric} (frame {f.frame})"
        out.append(CheckRow(strategy=f.strategy, metric=metric, baseline=f.baseline, current=f.current,
                       interval=interval, level=level, note=f.note))
    return out


def _moved(drift: Drift) -> list[Moved]:
    """The pictures of the frames that moved most, each strategy that changed there at 8 bits."""
    from harness.score import metrics

    store, run = drift.store, drift.collector
    kept = store.frames.tolist()
    out = []
    for i in drift.moved:
        k = kept.index(i)
        for d in (d for d in drift.deltas if d.frame == i and d.changed > 0):
            old = store.images[k, store.strategies.index(d.strategy)]
            new = run.images[i][run.strategies.index(d.strategy)]
            diff = np.abs(old.astype(np.int16) - new.astype(np.int16)).max(axis=-1) / 255.0 * DIFF_GAIN
            fmap = metrics.flip(old / 255.0, new / 255.0)[1]
            psnr = "equal" if d.psnr is None else f"{d.psnr:.2f} dB"
            out.append(Moved(frame=i, strategy=d.strategy, baseline=_uri(old), current=_uri(new),
                             truth=_uri(run.truth[i]), diff=_magma(diff), flip=_magma(fmap),
                             caption=f"FLIP {d.flip:.4f}, PSNR {psnr}, {d.changed:.2%} of pixels changed"))
    return out


def write_check_report(path: Path, verdict: Verdict, drift: Drift | None, command: str) -> Path:
    """Write check.html to ``path`` atomically; returns ``path``.

    Parameters
    ----------
    path : Path
        The page (``<out>/check.html``).
    verdict : Verdict
        The checks, their levels and the platform line.
    drift : Drift or None
        The per-frame drift (None: the baseline keeps no frames; the page says so).
    command : str
        The command that rewrites the baseline.
    """
    width = 0
    if drift is not None and drift.store.frames.size:
        width = int(drift.store.images.shape[3])
    html = ENV.get_template(TEMPLATE).render(
        v=verdict, rows=_rows(verdict), drift=drift, moved=[] if drift is None else _moved(drift),
        frames_line=(verdict.frames or {}).get("line", ""), command=command, gain=DIFF_GAIN,
        width=max(width, MIN_WIDTH) if width < MIN_WIDTH else width, pixelated=0 < width < MIN_WIDTH)
    write_text_atomic(path, html)
    return path
