"""Input files: anything but a regular file of bounded size is refused before it is opened (`ibr.files`)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import ibr
from ibr.errors import InputError
from ibr.files import TEXT_LIMIT, check_regular, read_regular, read_text
from tests.ibr.synthetic import plane_node

DEV_ZERO = Path("/dev/zero")


def special(tmp_path: Path, kind: str) -> Path:
    """A FIFO, a directory or ``/dev/zero`` (through a link named ``input``) in ``tmp_path``."""
    path = tmp_path / "input"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        path.mkdir()
    else:
        path.symlink_to(DEV_ZERO)
    return path


@pytest.mark.parametrize("kind, named", [("fifo", "a FIFO"), ("directory", "a directory"),
                                         ("device", "a character device")])
def test_a_special_file_is_refused_naming_what_it_is(tmp_path, no_hang, kind, named):
    path = special(tmp_path, kind)
    message = rf"^{path}: baseline is {named}, not a regular file; pass a regular file$"
    with pytest.raises(InputError, match=message):
        check_regular(path, what="baseline", limit=TEXT_LIMIT)
    with pytest.raises(InputError, match=message):
        read_text(path, what="baseline", limit=TEXT_LIMIT)


def test_a_file_over_its_limit_is_refused_and_one_within_it_is_read(tmp_path):
    path = tmp_path / "doc.toml"
    data = np.random.default_rng(0).integers(0, 256, 11, dtype=np.uint8).tobytes()
    path.write_bytes(data)
    with pytest.raises(InputError, match=rf"{path}: scene file is 11 bytes, more than the 10 bytes allowed"):
        read_regular(path, what="scene file", limit=10)
    assert read_regular(path, what="scene file", limit=11) == data
    with pytest.raises(FileNotFoundError):  # the caller's message says how to make a missing file
        check_regular(tmp_path / "gone.toml", what="scene file", limit=10)


def test_read_text_translates_newlines_as_read_text_does(tmp_path):
    path = tmp_path / "doc.toml"
    path.write_bytes("a = 1\r\nb = 'é'\rc = 3\n".encode())
    assert read_text(path, what="scene file", limit=TEXT_LIMIT) == path.read_text(encoding="utf-8")


def test_a_directory_or_fifo_as_a_plugin_is_refused(tmp_path, no_hang):
    (tmp_path / "folder.py").mkdir()
    os.mkfifo(tmp_path / "pipe.py")
    for path, named in ((tmp_path / "folder.py", "a directory"), (tmp_path / "pipe.py", "a FIFO")):
        with pytest.raises(InputError, match=rf"{path}: plugin is {named}, not a regular file"):
            ibr.load_plugin(path)


def test_a_fifo_as_a_node_image_is_refused(tmp_path, no_hang):
    os.mkfifo(tmp_path / "node.exr")
    with pytest.raises(InputError, match=r"node.exr: OpenEXR image is a FIFO, not a regular file"):
        ibr.read_node(tmp_path / "node.exr")
    node = plane_node((0.0, 0.0, 1.0), (0.2, 0.4, 0.6))
    ibr.write_node(tmp_path / "real.exr", node)  # a regular one still reads
    np.testing.assert_array_equal(ibr.read_node(tmp_path / "real.exr").depth, node.depth)
