"""Renders on a Dask cluster: node faces, truth frames and noise-floor frames as tasks.

Where renders run is one seam. A command lists the renders it needs (`NodeJob`, `TruthJob`) and
hands them to its `Session` before its own work starts. Without a scheduler address the session
does nothing and the command renders in this process as it always has. With one (``--scheduler
ADDRESS``, else ``$IBR_HARNESS_SCHEDULER``; ``local`` starts a `distributed.LocalCluster` here), the
renders whose cache entries are missing become tasks, and the command then finds every image in the
cache:

- A task is a pure function of (scene spec and scene hash, node, faces and size or camera, seed, spp,
  variant) to arrays. The worker renders with `harness.render.mitsuba`'s own `render_node` and
  `render_truth` (cache off), so its images are a local render's, bit for bit.
- The scene's files (XML, includes, meshes, textures: `harness.scene.files`) travel as bytes, once per
  scene hash (`SceneBundle`, the result of a `scene_task` every render task of that hash depends on, so
  each worker fetches it once); XML files that name a file by an absolute path travel in a portable form
  that names it relative, which hashes the same. A worker unpacks them into a private temporary folder,
  checks that they hash to the scene hash, and keeps the loaded scene for the hash's later tasks
  (`harness.render.mitsuba` loads a scene once per process and hash). Workers need no shared file system.
- This process checks each image as it checks a fresh render of its own (`harness.render.mitsuba.store_render`)
  and writes it to the cache atomically as it arrives (`distributed.as_completed`), so a run cut
  short keeps what was finished.
- A worker that dies mid-task has the task run again on another (the scheduler does that), with the
  same result, since a render depends on its task alone. A lost scheduler, a scheduler without
  workers, or workers that cannot render the run's variant are a `UserError` (exit 2).
- Before the first task every worker is checked: the versions of `VERSIONED` equal to this
  process's, and a probe render with the run's variant (`harness.render.variant.renders`: workers with a
  GPU render ``cuda_ad_rgb`` when the run uses it).

No address means this process, not a local cluster: on one machine a `distributed.LocalCluster` is
slower, for short and long paths alike (``benchmarks/cluster_bench.py`` times a cold ``ibr-harness
render`` both ways). Mitsuba's LLVM backend already renders each image on every core, so worker processes
only add their start (a process, Mitsuba's import, the scene's load) and each image's trip through the
scheduler (the benchmark's overhead per task).
"""
from __future__ import annotations

import atexit
import contextlib
import ctypes
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from concurrent.futures import CancelledError
from dataclasses import dataclass, replace
from pathlib import Path, PurePosixPath
from typing import Callable, Iterator, Sequence

import numpy as np
from tqdm import tqdm

from harness.render.cache import Cache, CacheStats
from harness.errors import UserError
from harness.render.mitsuba import (RENDER_FORMAT, Slot, node_face_slot, render_node, render_truth, scene_hash,
                            store_render, truth_slot)
from harness.render.plan import RenderPlan, run_plan
from harness.scene.spec import PathSpec, SceneSpec
from harness.processes import PR_SET_PDEATHSIG
from ibr.camera import Camera

SCHEDULER_ENV = "IBR_HARNESS_SCHEDULER"
"""The environment variable naming the scheduler (``--scheduler`` wins over it)."""
LOCAL = "local"
"""The address that starts a `distributed.LocalCluster` on this machine for the command."""
CONNECT_TIMEOUT_S = 10.0
"""Default of ``--scheduler-timeout``: how long reaching a scheduler (its handshake included) may take."""
SCHEDULER_TIMEOUT_ENV = "IBR_HARNESS_SCHEDULER_TIMEOUT"
"""The environment variable for ``--scheduler-timeout`` (the option wins over it)."""
PROBE_S = 3.0
"""How long a render that failed as cancelled waits for the scheduler to answer before calling it lost."""
WORKER_WAIT_S = 30.0
"""How long to wait for a scheduler's first worker."""


# ---- what a command asks for ---------------------------------------------------------------

