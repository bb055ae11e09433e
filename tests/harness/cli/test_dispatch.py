"""The ``scenes`` and ``render`` subcommands: outputs, caching, face skipping, bad input, kills."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harness import REPO_ROOT
from harness.render.cache import Cache
from harness.cli import interrupted, main
from harness.processes import INTERRUPTS
from ibr.node import read_channels
from tests.harness.cli_helpers import run_cli
from tests.harness.scenes import NODES, PATHS, markers_xml, room_xml, write_scene

pytestmark = pytest.mark.slow  # every test runs an ibr-harness command, most of them render

REPO = REPO_ROOT


def outputs(folder: Path) -> dict:
    """Every EXR under ``folder`` by relative path: its channels."""
    return {str(p.relative_to(folder)): read_channels(p)[1] for p in sorted(folder.rglob("*.exr"))}


def assert_same_outputs(a: Path, b: Path) -> None:
    oa, ob = outputs(a), outputs(b)
    assert sorted(oa) == sorted(ob)
    for name in oa:
        for ch in oa[name]:
            np.testing.assert_array_equal(oa[name][ch], ob[name][ch], err_msg=f"{name}:{ch}")


@pytest.fixture()
def scene(tmp_path):
    return write_scene(tmp_path / "scene", room_xml(), nodes=NODES, paths=PATHS, face_resolution=16, spp=2)


def test_render_writes_nodes_and_truth_and_second_run_renders_nothing(scene, tmp_path, capsys, mitsuba_variant):
    common = ("--out", tmp_path / "out", "--cache-dir", tmp_path / "cache", "--variant", mitsuba_variant)
    rc, out, err = run_cli(capsys, "render", scene, *common)
    assert rc == 0, err
    # The two "turn" frames differ (slerp between keys); nothing was in the cache yet.
    assert "17 rendered, 0 from cache" in out, out  # 2 x 6 faces + 5 frames
    files = sorted(str(p.relative_to(tmp_path / "out")) for p in (tmp_path / "out").rglob("*.exr"))
    assert files == ["nodes/0.exr", "nodes/1.exr", "truth/short/0000.exr", "truth/short/0001.exr",
                     "truth/short/0002.exr", "truth/turn/0000.exr", "truth/turn/0001.exr"]
    rc, out, _ = run_cli(capsys, "render", scene, *common)
    assert rc == 0 and "0 rendered, 17 from cache" in out, out
    rc, out, _ = run_cli(capsys, "render", scene, "--no-cache", *common)
    assert rc == 0 and "17 rendered, 0 from cache" in out, out


def test_render_with_path_skips_unseen_faces_and_says_so(scene, tmp_path, capsys, mitsuba_variant):
    rc, out, err = run_cli(capsys, "render", scene, "--path", "short", "--out", tmp_path / "out",
                           "--no-cache", "--variant", mitsuba_variant)
    assert rc == 0, err
    assert "node 0: skipped faces" in out and "(not seen by path 'short')" in out and "-Z" in out.splitlines()[0]
    assert not (tmp_path / "out" / "truth" / "turn").exists()
    header, _ = read_channels(tmp_path / "out" / "nodes" / "0.exr")
    assert header["ibr_faces"] != "111111"


def _toml(tmp_path, body: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(body)
    return p


BAD = {
    "unknown scene": lambda t: ["no-such-scene"],
    "malformed TOML": lambda t: [_toml(t, "[scene\nmitsuba = 1")],
    "missing XML": lambda t: [_toml(t, '[scene]\nmitsuba = "nowhere.xml"\n[[node]]\ncenter = [0, 0, 0]\n')],
    "missing mesh": lambda t: [write_scene(t / "m", room_xml() + '<shape type="ply"><string name="filename" '
                                           'value="lost.ply"/></shape>', nodes=NODES)],
    "centre outside": lambda t: [write_scene(t / "o", room_xml(), nodes=[(0, 0, 0), (0, 50, 0)])],
    "unknown path": lambda t: [write_scene(t / "p", room_xml(), nodes=NODES), "--path", "nope"],
    "unknown variant": lambda t: [write_scene(t / "v", room_xml(), nodes=NODES), "--variant", "fancy_rgb"],
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, tmp_path, capsys, mitsuba_variant):
    argv = BAD[case](tmp_path)
    if "--variant" not in argv:
        argv += ["--variant", mitsuba_variant]
    rc, out, err = run_cli(capsys, "render", *argv, "--out", tmp_path / "out", "--cache-dir", tmp_path / "cache")
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ibr-harness: error: "), err
    assert "Traceback" not in err and "np." not in err  # numbers plain, never np.float64(...)
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_scenes_lists_every_builtin(capsys):
    from harness.scene.spec import builtin_names

    rc, out, err = run_cli(capsys, "scenes")
    assert rc == 0, err
    for name in builtin_names():
        assert name in out


def _cli(*argv) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "harness.cli", *map(str, argv)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stop_after_first_entry(proc: subprocess.Popen, cache: Path, sig: int) -> tuple[int, str]:
    deadline = time.time() + 120
    while proc.poll() is None and time.time() < deadline:
        if Cache(cache).entries():
            proc.send_signal(sig)
            break
        time.sleep(0.002)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.fixture()
def slow_scene(tmp_path):
    """Enough samples that the run takes a second or more after its first cache entry appears (14 renders of
    32 x 32 x 256 samples each, about 0.1 s apiece here), a window far wider than the 2 ms the test polls at;
    not so many that the three renders of a test take half a minute each, as 2048 spp did."""
    return write_scene(tmp_path / "slow", markers_xml(NODES[0]) + room_xml(), nodes=NODES, paths=PATHS[:1],
                       face_resolution=32, spp=256)


def test_kill_mid_render_leaves_a_usable_cache(slow_scene, tmp_path, mitsuba_variant):
    cache = tmp_path / "cache"
    args = ("render", slow_scene, "--cache-dir", cache, "--variant", mitsuba_variant)
    rc, _ = _stop_after_first_entry(_cli(*args, "--out", tmp_path / "killed"), cache, signal.SIGKILL)
    assert rc == -signal.SIGKILL, "the run finished before it could be killed: raise spp"
    entries = Cache(cache).entries()
    assert 1 <= len(entries) < 15
    # Whatever a killed writer leaves behind must never be taken for an entry.
    for e in entries:
        (e.parent / f".{e.name}.dead.tmp.exr").write_bytes(b"truncated")
    resumed = _cli(*args, "--out", tmp_path / "resumed")
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert f"{15 - len(entries)} rendered, {len(entries)} from cache" in out, out
    # The reference renders in this process: what is compared is the files, not how a process ends.
    assert main([*map(str, args[:2]), "--no-cache", "--variant", mitsuba_variant, "--out", str(tmp_path / "clean"),
                 "-q"]) == 0
    assert_same_outputs(tmp_path / "resumed", tmp_path / "clean")


def test_ctrl_c_exits_130_with_only_whole_files(slow_scene, tmp_path, mitsuba_variant):
    cache = tmp_path / "cache"
    proc = _cli("render", slow_scene, "--cache-dir", cache, "--variant", mitsuba_variant, "--out", tmp_path / "out")
    rc, err = _stop_after_first_entry(proc, cache, signal.SIGINT)
    assert rc == 130, err
    for p in list((tmp_path / "out").rglob("*")) + list(cache.rglob("*")):
        if p.is_file():
            assert not p.name.endswith(".tmp.exr"), p
            read_channels(p)  # every file left is a whole EXR


def test_version_and_verbosity_options(capsys):
    import harness

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"ibr-harness {harness.__version__}"
    for argv in (["-q", "scenes"], ["scenes", "-q"], ["-v", "scenes"], ["scenes", "-vv"]):
        assert main(argv) == 0, argv
    with pytest.raises(SystemExit) as e:
        main(["-q", "-v", "scenes"])
    assert e.value.code == 2 and "not allowed with" in capsys.readouterr().err


def test_mitsuba_warnings_only_with_verbose(capfd, mitsuba_variant):
    """Mitsuba's own log (C++, not Python's warnings): the sampler's spp rounding shows with -v only."""
    import mitsuba as mi

    def rounding_warning(*argv) -> str:
        assert main([*argv, "scenes"]) == 0
        capfd.readouterr()
        mi.load_dict({"type": "ldsampler", "sample_count": 5})  # rounds 5 up to 16, with a warning
        out, err = capfd.readouterr()
        return out + err

    assert "LowDiscrepancySampler" not in rounding_warning()
    assert "LowDiscrepancySampler" in rounding_warning("-v")
    assert "LowDiscrepancySampler" not in rounding_warning("-q")


