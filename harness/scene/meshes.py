"""The face indices of the meshes a scene names, checked against their vertex counts before Mitsuba reads them.

Mitsuba 3.9.1 takes a PLY or ``.serialized`` mesh's face indices as they are: one past the vertex count loads
garbage under the scalar variants and corrupts memory under the LLVM ones (the process aborts). `check_meshes`
checks every file of a scene whose name ends in ``.ply``, ``.obj`` or ``.serialized`` (any case; a mesh under
another name is not checked) and raises `UserError` naming the file and the first bad face:

- PLY, ascii or binary of either byte order: the header's elements and property types give where the
  ``face`` element's ``vertex_indices`` (or ``vertex_index``) lists lie. Mitsuba reads every list as a count
  and three entries (triangles only), so a face whose count is not 3 is reported too. Faces and vertices
  count from 0, as PLY indices do.
- OBJ: each ``f`` entry (``v``, ``v/vt``, ``v//vn``, ``v/vt/vn``) must name a ``v`` (``vt``, ``vn``) line
  above it, counting from 1. Mitsuba checks this itself, but its message quotes the file and is dropped
  (`harness.scene.files.load_error_summary`); negative (relative) indices, which the OBJ format allows,
  Mitsuba 3.9.1 refuses, and so does this check, saying so.
- ``.serialized`` (Mitsuba's own format: a table of shapes, each a zlib stream of flags, a name, vertex and
  triangle counts, the vertex arrays the flags name, then the triangles' indices, 32-bit unless the vertex
  count needs more): every shape of the file, not only the one ``shape_index`` picks, is inflated (whole, as
  Mitsuba inflates it) and its indices must lie in ``0 .. vertices - 1``.

Each mesh is read once more than Mitsuba reads it, each time a process loads the scene: binary PLY faces and
OBJ text a chunk at a time with numpy (an OBJ line that is not plain numbers, or is bad, is read again on its
own to name the entry), ascii PLY whole. Nothing is cached.
"""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from harness.errors import UserError
from harness.scene.files import SceneFiles

_FIX = "fix or re-export the mesh"
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "long": "i8", "int64": "i8", "ulong": "u8", "uint64": "u8", "half": "f2", "float16": "f2",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
"""PLY property types (the standard's names, their sized aliases and Mitsuba's extensions) as numpy types."""
_PLY_ORDER = {"ascii": "<", "binary_little_endian": "<", "binary_big_endian": ">"}
_PLY_INDICES = ("vertex_indices", "vertex_index")
_LIST_ENTRIES = 3
"""Entries Mitsuba reads from every PLY list property: it loads triangle meshes only."""
_MAX_HEADER = 1 << 20
"""Most bytes read for a header: a PLY's, up to ``end_header``; a serialized shape's flags, name and counts."""
_CHUNK = 1 << 22
"""Faces checked at a time in a binary PLY, so a large mesh never needs all its faces in memory."""
_SERIALIZED_ID = 0x041C
_SERIALIZED_FLAGS = ((0x0001, 3), (0x0002, 2), (0x0008, 3))
"""(flag, values per vertex) of the optional vertex arrays that follow the positions: normals, UVs, colours."""
_SERIALIZED_DOUBLE = 0x2000
_ZLIB_MAX_RATIO = 1032
"""The most zlib's deflate can expand its input: a header claiming more data than that is corrupt."""


def check_meshes(files: SceneFiles) -> None:
    """Raise `UserError` for the first mesh file of ``files`` with a face index out of range (module docstring)."""
    checkers = {".ply": _check_ply, ".obj": _check_obj, ".serialized": _check_serialized}
    for path in files.data:
        checker = checkers.get(path.suffix.lower())
        if checker is not None:
            checker(path)


def _corrupt(path: Path, why: str) -> UserError:
    return UserError(f"{path}: not a mesh Mitsuba can read ({why}); {_FIX}")