@dataclass(frozen=True)
class NodeJob:
    """Some faces of one node's cube map."""

    spec: SceneSpec
    """The scene (its render settings as the command renders them)."""
    node: int
    """Node index."""
    faces: tuple[bool, ...]
    """Which of the six faces (+X, -X, +Y, -Y, +Z, -Z)."""
    size: int
    """Face size in pixels (`harness.render.plan.node_face_sizes`)."""


@dataclass(frozen=True)
class TruthJob:
    """One ground-truth frame."""

    spec: SceneSpec
    """The scene."""
    camera: Camera
    """The frame's camera."""
    seed: int | None = None
    """Sampler seed (None: the scene's own; the noise floor's second render uses another)."""


Job = NodeJob | TruthJob


def node_jobs(spec: SceneSpec, faces: Sequence[Sequence[bool]], sizes: Sequence[int]) -> list[NodeJob]:
    """One job per node, for the faces ``faces[k]`` of node ``k`` at ``sizes[k]`` px."""
    return [NodeJob(spec=spec, node=k, faces=tuple(bool(x) for x in f), size=int(s))
            for k, (f, s) in enumerate(zip(faces, sizes)) if any(f)]


def truth_jobs(spec: SceneSpec, cameras: Sequence[Camera], *, seed: int | None = None) -> list[TruthJob]:
    """One job per camera."""
    return [TruthJob(spec=spec, camera=c, seed=seed) for c in cameras]


def plan_jobs(spec: SceneSpec, plan: RenderPlan) -> list[Job]:
    """Every render of ``plan`` (`harness.render.plan.run_plan`) as jobs: the node faces, each frame's truth and
    the noise floor's second renders."""
    noise = [plan.cameras[i] for i in plan.noise_frames]
    return [*node_jobs(spec, plan.faces, plan.face_sizes), *truth_jobs(spec, plan.cameras),
            *truth_jobs(spec, noise, seed=plan.noise_seed)]


# ---- what travels ----------------------------------------------------------------------------

@dataclass(frozen=True)
class SceneBundle:
    """Every file Mitsuba loads for a scene, as bytes: what a worker unpacks into a folder of its own."""

    scene_hash: str
    """`harness.render.mitsuba.scene_hash` of the files; the worker checks its unpacked copy against it."""
    xml: str
    """The main scene file's name in the bundle ('/'-separated, relative)."""
    files: tuple[tuple[str, bytes], ...]
    """(name, content) of every file, the main one included; names keep the files' relative places."""


def bundle(spec: SceneSpec) -> SceneBundle:
    """The files of ``spec``'s Mitsuba scene, named relative to the folder that holds them all; its XML files in
    their portable form (`harness.scene.files.SceneFiles.portable`: a file named by an absolute path is named
    relative instead, so the worker loads the copy that travelled)."""
    from harness.scene.files import content_hash, scene_files

    files = scene_files(Path(spec.mitsuba))
    root = Path(os.path.commonpath([p.parent for p in files.all()]))
    name = lambda p: p.relative_to(root).as_posix()  # noqa: E731
    return SceneBundle(scene_hash=content_hash(files), xml=name(files.xml),
                       files=tuple((name(p), files.read(p)) for p in files.all()))


@dataclass(frozen=True)
class _Task:
    """One job for a worker, with the variant it renders in."""

    job: Job
    """What to render (a node job lists only the faces missing from the cache)."""
    variant: str
    """Mitsuba variant."""


@dataclass(frozen=True, eq=False)
class Image:
    """One rendered image's arrays, as `harness.render.mitsuba` makes them."""

    color: np.ndarray
    """Linear RGB, float32 (H, W, 3)."""
    depth: np.ndarray
    """Planar depth, float32 (H, W); +inf for background."""
    hit: np.ndarray
    """Where the pixel-centre ray hits geometry, bool (H, W)."""
    normal: np.ndarray
    """World-space normal, float32 (H, W, 3)."""


@dataclass(frozen=True, eq=False)
class Rendered:
    """What a task returns."""

    images: tuple[Image, ...]
    """A node job's faces in face order, or the one truth frame."""
    seconds: float
    """Mitsuba's time on the worker."""


