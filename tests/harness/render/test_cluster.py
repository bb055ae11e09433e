"""Renders on Dask: a real ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1 against renders
in this process (pixel-identical files), a worker killed mid-task, a scheduler that goes away, and the
checks around them."""
from __future__ import annotations

import contextlib
import http.server
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from harness.render import cluster
from harness.render.cache import Cache
from harness.render.mitsuba import scene_hash
from harness.render.plan import run_plan
from harness.errors import UserError
from harness.scene.files import content_hash, scene_files
from harness.scene.spec import SCENES_DIR, load_scene
from harness.render.variant import FALLBACK, GPU, ORDER, PREFERRED, renders, resolve_variant
from ibr.exr import read_channels
from tests.harness.cli_helpers import run_cli

TIMING_HEADERS = {"ibr_render_seconds"}
"""Header values that record how long a render took, not what it is."""


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    """The torus scene (its XML names a PLY mesh, so the bundle carries a referenced file) at small sizes."""
    text = (SCENES_DIR / "torus.toml").read_text()
    text = text.replace('mitsuba = "torus.xml"', f'mitsuba = "{SCENES_DIR / "torus.xml"}"')
    text = text.replace("face_resolution = 128", "face_resolution = 32").replace("spp = 64", "spp = 4")
    text = text.replace("resolution = [128, 128]", "resolution = [64, 64]")
    toml = tmp_path_factory.mktemp("scene") / "small_torus.toml"
    toml.write_text(text)
    return toml


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory, mitsuba_variant):
    """The scene's render in this process: its output folder and its cache folder."""
    root = tmp_path_factory.mktemp("local")
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv(cluster.SCHEDULER_ENV, raising=False)
        assert _render(scene, root) == 0
    return root


@pytest.fixture(scope="module")
def workers(tmp_path_factory):
    """A scheduler and two workers for the tests that leave them running."""
    with cluster.spawn(2, logs=tmp_path_factory.mktemp("dask-logs")) as procs:
        yield procs


def _render(scene: Path, root: Path, *extra) -> int:
    from harness.cli import main

    return main(["render", str(scene), "--path", "default", "--out", str(root / "out"), "--cache-dir",
                 str(root / "cache"), "-q", *map(str, extra)])


def _files(folder: Path) -> dict[str, tuple[dict, dict]]:
    return {str(p.relative_to(folder)): read_channels(p) for p in sorted(folder.rglob("*.exr"))}


def _assert_identical(folder: Path, expected: Path) -> int:
    """Every EXR under ``folder`` equals the one under ``expected``, channel by channel and bit for bit;
    returns how many there are."""
    got, want = _files(folder), _files(expected)
    assert sorted(got) == sorted(want) and want
    for name, (header, channels) in got.items():
        w_header, w_channels = want[name]
        assert channels.keys() == w_channels.keys(), name
        for c in channels:
            assert np.array_equal(channels[c], w_channels[c]), f"{name} channel {c} differs"
        for k in header.keys() - TIMING_HEADERS:
            assert str(header[k]) == str(w_header[k]), f"{name} header {k}"
    return len(got)


def _worker_state() -> tuple[list[str], list[str]]:
    """On a worker: the scene hashes it unpacked, and those it loaded into Mitsuba."""
    from harness.render import mitsuba as render

    return sorted(cluster._UNPACKED), sorted({h for h, _ in render._SCENES})


def _scheduler_prefixes(address: str) -> set[str]:
    from distributed import Client

    with Client(address, set_as_default=False) as c:
        return set(c.run_on_scheduler(lambda dask_scheduler: list(dask_scheduler.task_prefixes)))


