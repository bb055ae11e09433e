"""The one EXR codec (`ibr.exr`): channels, header values and provenance, for nodes and frames alike."""
from __future__ import annotations

import numpy as np
import OpenEXR
import pytest

from ibr.errors import InputError
from ibr.exr import (CHANNELS, make_header, meta_from_header, missing_channels, pack_channels, read_channels,
                     unpack_channels, write_exr_atomic)


def _image(h=5, w=7, seed=0):
    rng = np.random.default_rng(seed)
    hit = rng.random((h, w)) > 0.4
    depth = np.where(hit, rng.uniform(0.5, 9.0, (h, w)), np.inf).astype(np.float32)
    return rng.random((h, w, 3)).astype(np.float32), depth, hit, rng.standard_normal((h, w, 3)).astype(np.float32)


def test_pack_write_read_unpack_round_trips_every_array_bit_for_bit(tmp_path):
    color, depth, hit, normal = _image()
    write_exr_atomic(tmp_path / "a.exr", make_header({}), pack_channels(color, depth, hit, normal))
    _, ch = read_channels(tmp_path / "a.exr")
    assert sorted(ch) == sorted(CHANNELS) and missing_channels(ch) == []
    px = unpack_channels(ch)
    for got, want in ((px.color, color), (px.depth, depth), (px.hit, hit), (px.normal, normal)):
        np.testing.assert_array_equal(got, want)
    assert px.stored_hit.dtype == np.float32 and set(np.unique(px.stored_hit)) <= {0.0, 1.0}


def test_header_holds_typed_values_then_provenance_strings(tmp_path):
    centre = np.array([1.0, -2.5, 1e6], dtype=np.float64)
    header = make_header({"center": centre, "format": 1, "faces": "101111"}, {"spp": 64, "variant": "x"}, cube=True)
    assert header["compression"] == OpenEXR.ZIP_COMPRESSION and header["envmap"] == OpenEXR.ENVMAP_CUBE
    assert "envmap" not in make_header({})
    write_exr_atomic(tmp_path / "n.exr", header, pack_channels(*_image(12, 2)))
    back, _ = read_channels(tmp_path / "n.exr")
    np.testing.assert_array_equal(back["ibr_center"], centre)  # float64 kept to the last digit
    assert back["ibr_format"] == 1 and back["ibr_faces"] == "101111"
    assert meta_from_header(back, ("center", "format", "faces")) == {"spp": "64", "variant": "x"}


def test_missing_channels_are_named_in_order():
    ch = {"R": 0, "G": 0, "Z": 0, "N.Y": 0}
    assert missing_channels(ch) == ["B", "hit", "N.X", "N.Z"]


def test_unreadable_file_is_input_error_naming_it(tmp_path):
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(InputError, match="bad.exr: not a readable OpenEXR file"):
        read_channels(tmp_path / "bad.exr")
    with pytest.raises(InputError, match="no such file"):
        read_channels(tmp_path / "none.exr")