def _check_faces(path: Path, counts: np.ndarray, indices: np.ndarray, first: int, vertices: int,
                 where: str = "") -> None:
    """Raise `UserError` for the first bad face of faces ``first``, ``first + 1``, ...: ``counts`` (n,) the length
    each face's list claims (None: none claimed), ``indices`` (n, 3) its entries."""
    if counts is not None:
        wrong = np.flatnonzero(counts != _LIST_ENTRIES)
        if wrong.size:
            raise UserError(f"{path}: face {first + wrong[0]} has {_number(counts[wrong[0]])} vertices; Mitsuba "
                            "loads triangles only: triangulate the mesh and re-export it")
    bad = ~((indices >= 0) & (indices < vertices))  # NaN, from a float index type, is bad too
    rows = np.flatnonzero(bad.any(axis=1))
    if rows.size:
        k = rows[0]
        raise UserError(f"{path}: face {first + k}{where} refers to vertex {_number(indices[k][bad[k]][0])} but the "
                        f"mesh has {vertices} {'vertex' if vertices == 1 else 'vertices'}; {_FIX}")


def _number(x) -> int | float:
    return int(x) if float(x).is_integer() else float(x)


# ---- PLY --------------------------------------------------------------------------------------

def _ply_header(path: Path) -> tuple[str, list[tuple[str, int, list]], int]:
    """(format, [(element, count, [(property, type, list count type or None)])], offset of the data)."""
    with open(path, "rb") as f:
        head = f.read(_MAX_HEADER)
    end = head.find(b"\nend_header") + 1  # a line of its own, not a comment's word
    newline = head.find(b"\n", end)
    if not head.startswith(b"ply") or end == 0 or newline < 0:
        raise _corrupt(path, f"no PLY header ending in end_header within its first {_MAX_HEADER} bytes")
    fmt, elements = None, []
    for line in head[:end].decode("ascii", "replace").splitlines():
        words = line.split()
        if words[:1] == ["format"] and len(words) > 1:
            fmt = words[1]
        elif words[:1] == ["element"]:
            if len(words) < 3 or not words[2].isdigit():
                raise _corrupt(path, f"PLY element {' '.join(words[1:])!r} has no count")
            elements.append((words[1], int(words[2]), []))
        elif words[:1] == ["property"] and elements:
            listed = words[1:2] == ["list"]
            types = words[2:4] if listed else words[1:2]
            if len(words) < (5 if listed else 3) or any(t not in _PLY_TYPES for t in types):
                raise _corrupt(path, f"PLY property {' '.join(words[1:])!r} has an unknown type or no name")
            elements[-1][2].append((words[-1], types[-1], types[0] if listed else None))
    if fmt not in _PLY_ORDER:
        raise _corrupt(path, f"PLY format {fmt!r} is none of {', '.join(_PLY_ORDER)}")
    return fmt, elements, newline + 1


def _ply_row(props: list, order: str) -> np.dtype:
    """One row of an element as Mitsuba reads it: each list property a count and `_LIST_ENTRIES` entries."""
    fields = []
    for k, (_, type_, count_type) in enumerate(props):
        if count_type is not None:
            fields.append((f"n{k}", order + _PLY_TYPES[count_type]))
        fields.append((f"p{k}", order + _PLY_TYPES[type_], (_LIST_ENTRIES,) if count_type is not None else ()))
    return np.dtype(fields)


def _check_ply(path: Path) -> None:
    fmt, elements, offset = _ply_header(path)
    at = next((k for k, (name, _, _) in enumerate(elements) if name == "face"), None)
    props = [] if at is None else elements[at][2]
    index = next((k for k, (name, _, count_type) in enumerate(props) if name in _PLY_INDICES and count_type), None)
    if index is None:
        return  # no face list for Mitsuba to read: it reports the file itself
    vertices = next((count for name, count, _ in elements if name == "vertex"), 0)
    rows = [_ply_row(p, _PLY_ORDER[fmt]) for _, _, p in elements[:at + 1]]
    faces = elements[at][1]
    if fmt == "ascii":
        table = _ascii_rows(path, offset, [count for _, count, _ in elements[:at + 1]], rows)
        col = sum(_width(rows[-1][n]) for n in rows[-1].names[:rows[-1].names.index(f"n{index}")])
        _check_faces(path, table[:, col], table[:, col + 1:col + 1 + _LIST_ENTRIES], 0, vertices)
        return
    start = offset + sum(count * row.itemsize for (_, count, _), row in zip(elements, rows[:-1]))
    if start + faces * rows[-1].itemsize > path.stat().st_size:
        raise _corrupt(path, f"the PLY data ends before its {faces} faces")
    with open(path, "rb") as f:
        f.seek(start)
        for first in range(0, faces, _CHUNK):
            block = np.fromfile(f, dtype=rows[-1], count=min(_CHUNK, faces - first))
            _check_faces(path, block[f"n{index}"], block[f"p{index}"], first, vertices)


