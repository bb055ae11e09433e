"""Output and cache folders: confined writes, one run's files per folder, checks before any work,
exit statuses, and worker processes that end with their parent."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness import REPO_ROOT
from harness.cli import main
from harness.errors import UserError
from harness.render.cache import CACHE_ENV, Cache
from harness.outputs.folders import COMMITTED_BASELINES, OutputDir, check_folder, default_out
from tests.harness.cli_helpers import run_cli
from tests.harness.scenes import NODES, PATHS, room_xml, write_scene

REPO = REPO_ROOT
READ_ONLY = Path("/sys/ibr-harness-out")
"""A folder no one can create, root included (sysfs refuses new files)."""


def test_output_files_resolve_inside_their_folder(tmp_path):
    out = OutputDir(tmp_path / "out")
    assert out.file("truth", "walk", "0000.exr") == tmp_path / "out" / "truth" / "walk" / "0000.exr"
    for parts in [("..", "x.exr"), ("truth", "../../x"), ("/etc/passwd",), ("a\x00b",), ("",)]:
        with pytest.raises(UserError):
            out.file(*parts)
    (tmp_path / "out").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "out" / "truth").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(UserError, match="outside"):
        out.file("truth", "0000.exr")


@pytest.mark.slow
def test_reused_output_folder_holds_only_the_new_runs_files(tmp_path, capsys, mitsuba_variant):
    common = ("--out", tmp_path / "out", "--cache-dir", tmp_path / "cache", "--variant", mitsuba_variant)
    first = write_scene(tmp_path / "a", room_xml(), nodes=NODES, paths=PATHS, face_resolution=16, spp=4)
    assert run_cli(capsys, "render", first, *common)[0] == 0
    (tmp_path / "out" / "notes.txt").write_text("a user's file")
    second = write_scene(tmp_path / "b", room_xml(), nodes=NODES[:1], paths=PATHS[:1], face_resolution=16, spp=4)
    rc, out, err = run_cli(capsys, "render", second, *common)
    assert rc == 0, err
    files = sorted(str(p.relative_to(tmp_path / "out")) for p in (tmp_path / "out").rglob("*") if p.is_file())
    assert files == ["nodes/0.exr", "notes.txt", "truth/short/0000.exr", "truth/short/0001.exr",
                     "truth/short/0002.exr"]
    assert "removed 3 file(s) of an earlier run" in out, out  # nodes/1.exr and truth/turn/*


@pytest.fixture()
def full_disk(tmp_path):
    """A 64 KiB tmpfs: room for a probe file, not for a run."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(reason=f"cannot mount a small tmpfs here to fill ({r.stderr.decode().strip()})")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


@pytest.fixture()
def no_work(monkeypatch):
    """Fails the test if the command gets as far as choosing a Mitsuba variant (the first real work)."""
    import harness.render.variant

    def started(*args, **kwargs):
        raise AssertionError("the command started work before its checks failed")

    monkeypatch.setattr(harness.render.variant, "resolve_variant", started)


def _folders(tmp_path, full_disk) -> dict:
    (tmp_path / "afile").write_text("x")
    return {"a file": tmp_path / "afile", "below a file": tmp_path / "afile" / "sub",
            "read-only": READ_ONLY, "full disk": full_disk / "out"}


@pytest.mark.parametrize("option", ["--out", "--cache-dir"])
@pytest.mark.parametrize("command", ["render", "run"])
@pytest.mark.parametrize("case", ["a file", "below a file", "read-only", "full disk"])
def test_unusable_folders_fail_before_any_work(case, command, option, tmp_path, full_disk, capsys, no_work):
    scene = write_scene(tmp_path / "s", room_xml(), nodes=NODES, paths=PATHS, face_resolution=64, spp=4)
    folders = {"--out": tmp_path / "out", "--cache-dir": tmp_path / "cache"}
    folders[option] = _folders(tmp_path, full_disk)[case]
    rc, _, err = run_cli(capsys, command, scene, "--out", folders["--out"], "--cache-dir", folders["--cache-dir"])
    assert rc == 2 and len(err.strip().splitlines()) == 1 and option in err, err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_check_folder_names_the_free_space_it_needs(full_disk):
    check_folder(full_disk / "out", "--out", need_bytes=1024)
    with pytest.raises(UserError, match=r"has .* free but the run needs about 1\.0 MiB"):
        check_folder(full_disk / "out", "--out", need_bytes=1 << 20)


@pytest.mark.parametrize("command", ["render", "run"])
def test_sizes_beyond_memory_fail_before_any_work(command, tmp_path, capsys, no_work):
    scene = write_scene(tmp_path / "s", room_xml(), nodes=NODES, paths=PATHS, face_resolution=16000, spp=4)
    rc, _, err = run_cli(capsys, command, scene, "--out", tmp_path / "out", "--cache-dir", tmp_path / "cache")
    assert rc == 2 and "of memory" in err and "lower face_resolution" in err, err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_a_bug_keeps_its_traceback_while_bad_input_is_one_line(monkeypatch, capsys):
    import harness.cli.scenes as scenes_command
    from ibr.errors import InputError

    def broken(*args, **kwargs):
        raise ValueError("an internal bug")

    # the command's own name for it: patched where it is looked up, whichever test imported the module first
    monkeypatch.setattr(scenes_command, "builtin_names", broken)
    with pytest.raises(ValueError, match="an internal bug"):
        main(["scenes"])

    def bad_file(*args, **kwargs):
        raise InputError("x.exr: not a readable OpenEXR file; re-render it")

    monkeypatch.setattr(scenes_command, "builtin_names", bad_file)
    assert main(["scenes"]) == 2
    assert capsys.readouterr().err == "ibr-harness: error: x.exr: not a readable OpenEXR file; re-render it\n"