def test_renders_through_two_workers_are_pixel_identical_to_a_local_render(scene, reference, workers, tmp_path,
                                                                           monkeypatch, capsys):
    from distributed import Client

    capsys.readouterr()
    monkeypatch.setenv(cluster.SCHEDULER_ENV, workers.address)  # the variable names the scheduler, as --scheduler does
    assert _render(scene, tmp_path) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert _assert_identical(tmp_path / "out", reference / "out") == 2 + 24  # two nodes, 24 frames
    assert "ibr-render" in _scheduler_prefixes(workers.address)
    # Both workers rendered, and each loaded the scene once: one unpacked copy, one loaded scene.
    with Client(workers.address, set_as_default=False) as c:
        state = c.run(_worker_state)
    h = content_hash(scene_files(SCENES_DIR / "torus.xml"))
    assert list(state.values()) == [([h], [h])] * 2
    # Counted as a local render counts: every image rendered, none from the cache.
    rendered = int(line.split(": ")[1].split(" rendered")[0])
    assert rendered == len(Cache(tmp_path / "cache").entries()) and ", 0 from cache" in line
    # Everything cached: the scheduler is not needed, nor even contacted (nothing listens on port 1).
    monkeypatch.setenv(cluster.SCHEDULER_ENV, "tcp://127.0.0.1:1")
    assert _render(scene, tmp_path) == 0


def test_a_worker_killed_mid_task_is_replaced_and_the_results_are_identical(scene, reference, tmp_path, capsys):
    from distributed import Client

    with cluster.spawn(2, logs=tmp_path) as procs:
        with Client(procs.address, set_as_default=False) as c:
            c.register_plugin(_kill_the_scenes_sole_holder()({f"w{i}": p.pid for i, p in enumerate(procs.workers)}))
            rc = _render(scene, tmp_path, "--scheduler", procs.address)
            killed = c.run_on_scheduler(lambda dask_scheduler: dask_scheduler.plugins[KILL_PLUGIN].killed)
        assert rc == 0, capsys.readouterr().err
        assert killed and killed["tasks"] >= 1, f"killed {killed}: not the scene's only holder, mid-task"
        assert [p.poll() is not None for p in procs.workers] == [f"w{i}" == killed["worker"] for i in range(2)]
    assert _assert_identical(tmp_path / "out", reference / "out") == 2 + 24


KILL_PLUGIN = "kill-the-scenes-sole-holder"
"""The name of `_kill_the_scenes_sole_holder`'s plugin on the scheduler."""


def _kill_the_scenes_sole_holder() -> type:
    """The scheduler plugin class below; made when a test needs it, so that collecting this module does not
    import distributed (most of a second)."""
    from distributed.diagnostics.plugin import SchedulerPlugin

    class KillTheScenesSoleHolder(SchedulerPlugin):
        """On the scheduler: SIGKILL the worker that holds the only copy of the scene's files the moment it is
        given a render task, so the scene and that worker's tasks are lost together; records which worker and
        how many tasks it held. Deciding inside the scheduler's own transition makes this deterministic: polling
        from a client raced the second worker's fetch of the scene, which ends the window."""

        name = KILL_PLUGIN

        def __init__(self, pids: dict[str, int]):
            self.pids, self.killed = pids, None

        async def start(self, scheduler) -> None:
            self.scheduler = scheduler

        def transition(self, key, start, finish, *args, **kwargs) -> None:
            if self.killed is not None or finish != "processing" or not str(key).startswith("ibr-render-"):
                return
            ts = self.scheduler.tasks[key]
            holder = ts.processing_on
            scenes = [d for d in ts.dependencies if str(d.key).startswith("ibr-scene-")]
            if holder is not None and scenes and scenes[0].who_has == {holder}:
                os.kill(self.pids[holder.name], signal.SIGKILL)
                self.killed = {"worker": holder.name, "tasks": len(holder.processing)}

    return KillTheScenesSoleHolder


