"""Worker processes that end when their parent does, however it ends (``kill -9`` included).

A pool's workers otherwise outlive a killed parent: re-parented to init, each holding its memory
and the multiprocessing resource tracker's pipe (so the tracker lives on too) for good.
"""
from __future__ import annotations

import ctypes
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

PR_SET_PDEATHSIG = 1
"""Linux prctl(2) option: the signal this process gets when its parent dies."""
WATCH_INTERVAL_S = 0.5
"""Where prctl is missing, how often a worker checks that its parent is alive."""
OMP_ENV = {"OMP_WAIT_POLICY": "PASSIVE", "OPENBLAS_NUM_THREADS": "1"}
"""Thread settings for processes that score: OpenMP threads (the SciPy stack's) otherwise spin between calls
and starve llvmpipe and each other (a warm run takes longer and scores the same: `ibr-harness bench` times
warm runs); OpenBLAS's threads spin-wait the same way, so an image-sized product runs faster on one thread
than on two on a loaded machine. Set before the runtimes load (the command line does it first thing); a
value the user set wins."""


def quiet_openmp() -> None:
    """Apply `OMP_ENV` to this process (and the processes it starts), unless the user set them."""
    for k, v in OMP_ENV.items():
        os.environ.setdefault(k, v)


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
"""glibc mallopt(3) parameters."""
HEAP_KEEP_BYTES = 256 << 20
"""Blocks below this size come from the heap, and freed memory up to it stays there (`keep_freed_memory`)."""


def keep_freed_memory() -> None:
    """Make glibc's malloc keep freed memory for the next allocation, instead of unmapping every large block.

    A frame's scoring allocates and frees tens of image-sized (0.5-1.5 MB) temporaries; by default glibc maps
    each one afresh and unmaps it when freed, and the kernel zero-fills its pages again on first touch: system
    time on every frame, a sizeable share of the scoring's CPU, that kept memory saves
    (`benchmarks/handoff_bench.py` measures both ways). Nothing happens off glibc."""
    try:
        libc = ctypes.CDLL(None)
        libc.mallopt(M_MMAP_THRESHOLD, HEAP_KEEP_BYTES)
        libc.mallopt(M_TRIM_THRESHOLD, HEAP_KEEP_BYTES)
    except (OSError, AttributeError):
        pass


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(WATCH_INTERVAL_S)
    os._exit(1)


def _tie_to_parent(parent: int) -> None:
    """Pool initializer: make the kernel (or, off Linux, a watchdog thread) end this worker with ``parent``,
    keep its OpenMP threads from spinning (`quiet_openmp`) and its freed memory for reuse (`keep_freed_memory`)."""
    quiet_openmp()
    keep_freed_memory()
    try:
        tied = ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL) == 0
    except (OSError, AttributeError):
        tied = False
    if not tied:
        threading.Thread(target=_watch, args=(parent,), daemon=True).start()
    if os.getppid() != parent:  # the parent died before the tie was made
        os._exit(1)


class TiedPool(ProcessPoolExecutor):
    """A process pool whose workers end with this process (`tied_pool`), and can be ended at once (`kill`)."""

    def kill(self) -> None:
        """Cancel what waits and kill the workers now, without waiting for their jobs (an interrupted run: a
        worker still loading the scorer would hold Ctrl-C up for seconds). Python 3.14's ``kill_workers``."""
        self.shutdown(wait=False, cancel_futures=True)
        for p in list((getattr(self, "_processes", None) or {}).values()):
            p.kill()


def tied_pool(workers: int) -> TiedPool:
    """A process pool of ``workers`` spawned processes tied to this one."""
    return TiedPool(workers, mp_context=get_context("spawn"), initializer=_tie_to_parent, initargs=(os.getpid(),))


class _Interrupts:
    """Ctrl-C and SIGTERM as this process has seen them (the command line's handler records them here)."""

    def __init__(self) -> None:
        self.pending = False
        """An interrupt arrived and the command has not yet stopped for it."""
        self.redelivering = False
        """The pending interrupt is being sent again (it arrived where it could not be raised)."""
        self.redelivery: threading.Timer | None = None
        """The timer that will send it again, until it has."""


INTERRUPTS = _Interrupts()
"""This process's interrupts: `harness.cli.interrupted` records them, `raise_if_interrupted` acts on them."""


def raise_if_interrupted() -> None:
    """KeyboardInterrupt if an interrupt is pending: a safe point, where a command that somehow lost the first
    KeyboardInterrupt (raised inside a callback whose exceptions are printed and dropped) stops after all."""
    if INTERRUPTS.pending and not INTERRUPTS.redelivering:
        if INTERRUPTS.redelivery is not None:  # raised here instead: it must not arrive a second time
            INTERRUPTS.redelivery.cancel()
            INTERRUPTS.redelivery = None
        raise KeyboardInterrupt


def safe_points(items):
    """``items``, with `raise_if_interrupted` before each: long loops stop at their next item."""
    for item in items:
        raise_if_interrupted()
        yield item
