"""Large arrays handed to worker processes through shared memory, not through pickles.

A frame's display images are about 10 MB (eight 256 x 256 x 3 float64 arrays): pickling them for a scoring
worker costs the run's main process time on the path every frame waits for (`benchmarks/handoff_bench.py`
times it), and the pipe copies them twice more. Here the process that owns a `Handoff` copies the arrays
into one of a few shared-memory blocks it made (one copy, far cheaper), and the job carries only a
`SharedArrays`: the block's name and where each array lies. The worker maps the block once and reads
the arrays in place.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory

import numpy as np

_ALIGN = 64
"""Each array starts on a multiple of this many bytes (a cache line; what vector loads like)."""


@dataclass(frozen=True)
class SharedArrays:
    """Where a tuple of arrays lies in a shared block (picklable, a few hundred bytes)."""

    block: str
    """The `SharedMemory` block's name."""
    layout: tuple[tuple[int, tuple[int, ...], str], ...]
    """Each distinct array's (byte offset, shape, dtype string)."""
    index: tuple[int, ...]
    """For each array given, which distinct array it is: one array given twice is stored once."""

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays, as read-only views of the block (mapped once per process); an array that was given twice
        comes back as one object twice, so callers that share work between identical arrays by identity still do."""
        buf = _mapped(self.block).buf
        views = []
        for offset, shape, dtype in self.layout:
            a = np.ndarray(shape, dtype=np.dtype(dtype), buffer=buf, offset=offset)
            a.setflags(write=False)
            views.append(a)
        return tuple(views[i] for i in self.index)


_MAPPED: dict[str, SharedMemory] = {}
"""Blocks this process has mapped, by name (a worker keeps each until it ends)."""


def _mapped(name: str) -> SharedMemory:
    block = _MAPPED.get(name)
    if block is None:
        block = _MAPPED[name] = SharedMemory(name=name)
    return block


def _layout(arrays) -> tuple[list[np.ndarray], tuple[int, ...], list[int], int]:
    """The distinct arrays (by identity), each array's index among them, their offsets and the bytes needed."""
    distinct: list[np.ndarray] = []
    seen: dict[int, int] = {}
    index = []
    for a in arrays:
        if id(a) not in seen:
            seen[id(a)] = len(distinct)
            distinct.append(np.asarray(a))
        index.append(seen[id(a)])
    offsets, end = [], 0
    for a in distinct:
        offsets.append(end)
        end += -(-a.nbytes // _ALIGN) * _ALIGN
    return distinct, tuple(index), offsets, max(end, 1)


class Handoff:
    """``slots`` shared blocks, each holding one job's arrays until `release`; made (and unlinked, on `close`) by
    the process that sends the jobs. A block grows when a job needs more than it holds.

    Use as a context manager, or call `close`.
    """

    def __init__(self, slots: int) -> None:
        self._blocks: list[SharedMemory | None] = [None] * slots
        self._free = deque(range(slots))

    def put(self, arrays) -> tuple[int, SharedArrays]:
        """Copy ``arrays`` into a free block: the slot to `release` once the job is done, and the job's handle."""
        if not self._free:
            raise RuntimeError("every shared block holds a job still in flight: release slots as jobs finish")
        slot = self._free.popleft()
        distinct, index, offsets, size = _layout(arrays)
        block = self._blocks[slot]
        if block is None or block.size < size:
            if block is not None:
                block.close()
                block.unlink()
            block = self._blocks[slot] = SharedMemory(create=True, size=size)
        for a, offset in zip(distinct, offsets):
            np.ndarray(a.shape, dtype=a.dtype, buffer=block.buf, offset=offset)[...] = a
        layout = tuple((o, tuple(a.shape), a.dtype.str) for a, o in zip(distinct, offsets))
        return slot, SharedArrays(block=block.name, layout=layout, index=index)

    def release(self, slot: int) -> None:
        """Make ``slot``'s block free for the next job (its worker is done reading it)."""
        self._free.append(slot)

    def close(self) -> None:
        """Unlink every block (idempotent): workers that mapped one keep their mapping until they end."""
        for i, block in enumerate(self._blocks):
            if block is not None:
                block.close()
                block.unlink()
                self._blocks[i] = None
        self._free.clear()

    def __enter__(self) -> "Handoff":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