def _width(field: np.dtype) -> int:
    """Numbers an ascii PLY writes for one field of `_ply_row`: one, or a list's entries."""
    return int(np.prod(field.shape))


def _ascii_rows(path: Path, offset: int, counts: list[int], rows: list[np.dtype]) -> np.ndarray:
    """The last element's rows of an ascii PLY as float64 (rows, numbers), the elements before it skipped."""
    with open(path, "rb") as f:
        f.seek(offset)
        words = f.read().split()
    widths = [sum(_width(row[n]) for n in row.names) for row in rows]
    skip = sum(c * w for c, w in zip(counts[:-1], widths[:-1]))
    table = words[skip:skip + counts[-1] * widths[-1]]
    if len(table) < counts[-1] * widths[-1]:
        raise _corrupt(path, f"the PLY data ends before its {counts[-1]} faces")
    try:
        return np.array(table, dtype=bytes).astype(np.float64).reshape(counts[-1], widths[-1])
    except ValueError:
        raise _corrupt(path, "a PLY face holds something that is not a number") from None


# ---- OBJ --------------------------------------------------------------------------------------

_OBJ_KINDS = ((b"v", ("vertex", "vertices")), (b"vt", ("texture coordinate", "texture coordinates")),
              (b"vn", ("normal", "normals")))
"""The lines an ``f`` entry's ``v/vt/vn`` parts refer to, in that order, and their names."""
_OBJ_CHUNK = 1 << 24
"""Bytes of an OBJ checked at a time (whole lines), so a large mesh's per-byte arrays stay small."""


def _byte_classes() -> np.ndarray:
    out = np.zeros(256, np.uint8)
    for k, chars in enumerate((b"0123456789", b"-", b"/", b"f \t\r\n"), 1):
        out[np.frombuffer(chars, np.uint8)] = k
    return out


_OBJ_CLASS = _byte_classes()
"""What each byte of an ``f`` line is to `_obj_chunk`: 1 a digit, 2 a sign, 3 a slash, 4 a blank or the leading f,
0 anything else (that line is read on its own, by `_obj_face`)."""
_MAX_DIGITS = 18
"""Longest index `_obj_chunk` reads (int64); a longer one sends its line to `_obj_face`."""
_POWERS = 10 ** np.arange(_MAX_DIGITS + 1, dtype=np.int64)


def _check_obj(path: Path) -> None:
    seen, face, line_no, rest = np.zeros(3, np.int64), 0, 1, b""
    with open(path, "rb") as f:
        while True:
            data = f.read(_OBJ_CHUNK)
            text = rest + data
            cut = text.rfind(b"\n") + 1 if data else len(text)
            text, rest = text[:cut], text[cut:]
            if text:
                text += b"" if text.endswith(b"\n") else b"\n"
                seen, face, line_no = _obj_chunk(path, text, seen, face, line_no)
            if not data:
                return