def test_a_lost_scheduler_is_one_line_exit_2_and_the_cache_keeps_what_was_finished(scene, reference, tmp_path,
                                                                                    mitsuba_variant):
    cache = tmp_path / "cache"
    with cluster.spawn(2, logs=tmp_path) as procs:
        # --variant: no variant probe (another interpreter that imports Mitsuba and renders) beside the command
        argv = [sys.executable, "-m", "harness.cli", "render", str(scene), "--path", "default", "--scheduler",
                procs.address, "--cache-dir", str(cache), "--out", str(tmp_path / "out"), "-q",
                "--variant", mitsuba_variant]
        run = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while run.poll() is None and len(Cache(cache).entries()) < 2:
            time.sleep(0.01)
        procs.scheduler.kill()
        _, err = run.communicate(timeout=120)
    assert run.returncode == 2, err
    assert len(err.strip().splitlines()) == 1 and "lost the Dask scheduler" in err, err
    kept, total = Cache(cache).entries(), len(Cache(reference / "cache").entries())
    assert 2 <= len(kept) < total and not Cache(cache).temp_files()
    for entry in kept:  # whole, and the very image a local render stores under that key
        header, channels = read_channels(entry)
        w_header, w_channels = read_channels(reference / "cache" / entry.parent.name / entry.name)
        assert header["ibr_cache_key"] == entry.stem
        assert all(np.array_equal(channels[c], w_channels[c]) for c in w_channels)


def test_an_unreachable_scheduler_is_one_line_exit_2(mitsuba_variant, tmp_path, capsys):
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc, _, err = run_cli(capsys, "render", "torus", "--path", "short", "--scheduler", f"tcp://127.0.0.1:{port}",
                         "--scheduler-timeout", "2", "--no-cache", "--out", tmp_path / "out")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "cannot reach a Dask scheduler" in err, err
    assert not (tmp_path / "out").exists()


@contextlib.contextmanager
def _not_a_scheduler(kind: str):
    """An address where no Dask scheduler answers: a listener that accepts and says nothing, an HTTP server
    (each in a thread of this process), or an address that is no address."""
    if kind == "garbage":
        yield "tcp://127.0.0.1:notaport"
        return
    if kind == "http":
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        try:
            yield f"tcp://127.0.0.1:{server.server_address[1]}"
        finally:
            server.shutdown()
            server.server_close()
        return
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        held: list[socket.socket] = []  # accepted and kept open, never read or written
        accepting = threading.Thread(target=_accept_forever, args=(listener, held))
        accepting.start()
        try:
            yield f"tcp://127.0.0.1:{listener.getsockname()[1]}"
        finally:
            listener.shutdown(socket.SHUT_RDWR)  # wakes the accept
            accepting.join()
            for conn in held:
                conn.close()


def _accept_forever(listener: socket.socket, held: list) -> None:
    with contextlib.suppress(OSError):  # the listener was shut down
        while True:
            held.append(listener.accept()[0])


SCHEDULER_TIMEOUT_S = 2
"""The --scheduler-timeout of the tests of addresses where no scheduler answers."""


@pytest.mark.parametrize("kind", ["silent", "http", "garbage"])
def test_an_address_that_is_no_scheduler_is_one_line_exit_2_within_the_timeout(kind, tmp_path, mitsuba_variant):
    with _not_a_scheduler(kind) as address:
        # --variant: the command starts no variant probe (a second interpreter that imports Mitsuba and renders)
        argv = [sys.executable, "-m", "harness.cli", "render", "torus", "--path", "short", "--no-cache", "--out",
                str(tmp_path / "out"), "--scheduler", address, "--scheduler-timeout", str(SCHEDULER_TIMEOUT_S),
                "--variant", mitsuba_variant]
        t0 = time.monotonic()
        # Interpreter start and the scene's checks take a few seconds of the bound; without one it hung.
        run = subprocess.run(argv, capture_output=True, text=True, timeout=SCHEDULER_TIMEOUT_S + 10)
    assert time.monotonic() - t0 < SCHEDULER_TIMEOUT_S + 10
    err = run.stderr
    assert run.returncode == 2 and len(err.strip().splitlines()) == 1, err
    assert f"cannot reach a Dask scheduler at {address} within {SCHEDULER_TIMEOUT_S} s" in err, err
    assert "Traceback" not in err and "Exception ignored" not in err


