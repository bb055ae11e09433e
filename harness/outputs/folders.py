"""Output and cache folders: checked before any work, every write confined to its folder, and an
output folder that holds exactly one run's files.

Names that end up in a file path (scene stems, path names) come from specs and are untrusted:
`OutputDir.file` joins only plain names (`harness.scene.spec.plain_name`) and refuses any result that
resolves outside the folder (a symlinked subfolder included).
"""
from __future__ import annotations

import errno
import os
import shutil
import tempfile
from pathlib import Path

from harness import REPO_ROOT
from harness.errors import UserError

ENVIRONMENT_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM,
                                errno.ENOTDIR, errno.EISDIR, errno.ENAMETOOLONG, errno.ELOOP})
"""OSError codes that mean "this folder cannot take the files" (the environment), not a bug of ours."""
REPORTS = "reports"
"""The folder, under the current one, that outputs go to without ``--out`` (`default_out`)."""
COMMITTED_BASELINES = REPO_ROOT / REPORTS / "baselines"
"""The built-in scenes' baselines, committed in the project's checkout (what CI's ``check`` compares with)."""


def default_out(*parts: str) -> Path:
    """``./reports/<parts>`` under the current folder (e.g. ``reports/stonehenge/paper``): where a command
    writes without ``--out``, so outputs land where the user works, not next to the code."""
    return Path.cwd() / REPORTS / Path(*parts)


def _existing_ancestor(folder: Path) -> Path:
    p = folder
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_folder(folder: Path, what: str, *, need_bytes: int = 0) -> None:
    """UserError unless ``folder`` is (or can be created as) a writable folder with ``need_bytes`` free.

    Creates nothing that outlives the check: writability is probed with a temporary file in the
    nearest folder that exists, because permission bits say nothing for root or a read-only mount.

    Parameters
    ----------
    folder : Path
        The folder files will be written to.
    what : str
        How the user names it in messages, e.g. ``"--out"``.
    need_bytes : int
        Free space the work needs there (0: no check).
    """
    folder = Path(folder).absolute()
    base = _existing_ancestor(folder)
    if not base.is_dir():
        raise UserError(f"{what} {folder}: {base} is a file, not a folder; pass another {what}")
    try:
        fd, probe = tempfile.mkstemp(prefix=".ibr-harness-probe.", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise UserError(f"{what} {folder} is not writable ({e.strerror}); pass another {what} "
                        "or fix its permissions") from None
    free = shutil.disk_usage(base).free
    if free < need_bytes:
        raise UserError(f"{what} {folder} has {format_bytes(free)} free but the run needs about {format_bytes(need_bytes)}; "
                        f"free some space or pass another {what}")


def check_file(path: Path, what: str) -> None:
    """UserError unless a file can be written at ``path`` (its missing folders are created by the write)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{what} {path} is a folder; pass the path of a file (in it, or elsewhere)")
    check_folder(path.parent, what)


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units, e.g. "1.5 GiB"."""
    units = ("B", "KiB", "MiB", "GiB", "TiB")
    i = 0
    while n >= 1024 and i < len(units) - 1:
        n, i = n / 1024, i + 1
    return f"{n:.1f} {units[i]}"


class OutputDir:
    """An output folder: files are named by plain parts, and must resolve inside it.

    `finish` removes the files an earlier run left under this run's own subfolders, so that the
    folder holds exactly one run's files; files of other kinds (a user's notes) are never touched.
    """

    def __init__(self, root: Path, *, what: str = "--out"):
        self.root = Path(root).absolute()
        """The folder."""
        self.what = what
        """How the user names the folder in messages."""
        self.written: set[Path] = set()
        """Files handed out by `file` so far (absolute, resolved)."""

    def check(self, *, need_bytes: int = 0) -> "OutputDir":
        """`check_folder` on the root; returns self."""
        check_folder(self.root, self.what, need_bytes=need_bytes)
        return self

    def file(self, *parts: str) -> Path:
        """The path of a file inside the folder, from plain name parts; UserError if it would escape."""
        from harness.scene.spec import plain_name

        for part in parts:
            plain_name(part, "an output file name")
        target = self.root.joinpath(*parts)
        root = self.root.resolve()
        resolved = target.resolve()
        if not resolved.is_relative_to(root):
            raise UserError(f"output file {target} resolves to {resolved}, outside {self.what} {root}; "
                            "remove the symbolic link or pass another folder")
        self.written.add(resolved)
        return target

    def refuse_links(self, *subfolders: str) -> "OutputDir":
        """UserError if one of this run's ``subfolders`` is a symbolic link: the run would write, and remove an
        earlier run's files, wherever it points. Checked before any work; returns self."""
        for sub in subfolders:
            if (self.root / sub).is_symlink():
                raise UserError(f"{self.what} {self.root}: {sub}/ is a symbolic link to {(self.root / sub).resolve()}; "
                                f"remove the link or pass another {self.what}")
        return self

    def finish(self, subfolders: tuple[str, ...], suffix: str) -> list[Path]:
        """Remove files ending in ``suffix`` under ``subfolders`` that this run did not write.

        Returns the files removed; folders left empty are removed too, ``subfolders`` themselves included.
        Nothing that resolves outside the folder is removed: a subfolder that is a link is left alone, and so is
        every file reached through a link.
        """
        removed = []
        root = self.root.resolve()
        for sub in subfolders:
            top = self.root / sub
            if top.is_symlink() or not top.is_dir():
                continue
            for p in sorted(top.rglob(f"*{suffix}"), reverse=True):
                resolved = p.resolve()
                if p.is_file() and not p.is_symlink() and resolved.is_relative_to(root) and resolved not in self.written:
                    p.unlink()
                    removed.append(p)
            for d in [*sorted((d for d in top.rglob("*") if d.is_dir() and not d.is_symlink()), reverse=True), top]:
                if not any(d.iterdir()):
                    d.rmdir()
        return removed