@dataclass(frozen=True)
class WorkerReport:
    """What a worker says about itself before it takes tasks."""

    versions: tuple[tuple[str, str], ...]
    """(package, version) of each of `VERSIONED`."""
    renders: bool
    """Whether a probe render with the run's variant succeeds there."""


VERSIONED = ("ibr-harness", "render format", "mitsuba", "drjit", "numpy")
"""What must be the same on every worker as here: each changes pixels or sampler seeds."""


def _versions() -> tuple[tuple[str, str], ...]:
    import drjit
    import mitsuba

    import harness

    found = (harness.__version__, str(RENDER_FORMAT), mitsuba.__version__, drjit.__version__, np.__version__)
    return tuple(zip(VERSIONED, found))


# ---- on a worker -----------------------------------------------------------------------------

_WORKER_LOCK = threading.Lock()
"""One render at a time per worker process: Mitsuba's variant is process-wide."""
_UNPACKED: dict[str, Path] = {}
"""Main scene file of each scene hash unpacked in this worker process."""


def _worker():
    """The Dask worker this code runs in, or None."""
    from distributed import get_worker

    try:
        return get_worker()
    except ValueError:
        return None


def _here() -> str:
    w = _worker()
    return "this process" if w is None else w.address


def _private_folder() -> Path:
    """A new folder of this process's own: in a worker, inside its local directory, which Dask removes
    even after the worker was killed (the next worker on the machine sweeps it)."""
    w = _worker()
    folder = Path(tempfile.mkdtemp(prefix="ibr-harness-scene-", dir=None if w is None else w.local_directory))
    atexit.register(shutil.rmtree, folder, True)
    return folder


def _bundle_path(folder: Path, name: str) -> Path:
    p = PurePosixPath(name)
    if p.is_absolute() or not p.parts or ".." in p.parts:
        raise UserError(f"a scene bundle names the file {name!r}, outside its folder; rebuild it with "
                        "harness.render.cluster.bundle")
    return folder.joinpath(*p.parts)


def unpack(b: SceneBundle) -> Path:
    """The main scene file of ``b`` in this process's private copy (unpacked on first use, hash checked)."""
    from harness.scene.files import content_hash, scene_files

    if b.scene_hash not in _UNPACKED:
        folder = _private_folder()
        for name, data in b.files:
            target = _bundle_path(folder, name)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        xml = _bundle_path(folder, b.xml)
        got = content_hash(scene_files(xml))
        if got != b.scene_hash:
            raise UserError(f"the scene's files unpacked on Dask worker {_here()} hash to {got[:12]}..., not "
                            f"{b.scene_hash[:12]}...; run the same ibr-harness version there")
        _UNPACKED[b.scene_hash] = xml
    return _UNPACKED[b.scene_hash]


def scene_task(b: SceneBundle) -> SceneBundle:
    """The task that hands a scene's files to the render tasks of its hash (each worker fetches it once)."""
    return b


def worker_report(variant: str) -> WorkerReport:
    """This process's `WorkerReport` for ``variant`` (run on each worker by `check_workers`)."""
    from harness.render.variant import renders

    return WorkerReport(versions=_versions(), renders=renders(variant))


def render_task(task: _Task, scene: SceneBundle) -> Rendered:
    """A worker's task: render ``task.job`` from the scene files ``scene`` (no cache)."""
    from harness.render.variant import renders

    with _WORKER_LOCK:
        if not renders(task.variant):
            raise UserError(f"Dask worker {_here()} cannot render Mitsuba variant {task.variant}; install "
                            "libllvm19 there (llvm_ad_rgb), give it a GPU (cuda_ad_rgb), or pass another --variant")
        job = task.job
        spec = replace(job.spec, mitsuba=unpack(scene))
        t0 = time.perf_counter()
        if isinstance(job, NodeJob):
            n = render_node(spec, job.node, faces=job.faces, size=job.size, variant=task.variant, cache=Cache(None))
            return Rendered(images=tuple(Image(color=n.color[f], depth=n.depth[f], hit=n.hit[f], normal=n.normal[f])
                                         for f in range(6) if job.faces[f]), seconds=time.perf_counter() - t0)
        f = render_truth(spec, job.camera, variant=task.variant, cache=Cache(None), seed=job.seed)
        return Rendered(images=(Image(color=f.color, depth=f.depth, hit=f.hit, normal=f.normal),),
                        seconds=float(f.meta["render_seconds"]))