@pytest.mark.parametrize("value", ["0", "-1", "inf", "nan", "abc"])
def test_a_scheduler_timeout_that_is_no_positive_number_of_seconds_is_one_line_exit_2(value, tmp_path, capsys,
                                                                                      monkeypatch):
    rc, _, err = run_cli(capsys, "render", "torus", "--scheduler-timeout", value, "--out", tmp_path / "out")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and f"--scheduler-timeout is {value!r}" in err, err
    monkeypatch.setenv(cluster.SCHEDULER_TIMEOUT_ENV, value)
    rc, _, err = run_cli(capsys, "render", "torus", "--out", tmp_path / "out")
    assert rc == 2 and f"${cluster.SCHEDULER_TIMEOUT_ENV} is {value!r}" in err, err
    assert not (tmp_path / "out").exists()


def test_every_render_of_a_run_is_a_task(workers, mitsuba_variant, tmp_path):
    from harness.evaluate.config import RunConfig
    from harness.evaluate.run import evaluate
    from harness.render.mitsuba import effective_settings
    from harness.scene.spec import with_settings

    spec = effective_settings(with_settings(load_scene("torus"), face_resolution=32, spp=4), variant=mitsuba_variant)
    path, config = spec.path("short"), RunConfig(strategies=("mesh_layering",), workers=0, noise_frames=2)
    cache = Cache(tmp_path)
    jobs = cluster.plan_jobs(spec, run_plan(spec, path, noise_frames=config.noise_frames,
                                            nodes_per_view=config.nodes_drawn, variant=mitsuba_variant))
    with cluster.session(workers.address, variant=mitsuba_variant, cache=cache, quiet=True) as s:
        rendered = s.prefetch(jobs)
        assert s.prefetch(jobs) == 0  # all there now
    before = set(cache.entries())
    assert rendered == len(before) > path.frames + 2  # faces, frames, and the noise floor's second renders
    result = evaluate(spec, path, config=config, variant=mitsuba_variant, cache=cache, progress=False)
    kinds = {read_channels(p)[0]["ibr_kind"] for p in set(cache.entries()) - before}
    assert not kinds & {"node-face", "truth"}, "the run rendered an image that was not a task"
    assert result.noise_floor.frames == (0, path.frames - 1)


def test_a_suite_renders_on_the_cluster_and_scores_as_it_does_here(workers, mitsuba_variant, tmp_path, capsys):
    suite = tmp_path / "one.toml"
    suite.write_text('[suite]\nface_resolution = 32\nspp = 4\nstrategies = ["mesh_layering", "soft_z"]\n\n'
                     '[[run]]\nscenes = ["torus"]\npaths = ["short"]\n')
    docs = []
    for label, extra in (("here", ()), ("cluster", ("--scheduler", workers.address))):
        rc, _, err = run_cli(capsys, "suite", suite, "--out", tmp_path / label, "--cache-dir", tmp_path / f"c-{label}",
                             "--workers", "0", "-q", *extra)
        assert rc == 0, err
        docs.append(json.loads((tmp_path / label / "suite.json").read_text()))
    assert [r["strategies"] for r in docs[0]["runs"]] == [r["strategies"] for r in docs[1]["runs"]]
    assert docs[1]["runs"][0]["strategies"]["soft_z"]["psnr"] is not None


def test_workers_are_checked_before_any_task(workers, mitsuba_variant):
    from distributed import Client

    with Client(workers.address, set_as_default=False) as c:
        cluster.check_workers(c, mitsuba_variant, workers.address)
        if not renders(GPU):  # the workers run on this machine: no GPU here, none there
            with pytest.raises(UserError, match=f"cannot render Mitsuba variant {GPU}"):
                cluster.check_workers(c, GPU, workers.address)


def test_the_probe_picks_cuda_where_it_renders_else_llvm():
    probe = "import sys, mitsuba as mi; mi.set_variant(sys.argv[1]); mi.load_dict({'type': 'scene'})"
    cuda = subprocess.run([sys.executable, "-c", probe, GPU], capture_output=True).returncode == 0
    assert renders(GPU) == cuda
    assert resolve_variant() == (GPU if cuda else PREFERRED if renders(PREFERRED) else FALLBACK)


