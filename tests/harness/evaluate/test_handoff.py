"""harness.evaluate.handoff (arrays to worker processes through shared memory) and harness.processes' memory setting, in
real spawned worker processes."""
from __future__ import annotations

import subprocess
import sys
from multiprocessing.shared_memory import SharedMemory

import numpy as np
import pytest

from harness import REPO_ROOT
from harness.evaluate.handoff import Handoff, SharedArrays
from harness.processes import tied_pool


def _read_in_worker(arrays: SharedArrays) -> tuple[list[np.ndarray], list[int], bool]:
    """In a worker: copies of the arrays, which of them are one object, and whether any is writable."""
    got = arrays.arrays()
    return [a.copy() for a in got], [next(j for j, b in enumerate(got) if b is a) for a in got], \
        any(a.flags.writeable for a in got)


def test_arrays_reach_a_worker_whole_shared_once_and_read_only():
    rng = np.random.default_rng(0)
    image = rng.random((37, 23, 3))
    arrays = (image, rng.random((37, 23)).astype(np.float32), image, (rng.random((5, 7)) > 0.5),
              image[:, ::2])  # a strided view is stored contiguous
    with Handoff(2) as handoff, tied_pool(1) as pool:
        slot, shared = handoff.put(arrays)
        got, same, writable = pool.submit(_read_in_worker, shared).result()
        handoff.release(slot)
        # The same slot holds the next job (a bigger one: its block grows) and the worker reads that one.
        slot, bigger = handoff.put((np.arange(50_000.0),))
        np.testing.assert_array_equal(pool.submit(_read_in_worker, bigger).result()[0][0], np.arange(50_000.0))
        name = shared.block
    for a, b in zip(arrays, got):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert same == [0, 1, 0, 3, 4] and not writable  # the image given twice is one object in the worker
    assert len(shared.layout) == 4
    with pytest.raises(FileNotFoundError):  # closing the handoff unlinked its blocks
        SharedMemory(name=name)


def test_a_job_beyond_the_slots_is_our_bug_not_a_wait():
    with Handoff(1) as handoff:
        handoff.put((np.zeros(3),))
        with pytest.raises(RuntimeError, match="release slots as jobs finish"):
            handoff.put((np.zeros(3),))


_IN_HEAP = """
import numpy as np
from harness.processes import keep_freed_memory
if {keep}:
    keep_freed_memory()
def in_heap(a):
    lo, hi = next(line.split()[0].split("-") for line in open("/proc/self/maps") if line.rstrip().endswith("[heap]"))
    return int(lo, 16) <= a.ctypes.data < int(hi, 16)
for _ in range(3):
    a = np.ones(200_000)  # 1.6 MB: an image-sized temporary
    print(int(in_heap(a)))
    del a
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/maps (glibc's malloc on Linux)")
def test_keep_freed_memory_serves_image_sized_blocks_from_the_heap():
    def from_heap(keep: bool) -> list[int]:
        out = subprocess.run([sys.executable, "-c", _IN_HEAP.format(keep=keep)], capture_output=True, text=True,
                             check=True, cwd=REPO_ROOT).stdout
        return [int(x) for x in out.split()]

    # By default the first is a mapping of its own (unmapped again when freed, zero-filled again when next made).
    assert from_heap(False)[0] == 0
    assert from_heap(True) == [1, 1, 1]