def _obj_chunk(path: Path, text: bytes, seen: np.ndarray, face: int, line_no: int) -> tuple[np.ndarray, int, int]:
    """Check the ``f`` lines of ``text`` (whole lines) with numpy, given the ``v``, ``vt``, ``vn`` lines ``seen``
    before it, its first face and line number; return them for the next chunk. Each number's line and part (the
    slashes before it in its entry) say the count it must not exceed; only the lines found bad (or not of plain
    numbers) are read again one by one, to name the entry."""
    buf = np.frombuffer(text + b"\0\0", np.uint8)
    ends = np.flatnonzero(buf == ord("\n"))
    starts = np.concatenate(([0], ends[:-1] + 1))
    b0, b1, b2 = buf[starts], buf[starts + 1], buf[starts + 2]
    blank = lambda b: (b == ord(" ")) | (b == ord("\t"))
    if blank(b0).any():  # a line with leading blanks: its kind is not in its first bytes
        return _obj_lines(path, text, seen, face, line_no)
    v = b0 == ord("v")
    kinds = np.stack([v & blank(b1), v & (b1 == ord("t")) & blank(b2), v & (b1 == ord("n")) & blank(b2)], axis=1)
    counts = seen + np.cumsum(kinds, axis=0)
    is_face = (b0 == ord("f")) & blank(b1)
    in_face = np.repeat(is_face, ends - starts + 1)
    fb, fl = buf[:len(in_face)][in_face], np.repeat(np.flatnonzero(is_face), (ends - starts + 1)[is_face])
    cls = _OBJ_CLASS[fb]
    odd = np.unique(fl[cls == 0])
    if odd.size:
        keep = ~np.isin(fl, odd)
        fb, fl, cls = fb[keep], fl[keep], cls[keep]
    values, start, weird = _obj_numbers(fb, cls)
    gap = cls == 4
    entry = np.maximum.accumulate(np.where(gap, np.arange(len(fb), dtype=np.int32), 0))[start]
    slashes = np.cumsum(cls == 3, dtype=np.int32)  # a chunk is far below 2**31 bytes; int64 sums run slower
    part, line = slashes[start] - slashes[entry], fl[start]
    limit = counts[line, np.minimum(part, 2)]
    odd = np.union1d(odd, line[weird | (part > 2) | (values < 1) | (values > limit)])
    faces = face + np.cumsum(is_face) - 1
    for k in odd:
        words = text[starts[k]:ends[k]].split()[1:]
        _obj_face(path, words, dict(zip((key for key, _ in _OBJ_KINDS), counts[k].tolist())),
                  f"face {faces[k]} (line {line_no + k})")
    return counts[-1], face + int(is_face.sum()), line_no + len(starts)