# ---- on the client ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _Pending:
    """A task to send and the cache slots of its images, in order."""

    task: _Task
    """The task."""
    slots: tuple[Slot, ...]
    """Where each image the task returns goes."""


def _slots(job: Job, variant: str) -> dict:
    """The cache slots of ``job``'s images, by face (a node's rendered faces) or 0 (a truth frame)."""
    if isinstance(job, NodeJob):
        return {f: node_face_slot(job.spec, job.node, f, size=job.size, variant=variant)
                for f in range(6) if job.faces[f]}
    return {0: truth_slot(job.spec, job.camera, variant=variant, seed=job.seed)}


def _pending(jobs: Sequence[Job], variant: str, cache: Cache) -> list[_Pending]:
    """The tasks for the images of ``jobs`` that the cache lacks (each image once)."""
    seen, out = set(), []
    for job in jobs:
        slots = _slots(job, variant)
        # Presence only: the command checks each entry when it reads it, and renders one that fails itself.
        todo = {f: s for f, s in slots.items() if s.key not in seen and not cache.holds(s.key)}
        seen.update(s.key for s in slots.values())
        if todo:
            if isinstance(job, NodeJob):
                job = replace(job, faces=tuple(f in todo for f in range(6)))
            out.append(_Pending(task=_Task(job=job, variant=variant), slots=tuple(todo.values())))
    return out


def render_counts(jobs: Sequence[Job], *, variant: str, cache: Cache) -> tuple[int, int]:
    """How many of the images ``jobs`` read the cache lacks, and how many they read in all (each image once)."""
    keys = {s.key for job in jobs for s in _slots(job, variant).values()}
    return sum(not cache.holds(k) for k in keys), len(keys)


def _store(p: _Pending, rendered: Rendered, cache: Cache, address: str) -> None:
    """Check and store each image of a finished task."""
    if len(rendered.images) != len(p.slots):
        raise UserError(f"a Dask worker of {address} returned {len(rendered.images)} images for {len(p.slots)}; "
                        "run the same ibr-harness version there")
    truth = isinstance(p.task.job, TruthJob)
    for slot, im in zip(p.slots, rendered.images):
        h, w = slot.expect.shape
        shapes = tuple(np.shape(a) for a in (im.color, im.depth, im.hit, im.normal))
        if shapes != ((h, w, 3), (h, w), (h, w), (h, w, 3)):
            raise UserError(f"a Dask worker of {address} returned {slot.what} with arrays of {shapes}, expected "
                            f"{h}x{w} pixels; run the same ibr-harness version there")
        store_render(p.task.job.spec, slot, cache, im.color, im.depth, im.hit, im.normal,
                     seconds=rendered.seconds if truth else None)


