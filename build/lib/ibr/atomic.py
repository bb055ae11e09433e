"""Atomic file writes: a temporary sibling that is renamed into place, or removed on any error."""
from __future__ import annotations

import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


@contextmanager
def atomic_path(path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path``, on any error
    (Ctrl-C included) it is removed, so a reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The name is drawn before the file exists, and the file made inside the try: a Ctrl-C at any bytecode after
    # it exists removes it (with tempfile.mkstemp one landing inside mkstemp or just after it left the file).
    tmp = path.parent / f".{path.name}.{secrets.token_hex(8)}.tmp{path.suffix}"
    try:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # the umask applies, as to any file
        yield tmp
        os.replace(tmp, path)
    except BaseException as e:
        if not (isinstance(e, FileExistsError) and e.filename == str(tmp)):  # never another writer's file
            tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