def _obj_numbers(fb: np.ndarray, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numbers in the bytes ``fb`` of `_OBJ_CLASS` ``cls`` (runs of digits and signs): their values, where each
    starts, and whether it is not a plain index (a sign but in front, a lone sign, more than `_MAX_DIGITS` digits)."""
    number = (cls == 1) | (cls == 2)
    start = np.flatnonzero(number & ~np.concatenate(([False], number[:-1])))
    end = np.flatnonzero(number & ~np.concatenate((number[1:], [False]))) + 1
    if not start.size:
        return np.zeros(0, np.int64), start, np.zeros(0, bool)
    at = np.flatnonzero(number)
    offsets = np.concatenate(([0], np.cumsum(end - start)[:-1]))
    power = np.minimum(np.repeat(end, end - start) - 1 - at, _MAX_DIGITS)
    digits = np.where(cls[at] == 1, fb[at].astype(np.int64) - ord("0"), 0)
    magnitude = np.add.reduceat(digits * _POWERS[power], offsets)
    signed = cls[start] == 2
    signs = np.add.reduceat((cls[at] == 2).astype(np.int64), offsets)
    weird = (signs > signed) | (end - start - signed > _MAX_DIGITS) | (end - start == signed)
    return np.where(signed, -magnitude, magnitude), start, weird


def _obj_lines(path: Path, text: bytes, seen: np.ndarray, face: int, line_no: int) -> tuple[np.ndarray, int, int]:
    """`_obj_chunk` line by line, for a chunk numpy cannot split into kinds of line."""
    counts = dict(zip((key for key, _ in _OBJ_KINDS), seen.tolist()))
    lines = text.split(b"\n")[:-1]
    for k, line in enumerate(lines):
        words = line.split()
        if words[:1] == [b"f"]:
            _obj_face(path, words[1:], counts, f"face {face} (line {line_no + k})")
            face += 1
        elif words and words[0] in counts:
            counts[words[0]] += 1
    return np.array(list(counts.values()), np.int64), face, line_no + len(lines)


def _obj_face(path: Path, words: list[bytes], seen: dict, where: str) -> None:
    """Raise `UserError` for the first entry of an ``f`` line out of range, if any."""
    for word in words:
        if word.startswith(b"#"):
            break
        for part, (key, names) in zip(word.split(b"/"), _OBJ_KINDS):
            if part:
                _obj_index(path, part, seen[key], names, where)


def _obj_index(path: Path, part: bytes, count: int, names: tuple[str, str], where: str) -> None:
    """Raise `UserError` unless ``part`` is an index from 1 to ``count``."""
    try:
        i = int(part)
    except ValueError:
        raise _corrupt(path, f"{where}: {part.decode('ascii', 'replace')!r} is not an index") from None
    if i < 0:
        raise UserError(f"{path}: {where} uses the relative index {i}, which Mitsuba 3.9.1 does not read; "
                        "re-export the mesh with absolute indices")
    if not 1 <= i <= count:
        raise UserError(f"{path}: {where} refers to {names[0]} {i} but the mesh has {count} {names[count != 1]} "
                        f"before it; {_FIX}")


# ---- Mitsuba's serialized format --------------------------------------------------------------

def _check_serialized(path: Path) -> None:
    size = path.stat().st_size
    if size < 8:
        raise _corrupt(path, "shorter than a serialized file's header and shape count")
    data = np.memmap(path, dtype=np.uint8, mode="r")
    ident, version = struct.unpack_from("<HH", data, 0)
    if ident != _SERIALIZED_ID or version not in (3, 4):
        raise _corrupt(path, f"serialized format {ident:#x} version {version}, where Mitsuba reads "
                             f"{_SERIALIZED_ID:#x} version 3 or 4")
    (shapes,) = struct.unpack_from("<I", data, size - 4)
    wide = 8 if version == 4 else 4
    table = size - 4 - shapes * wide
    starts = np.frombuffer(data, dtype=f"<u{wide}", count=shapes, offset=table).astype(np.int64) \
        if 0 < shapes and table >= 4 else np.zeros(0, np.int64)
    ends = np.append(starts[1:], table)
    if not shapes or np.any(ends - starts < 4) or starts[0] != 0:
        raise _corrupt(path, f"its table of {shapes} shapes is out of place")
    for k, (a, b) in enumerate(zip(starts, ends)):
        _check_serialized_shape(path, data[a:b], version, k)


def _check_serialized_shape(path: Path, blob: np.ndarray, version: int, shape: int) -> None:
    """One shape: its format header, then a zlib stream of flags, name (version 4), counts and arrays."""
    where = f" of shape {shape}"
    inflate = zlib.decompressobj()
    try:
        head = inflate.decompress(blob[4:4 + _MAX_HEADER], _MAX_HEADER)
        at = head.find(b"\0", 4) + 1 if version == 4 else 4
        if at < 4 or len(head) < at + 16:
            raise _corrupt(path, f"the header{where} is cut short")
        (flags,), (vertices, triangles) = struct.unpack_from("<I", head), struct.unpack_from("<QQ", head, at)
        scalar = 8 if flags & _SERIALIZED_DOUBLE else 4
        start = at + 16 + vertices * scalar * (3 + sum(n for flag, n in _SERIALIZED_FLAGS if flags & flag))
        index = 8 if vertices > 0xFFFFFFFF else 4
        need = start + triangles * 3 * index
        if need > blob.size * _ZLIB_MAX_RATIO + _MAX_HEADER:
            raise _corrupt(path, f"shape {shape} claims {vertices} vertices and {triangles} triangles, more than "
                                 "its data holds")
        body = bytearray(head)
        for piece in (inflate.unconsumed_tail, blob[4 + _MAX_HEADER:]):
            if len(body) < need:
                body += inflate.decompress(piece, need - len(body))
    except zlib.error as e:
        raise _corrupt(path, f"shape {shape}'s zlib stream is damaged: {e}") from None
    if len(body) < need:
        raise _corrupt(path, f"the data{where} ends before its {triangles} triangles")
    indices = np.frombuffer(body, dtype=f"<u{index}", count=triangles * 3, offset=start).reshape(-1, 3)
    for first in range(0, triangles, _CHUNK):
        _check_faces(path, None, indices[first:first + _CHUNK], first, vertices, where=where)