def test_help_names_the_strategies_and_defaults(capsys):
    from ibr.merge import STRATEGIES

    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(s in text for s in STRATEGIES) and "(default: all of them)" in text
    assert "(default bottomup" in text and "the paper's is topdown" in text
    with pytest.raises(SystemExit):
        main(["scenes", "--help"])
    text = capsys.readouterr().out
    assert "--variant" not in text and "--cache-dir" not in text  # scenes renders nothing


def test_bench_takes_any_path_of_the_scene(tmp_path, capsys):
    from harness.measure.bench import full_plan, on_path, quick_plan
    from harness.scene.spec import load_scene

    spheres = load_scene("spheres")
    assert on_path(full_plan(), spheres, None).path == spheres.paths[0].name  # it has no path named paper
    assert on_path(quick_plan(), spheres, None).path == "short"
    assert on_path(full_plan(), spheres, "short").path == "short"
    rc, _, err = run_cli(capsys, "bench", "spheres", "--path", "nowhere", "--out", tmp_path / "out", "--cache-dir",
                         tmp_path / "cache")
    assert rc == 2 and "has no path 'nowhere'" in err


def test_a_signal_inside_a_c_callback_is_delivered_again_outside_it():
    """A KeyboardInterrupt raised in llvmlite's ctypes callbacks (numba loading or compiling code) would be printed
    and ignored, and leave numba's compiler broken: the handler sends the signal again instead, and it interrupts
    once the callback has returned."""
    callback = os.path.join(os.sep, "site-packages", "llvmlite", "binding", "executionengine.py")
    namespace = {"signal": signal, "sys": sys}
    exec(compile("def callback(handler):\n    handler(signal.SIGTERM, sys._getframe())\n", callback, "exec"), namespace)
    previous = signal.signal(signal.SIGTERM, interrupted)
    try:
        namespace["callback"](interrupted)  # returns: nothing raised inside the callback
        with pytest.raises(KeyboardInterrupt):
            time.sleep(5)  # the signal sent again arrives here
    finally:
        signal.signal(signal.SIGTERM, previous)
    INTERRUPTS.pending = False  # that one was handled (main does this as it returns)
    with pytest.raises(KeyboardInterrupt):
        interrupted(signal.SIGTERM, sys._getframe())
    INTERRUPTS.pending = False


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the drop this test makes
def test_an_interrupt_dropped_in_a_callback_stops_the_loop_at_its_next_item():
    """A KeyboardInterrupt raised inside ``__del__`` (or a weakref callback) is printed and dropped by Python; the
    handler has recorded it, so the next safe point raises it after all (before: the suite ran on)."""
    from harness.processes import safe_points

    class DropsIt:
        def __del__(self):
            signal.raise_signal(signal.SIGINT)  # the handler raises here, and Python ignores it

    previous = signal.signal(signal.SIGINT, interrupted)
    seen = []
    try:
        with pytest.raises(KeyboardInterrupt):
            for i in safe_points(range(5)):
                seen.append(i)
                if i == 1:
                    DropsIt()  # collected at once
    finally:
        signal.signal(signal.SIGINT, previous)
        INTERRUPTS.pending = False
    assert seen == [0, 1]


def test_a_second_ctrl_c_ends_the_process_at_once():
    # The first interrupt is being handled (a long cleanup swallows it here); the second must not wait for it.
    code = ("import os, signal, time\n"
            "from harness.cli import interrupted\n"
            "signal.signal(signal.SIGINT, interrupted)\n"
            "try:\n    os.kill(os.getpid(), signal.SIGINT); time.sleep(5)\nexcept KeyboardInterrupt:\n    pass\n"
            "os.kill(os.getpid(), signal.SIGINT)\ntime.sleep(20)\nprint('not reached')\n")
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 128 + signal.SIGINT and "not reached" not in p.stdout
    assert "interrupted again; stopping at once" in p.stderr and "Traceback" not in p.stderr
    assert time.monotonic() - t0 < 15  # not the 20 s sleep