class Session:
    """Where a command's renders happen: in this process (no scheduler), or on a Dask cluster."""

    def __init__(self, cache: Cache, client=None, *, address: str | None = None, variant: str | None = None,
                 quiet: bool = False) -> None:
        self.cache = cache
        """The cache the command reads (a temporary one when the command's is off and a cluster renders)."""
        self.address = address
        """The scheduler's address (`LOCAL` for a local cluster); None in-process."""
        self._client, self._variant, self._quiet = client, variant, quiet
        self._scenes: dict[str, object] = {}  # scene hash -> the future of its `scene_task`

    def prefetch(self, jobs: Sequence[Job]) -> int:
        """Render on the cluster the images of ``jobs`` the cache lacks, storing each as it arrives; returns
        how many were rendered (0 in-process: the command renders them itself)."""
        if self._client is None:
            return 0
        pending = _pending(jobs, self._variant, self.cache)
        if not pending:
            return 0
        futures = {self._submit(p): p for p in pending}
        total = sum(len(p.slots) for p in pending)
        with tqdm(total=total, desc=f"renders on {self.address}", unit="img",
                  disable=True if self._quiet else None) as bar:
            self._collect(futures, bar)
        # The command reads each of these entries once more: a render here counts as the miss it
        # would have been in-process, not as a hit.
        s = self.cache.stats
        self.cache.stats = CacheStats(hits=s.hits - total, misses=s.misses + total)
        return total

    def _submit(self, p: _Pending):
        h = scene_hash(p.task.job.spec)
        if h not in self._scenes:
            # A task, not scattered data: the scheduler keeps its recipe, so a copy lost with its worker is
            # made again (scattered data would be gone: Dask keeps one replica of what no task recomputes).
            self._scenes[h] = self._client.submit(scene_task, bundle(p.task.job.spec), key=f"ibr-scene-{uuid.uuid4().hex}")
        return self._client.submit(render_task, p.task, self._scenes[h], key=f"ibr-render-{uuid.uuid4().hex}")

    def _scheduler_answers(self) -> bool:
        """Whether the scheduler answers a request within `PROBE_S`."""
        try:
            self._client.sync(self._client.scheduler.identity, callback_timeout=PROBE_S)
        except Exception:  # noqa: BLE001 (every way of not answering, OSError to a timeout, means it is gone)
            return False
        return True

    def _collect(self, futures: dict, bar: tqdm) -> None:
        from distributed import KilledWorker, as_completed
        from distributed.comm import CommClosedError

        done = 0
        try:
            for fut in as_completed(futures, loop=self._client.loop):
                p = futures[fut]
                _store(p, fut.result(), self.cache, self.address)
                fut.release()
                done += len(p.slots)
                bar.update(len(p.slots))
        except (CancelledError, CommClosedError) as e:  # what a lost scheduler gives, to waiting and to fetching results
            kept = f"{done} of {bar.total} renders finished and are kept in the cache"
            # The client cancels every future when it loses the scheduler, and may still say "running" then:
            # ask the scheduler itself.
            lost = getattr(e, "reason", None) == "scheduler-connection-lost" or not self._scheduler_answers()
            if self._client.status == "running" and not lost:  # the scheduler is there: it gave a render up
                raise UserError(f"the Dask scheduler at {self.address} cancelled a render ({kept}); see its log, "
                                "then rerun: finished renders are not redone") from None
            raise UserError(f"lost the Dask scheduler at {self.address} ({kept}); start it again and rerun: finished "
                            "renders are not redone") from None
        except KilledWorker as e:
            raise UserError(f"a render killed Dask workers one after another on {self.address} ({e}); they may run "
                            "out of memory: lower the sizes or give the workers more") from None
        finally:
            left = [f for f in futures if not f.done()]
            if left and self._client.status == "running":
                self._client.cancel(left)


def scheduler_address(option: str | None) -> str | None:
    """``--scheduler``, else ``$IBR_HARNESS_SCHEDULER``, else None (render in this process)."""
    return option or os.environ.get(SCHEDULER_ENV) or None


def connect_timeout(option: str | float | None) -> float:
    """``--scheduler-timeout``, else ``$IBR_HARNESS_SCHEDULER_TIMEOUT``, else `CONNECT_TIMEOUT_S`: seconds, positive
    and finite (UserError otherwise)."""
    where, given = "--scheduler-timeout", option
    if given is None:
        where, given = f"${SCHEDULER_TIMEOUT_ENV}", os.environ.get(SCHEDULER_TIMEOUT_ENV) or None
    if given is None:
        return CONNECT_TIMEOUT_S
    try:
        seconds = float(given)
    except ValueError:
        seconds = math.nan
    if not (math.isfinite(seconds) and seconds > 0):
        raise UserError(f"{where} is {given!r}, not a number of seconds > 0; give one such as {CONNECT_TIMEOUT_S:g}")
    return seconds