def test_a_probe_started_early_is_waited_for_and_answers_as_a_fresh_one(monkeypatch):
    from harness.render import variant

    fresh = {v: renders(v) for v in ORDER}
    monkeypatch.setattr(variant, "_probed", {})
    monkeypatch.setattr(variant, "_running", {})
    variant.start_probes()
    assert PREFERRED in variant._running  # started, nothing waited for it yet
    assert {v: renders(v) for v in ORDER} == fresh
    assert variant._running == {}  # each one waited for once, its answer kept
    variant.start_probes()  # nothing left to probe
    assert variant._running == {}


def test_a_bundle_unpacks_elsewhere_to_the_same_scene(tmp_path):
    spec = load_scene("torus")
    b = cluster.bundle(spec)
    assert sorted(name for name, _ in b.files) == ["torus.ply", "torus.xml"]
    xml = cluster.unpack(b)
    assert xml.parent != SCENES_DIR and (xml.parent / "torus.ply").read_bytes() == (SCENES_DIR / "torus.ply").read_bytes()
    assert content_hash(scene_files(xml)) == b.scene_hash == content_hash(scene_files(SCENES_DIR / "torus.xml"))


def test_a_bundle_that_does_not_hash_to_its_scene_is_refused():
    b = cluster.bundle(load_scene("torus"))
    tampered = tuple((n, d + b" " if n == "torus.ply" else d) for n, d in b.files)
    with pytest.raises(UserError, match="hash to"):
        cluster.unpack(replace(b, files=tampered, scene_hash="0" * 64))
    with pytest.raises(UserError, match="outside its folder"):
        cluster.unpack(replace(b, files=(("../torus.xml", b""),), scene_hash="1" * 64))


@pytest.fixture(scope="module")
def absolute_scene(scene, tmp_path_factory) -> Path:
    """`scene` with its XML in a folder of its own, naming the torus mesh (kept in another) by an absolute path."""
    meshes, folder = tmp_path_factory.mktemp("meshes"), tmp_path_factory.mktemp("absolute")
    (meshes / "torus.ply").write_bytes((SCENES_DIR / "torus.ply").read_bytes())
    xml = (SCENES_DIR / "torus.xml").read_text()
    assert xml.count('value="torus.ply"') == 1
    (folder / "torus.xml").write_text(xml.replace('value="torus.ply"', f'value="{meshes / "torus.ply"}"'))
    toml = folder / "small_torus.toml"
    toml.write_text(scene.read_text().replace(str(SCENES_DIR / "torus.xml"), str(folder / "torus.xml")))
    return toml


def test_a_scene_naming_a_file_by_an_absolute_path_unpacks_elsewhere_to_the_same_scene(absolute_scene):
    spec = load_scene(absolute_scene)
    b = cluster.bundle(spec)
    xml = cluster.unpack(b)
    unpacked = scene_files(xml)
    assert unpacked.data[0].is_relative_to(xml.parents[1]) and unpacked.data[0] != scene_files(spec.mitsuba).data[0]
    assert unpacked.data[0].read_bytes() == (SCENES_DIR / "torus.ply").read_bytes()
    assert not unpacked.portable  # nothing named by an absolute path is left
    assert content_hash(unpacked) == b.scene_hash == scene_hash(spec)


def test_a_scene_naming_a_file_by_an_absolute_path_renders_on_the_cluster_as_here(absolute_scene, workers, tmp_path,
                                                                                   monkeypatch):
    from distributed import Client

    monkeypatch.delenv(cluster.SCHEDULER_ENV, raising=False)
    assert _render(absolute_scene, tmp_path / "here") == 0
    assert _render(absolute_scene, tmp_path / "cluster", "--scheduler", workers.address) == 0
    assert _assert_identical(tmp_path / "cluster" / "out", tmp_path / "here" / "out") == 2 + 24
    # Each worker's copy of the files hashes to the scene's hash here, and is the scene it loaded.
    h = scene_hash(load_scene(absolute_scene))
    with Client(workers.address, set_as_default=False) as c:
        state = c.run(_worker_state)
    assert [h in unpacked and h in loaded for unpacked, loaded in state.values()] == [True, True]