def test_help_documents_the_exit_statuses(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for fragment in ("0 ok", "1 a regression", "2 bad input or environment", "130 interrupted"):
        assert fragment in text


def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = {c for c, pp in parents.items() if pp == p}
        out |= kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_scoring_workers_end_with_their_parent(sig, tmp_path, mitsuba_variant):
    paths = [dict(PATHS[0], frames=400)]
    scene = write_scene(tmp_path / "s", room_xml(), nodes=NODES, paths=paths, face_resolution=16, spp=4)
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(scene), "--workers", "1",
                             "--strategies", "mesh_layering", "--out", str(tmp_path / "out"),
                             "--cache-dir", str(tmp_path / "cache"), "--variant", mitsuba_variant],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    kids: set[int] = set()
    while proc.poll() is None and time.time() < deadline:
        kids = _children(proc.pid)
        # The variant probe is a child too; wait for the pool (a worker and the resource tracker).
        if sum("multiprocessing" in Path(f"/proc/{k}/cmdline").read_bytes().decode(errors="replace")
               for k in kids if _alive(k)) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before its scoring worker started: add frames"
    proc.send_signal(sig)
    proc.wait(timeout=60)
    if sig == signal.SIGTERM:
        assert proc.returncode == 130, proc.stderr.read().decode()
    deadline = time.time() + 20
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    assert not [k for k in kids if _alive(k)], "processes outlived the killed run"


def test_default_output_folder_is_under_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert default_out("stonehenge", "paper") == tmp_path / "reports" / "stonehenge" / "paper"


def test_default_cache_is_the_users_cache_folder(tmp_path, monkeypatch):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert Cache.default().root == tmp_path / "xdg" / "ibr-harness"
    for unset in ("", "relative/cache"):  # unset, or relative: the XDG spec says to ignore it
        monkeypatch.setenv("XDG_CACHE_HOME", unset)
        assert Cache.default().root == tmp_path / "home" / ".cache" / "ibr-harness"
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "env"))
    assert Cache.default().root == tmp_path / "env"
    assert Cache.default(tmp_path / "arg").root == tmp_path / "arg"


def test_a_missing_baseline_points_to_the_committed_one_of_that_name(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # elsewhere, the checkout's relative path reaches nothing
    rc, _, err = run_cli(capsys, "check", "stonehenge", "--path", "short", "--baseline",
                         "reports/baselines/stonehenge-short.json")
    assert rc == 2 and "does not exist" in err
    assert str(COMMITTED_BASELINES / "stonehenge-short.json") in err, err


def _outside_with_images(tmp_path: Path) -> Path:
    outside = tmp_path / "elsewhere"
    (outside / "deep").mkdir(parents=True)
    for name in ("a.png", "b.exr", "deep/c.png"):
        (outside / name).write_bytes(b"the user's")
    return outside


def test_finish_removes_nothing_that_resolves_outside_the_folder(tmp_path):
    outside = _outside_with_images(tmp_path)
    out = OutputDir(tmp_path / "out")
    (out.root / "images").mkdir(parents=True)
    (out.root / "images" / "old.png").write_bytes(b"an earlier run's")
    (out.root / "images" / "linked").symlink_to(outside, target_is_directory=True)
    (out.root / "images" / "one.png").symlink_to(outside / "a.png")
    assert out.finish(("images",), ".png") == [out.root / "images" / "old.png"]
    (out.root / "nodes").symlink_to(outside, target_is_directory=True)
    assert out.finish(("nodes",), ".exr") == []
    assert sorted(p.relative_to(outside).as_posix() for p in outside.rglob("*.*")) == ["a.png", "b.exr", "deep/c.png"]
    with pytest.raises(UserError, match="nodes/ is a symbolic link"):
        out.refuse_links("images", "nodes")


@pytest.mark.parametrize("argv, link", [
    (("run", "spheres", "--path", "short"), "images"),
    (("render", "spheres", "--path", "short"), "truth"),
])
def test_a_linked_subfolder_of_out_is_refused_before_any_work(argv, link, tmp_path, capsys):
    outside = _outside_with_images(tmp_path)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / link).symlink_to(outside, target_is_directory=True)
    rc, _, err = run_cli(capsys, *argv, "--out", tmp_path / "out", "--cache-dir", tmp_path / "cache")
    assert rc == 2 and f"{link}/ is a symbolic link" in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.relative_to(outside).as_posix() for p in outside.rglob("*.*")) == ["a.png", "b.exr", "deep/c.png"]
    assert not (tmp_path / "cache").exists()