def local_workers() -> int:
    """Workers of a local cluster: one per two cores (Mitsuba renders each image on several)."""
    return max(1, (os.cpu_count() or 1) // 2)


@contextlib.contextmanager
def session(option: str | None, *, variant: str, cache: Cache, quiet: bool = False,
            scheduler_timeout: float | None = None) -> Iterator[Session]:
    """The `Session` a command renders through: on the scheduler `scheduler_address` names (reached within
    `connect_timeout` of ``scheduler_timeout``; its workers checked by `check_workers`), else in this process.
    A disabled cache becomes a temporary one on a cluster (the images must reach the command somehow), removed
    when this process ends."""
    address = scheduler_address(option)
    if address is None:
        yield Session(cache)
        return
    with _quiet_dask(), _client(address, connect_timeout(scheduler_timeout)) as client:
        check_workers(client, variant, address)
        yield Session(_usable(cache), client, address=address, variant=variant, quiet=quiet)


def prefetch(option: str | None, jobs: Callable[[], Sequence[Job]], *, variant: str, cache: Cache,
             quiet: bool = False, scheduler_timeout: float | None = None) -> Cache:
    """Render ``jobs()`` on the scheduler ``option`` names (`session`); returns the cache the command then
    reads them from. No scheduler: nothing happens (``jobs`` is not called) and ``cache`` is returned; nothing
    missing from the cache: the scheduler is not even contacted."""
    if scheduler_address(option) is None:
        return cache
    cache, planned = _usable(cache), jobs()
    if _pending(planned, variant, cache):
        with session(option, variant=variant, cache=cache, quiet=quiet, scheduler_timeout=scheduler_timeout) as s:
            s.prefetch(planned)
    return cache


def prefetch_render(option: str | None, spec: SceneSpec, faces, sizes, paths: Sequence[PathSpec], *, variant: str,
                    cache: Cache, quiet: bool = False, scheduler_timeout: float | None = None) -> Cache:
    """`prefetch` for ``ibr-harness render``: the nodes' ``faces`` at their ``sizes`` and every frame of ``paths``."""
    return prefetch(option, lambda: [*node_jobs(spec, faces, sizes), *(j for p in paths for j in truth_jobs(spec, p.cameras()))],
                    variant=variant, cache=cache, quiet=quiet, scheduler_timeout=scheduler_timeout)


def prefetch_run(option: str | None, spec: SceneSpec, path: PathSpec, *, noise_frames: int, nodes_per_view: int,
                 variant: str, cache: Cache, quiet: bool = False, scheduler_timeout: float | None = None,
                 supersample: int = 1) -> Cache:
    """`prefetch` for an evaluation of ``path`` (`harness.render.plan.run_plan`)."""
    return prefetch(option, lambda: plan_jobs(spec, run_plan(spec, path, noise_frames=noise_frames,
                                                             nodes_per_view=nodes_per_view, variant=variant,
                                                             supersample=supersample)),
                    variant=variant, cache=cache, quiet=quiet, scheduler_timeout=scheduler_timeout)


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Dask's own log lines off (a lost scheduler logs tracebacks): the command reports in one line."""
    import distributed  # noqa: F401 (its loggers exist once it is imported)

    logs = [logging.getLogger(n) for n in list(logging.root.manager.loggerDict) if n.split(".")[0] == "distributed"]
    levels = [log.level for log in logs]
    for log in logs:
        log.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for log, level in zip(logs, levels):
            log.setLevel(level)


def _unreachable(address: str, timeout_s: float, reason: str) -> UserError:
    return UserError(f"cannot reach a Dask scheduler at {address} within {timeout_s:g} s: {reason}; start one with "
                     f"`dask scheduler` or pass its address (--scheduler, ${SCHEDULER_ENV}; a slow one: "
                     "--scheduler-timeout)")


def _reach(address: str, timeout_s: float) -> None:
    """UserError unless a Dask scheduler at ``address`` answers within ``timeout_s``.

    `distributed.Client` bounds only the TCP connection: behind a listener that accepts and never answers (an
    HTTP server too, which waits for a request line) its handshake waits forever, and a malformed address leaves
    a half-made Client whose ``__del__`` waits and prints a traceback. So a bounded request comes first, on an
    event loop of its own.
    """
    import asyncio

    from distributed.comm import connect
    from distributed.security import Security

    async def identity():
        comm = await connect(address, timeout=timeout_s, **Security().get_connection_args("client"))
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    loop = asyncio.new_event_loop()  # closing it does not wait for a host name lookup still running
    try:
        found = loop.run_until_complete(asyncio.wait_for(identity(), timeout_s))
    except Exception as e:  # noqa: BLE001 (a peer that is not a scheduler fails the reply in any way: an HTTP
        # answer read as a frame length is a MemoryError, a short one a struct.error)
        reason = " ".join(str(e).split())[:120] or type(e).__name__
        raise _unreachable(address, timeout_s, "no answer as one" if isinstance(e, TimeoutError) else reason) from None
    finally:
        loop.close()
    kind = found.get("type") if isinstance(found, dict) else None
    if kind != "Scheduler":
        raise _unreachable(address, timeout_s, f"what answers there is {'a Dask ' + str(kind) if kind else 'not Dask'}")


@contextlib.contextmanager
def _client(address: str, timeout_s: float):
    from distributed import Client, LocalCluster

    if address == LOCAL:
        with LocalCluster(n_workers=local_workers(), threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=logging.ERROR) as local, Client(local, set_as_default=False) as client:
            yield client
        return
    _reach(address, timeout_s)
    try:
        client = Client(address, timeout=timeout_s, set_as_default=False)
    except OSError as e:  # gone since it answered; a failed Client closes itself
        raise _unreachable(address, timeout_s, " ".join(str(e).split())[:120]) from None
    try:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise UserError(f"the Dask scheduler at {address} has no workers after {WORKER_WAIT_S:g} s; start "
                            f"`dask worker {address}` on the machines that render") from None
        yield client
    finally:
        with contextlib.suppress(Exception):  # after a lost scheduler, closing fails in many ways
            client.close(timeout=2)


def _usable(cache: Cache) -> Cache:
    if cache.root is not None:
        return cache
    tmp = tempfile.mkdtemp(prefix="ibr-harness-cache-")
    atexit.register(shutil.rmtree, tmp, True)
    return Cache(tmp)


def check_workers(client, variant: str, address: str) -> None:
    """UserError unless every worker of ``client`` runs this process's `VERSIONED` and renders ``variant``."""
    try:
        reports = client.run(worker_report, variant)
    except ImportError as e:
        raise UserError(f"Dask workers at {address} cannot import ibr-harness ({e}); install this package, with its "
                        "dependencies, on every worker") from None
    mine = _versions()
    wrong = [f"{addr}: " + ", ".join(f"{n} {v} (here {m})" for (n, v), (_, m) in zip(r.versions, mine) if v != m)
             for addr, r in reports.items() if r.versions != mine]
    if wrong:
        raise UserError(f"Dask workers run other versions than this process ({'; '.join(wrong[:3])}); install the "
                        "same ibr-harness, Mitsuba, Dr.Jit and numpy on every worker")
    cannot = [addr for addr, r in reports.items() if not r.renders]
    if cannot:
        raise UserError(f"Dask workers {', '.join(cannot[:3])} cannot render Mitsuba variant {variant}; install "
                        "libllvm19 there (llvm_ad_rgb), give them a GPU (cuda_ad_rgb), or pass another --variant")


@contextlib.contextmanager
def exported(option: str | None, scheduler_timeout: float | None = None) -> Iterator[None]:
    """``$IBR_HARNESS_SCHEDULER`` set to ``option`` and ``$IBR_HARNESS_SCHEDULER_TIMEOUT`` to ``scheduler_timeout``
    (each when given) for the commands this process starts, then put back."""
    values = {SCHEDULER_ENV: option,
              SCHEDULER_TIMEOUT_ENV: None if scheduler_timeout is None else repr(scheduler_timeout)}
    before = {name: os.environ.get(name) for name, value in values.items() if value is not None}
    for name in before:
        os.environ[name] = values[name]
    try:
        yield
    finally:
        for name, value in before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


# ---- a cluster of processes on this machine (tests and benchmarks) ----------------------------

@dataclass(frozen=True, eq=False)
class Processes:
    """A ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1, as `spawn` starts them."""

    address: str
    """The scheduler's address (``tcp://127.0.0.1:PORT``)."""
    scheduler: subprocess.Popen
    """The scheduler process."""
    workers: tuple[subprocess.Popen, ...]
    """The worker processes (no nanny: ending one ends the worker), named ``w0``, ``w1``, ..."""


def _scheduler_address(scheduler: subprocess.Popen, file: Path, ready_s: float) -> str:
    """The address a scheduler started with ``--port 0 --scheduler-file FILE`` listens on, once it has written it.

    The scheduler picks its own port: one picked here and handed over could be taken by another process (a
    worker of another cluster) before the scheduler binds it."""
    deadline = time.monotonic() + ready_s
    while True:
        with contextlib.suppress(OSError, ValueError, KeyError):  # not there yet, or still being written
            return str(json.loads(file.read_text())["address"])
        if scheduler.poll() is not None:
            raise RuntimeError(f"the dask scheduler exited with {scheduler.returncode} before it listened")
        if time.monotonic() > deadline:
            raise TimeoutError(f"the dask scheduler wrote no address within {ready_s:.0f} s")
        time.sleep(0.05)


def _die_with_parent() -> None:
    """Child set-up: the kernel ends the process when its parent dies (Linux), so none outlives a killed test."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def _wait_for_workers(address: str, scheduler: subprocess.Popen, workers: int, ready_s: float) -> None:
    """Wait until ``workers`` workers have joined the scheduler just started at ``address``."""
    from distributed import Client

    deadline = time.monotonic() + ready_s
    while True:
        try:
            left = max(deadline - time.monotonic(), 1.0)
            with Client(address, timeout=left, set_as_default=False) as client:
                client.wait_for_workers(workers, timeout=left)
            return
        except OSError:  # distributed's CommClosedError included
            # A scheduler still starting can close a client's handshake (seen once in a loaded test run):
            # connect again while it lives and time is left.
            if scheduler.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.2)


@contextlib.contextmanager
def spawn(workers: int, *, logs: Path | None = None, ready_s: float = 120.0) -> Iterator[Processes]:
    """Start a ``dask scheduler`` and ``workers`` ``dask worker`` processes (one thread each) on 127.0.0.1,
    wait until every worker has joined, and stop them all on exit, however the block ends.

    ``logs``: a folder for their stderr (``scheduler.log``, ``w0.log``, ...); None discards it.
    """
    dask = [sys.executable, "-m", "dask"]
    procs: list[subprocess.Popen] = []
    with contextlib.ExitStack() as files:
        scheduler_file = Path(files.enter_context(tempfile.TemporaryDirectory(prefix="ibr-dask-"))) / "scheduler.json"
        def start(name: str, argv: list[str]) -> subprocess.Popen:
            err = subprocess.DEVNULL if logs is None else files.enter_context(open(Path(logs) / f"{name}.log", "w"))
            procs.append(subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                          preexec_fn=_die_with_parent))
            return procs[-1]

        try:
            sched = start("scheduler", [*dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                        "--scheduler-file", str(scheduler_file), "--no-dashboard",
                                        "--idle-timeout", "600"])
            address = _scheduler_address(sched, scheduler_file, ready_s)
            ws = tuple(start(f"w{i}", [*dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                                       "--no-nanny", "--no-dashboard", "--name", f"w{i}", "--death-timeout", "60"])
                       for i in range(workers))
            _wait_for_workers(address, sched, workers, ready_s)
            yield Processes(address=address, scheduler=sched, workers=ws)
        finally:
            for p in reversed(procs):  # workers, then the scheduler; SIGTERM first: a worker removes its files
                p.terminate()
            for p in reversed(procs):
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
