"""Scene files for node placement: reading a scene that may have no nodes yet, writing the placed scene.

The placed scene is the input TOML's text unchanged except for its ``[[node]]`` tables, which are
replaced by the placed nodes (where the first one was, else before the first ``[[path]]``) under a
comment with the predicted coverage. When the new file lives in another folder than the input,
``[scene] mitsuba`` (relative to the TOML file) is rewritten to reach the same XML: relative to the
new folder when the two share a folder below the file-system root (a project folder, so moving it
keeps working), else absolute. The result is parsed back and must equal the input's tables with the
new nodes; a TOML whose nodes are not plain ``[[node]]`` tables is refused rather than rewritten.
"""
from __future__ import annotations

import json
import os
import re
import tomllib
from dataclasses import replace
from pathlib import Path

from harness.errors import UserError
from harness.scene.spec import SceneSpec, load_scene, parse_scene, read_toml
from ibr.atomic import write_text_atomic
from ibr.files import TEXT_LIMIT, read_text

_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_\-.\"' ]+?)\s*\]\]?\s*(#.*)?$")
"""A table header line: ``[name]`` or ``[[name]]``, optionally followed by a comment."""
_MITSUBA = re.compile(r"^(\s*mitsuba\s*=\s*)(\"(?:[^\"\\]|\\.)*\"|'[^']*')(.*)$", re.DOTALL)
"""The ``mitsuba = "..."`` line of ``[scene]``: prefix, the string, the rest (comment, newline)."""


def load_for_placement(name_or_path: str | Path) -> SceneSpec:
    """A built-in scene or scene TOML, which may have no ``[[node]]`` yet (then ``nodes`` is empty)."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        data = read_toml(p, "scene file")
        if isinstance(data, dict) and data.get("node", None) in (None, []):
            # a scene to place nodes for needs none: parse it with a stand-in node, then drop it
            return replace(parse_scene({**data, "node": [{"center": [0.0, 0.0, 0.0]}]}, p), nodes=())
    return load_scene(name_or_path)


def mitsuba_reference(xml: Path, folder: Path) -> str:
    """How a TOML in ``folder`` names ``xml``: relative if they share a folder below the root, else absolute."""
    xml, folder = Path(xml).resolve(), Path(folder).resolve()
    common = Path(os.path.commonpath([xml, folder]))
    if common == Path(common.anchor):
        return str(xml)
    return Path(os.path.relpath(xml, folder)).as_posix()


def _node_blocks(lines: list[str]) -> tuple[list[tuple[int, int]], int | None]:
    """The (start, end) line ranges of the ``[[node]]`` tables (trailing blank and comment lines left out),
    and the line of the first ``[[path]]`` header (None if there is none)."""
    headers = [(i, m) for i, line in enumerate(lines) if (m := _HEADER.match(line))]
    blocks, first_path = [], None
    for j, (i, m) in enumerate(headers):
        name = m.group(2).strip("\"'")
        if m.group(1) == "[[" and name == "path" and first_path is None:
            first_path = i
        if m.group(1) != "[[" or name != "node":
            continue
        end = headers[j + 1][0] if j + 1 < len(headers) else len(lines)
        while end > i + 1 and (not lines[end - 1].strip() or lines[end - 1].lstrip().startswith("#")):
            end -= 1
        blocks.append((i, end))
    return blocks, first_path


def _node_text(centers, comment: str) -> list[str]:
    """The comment and one ``[[node]]`` table per centre, a blank line after each (floats written exactly)."""
    out = [f"# {line}\n" if line else "#\n" for line in comment.splitlines()]
    for c in centers:
        out += ["[[node]]\n", f"center = [{', '.join(repr(float(x)) for x in c)}]\n", "\n"]
    return out


def _rewrite_mitsuba(lines: list[str], value: str) -> list[str]:
    """``lines`` with the ``[scene]`` table's ``mitsuba`` string replaced by ``value``."""
    section = None
    out = list(lines)
    for i, line in enumerate(lines):
        if m := _HEADER.match(line):
            section = m.group(2).strip("\"'")
        elif section == "scene" and (m := _MITSUBA.match(line)):
            out[i] = m.group(1) + json.dumps(value) + m.group(3)
            return out
    return out  # not found: the check in `placed_text` reports it


def placed_text(spec: SceneSpec, centers, out: Path, comment: str) -> str:
    """The text of ``spec``'s TOML with ``centers`` as its nodes, for a file at ``out`` (module docstring)."""
    source = Path(spec.source)
    text = read_text(source, what="scene file", limit=TEXT_LIMIT, error=UserError)
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines[-1] += "\n"
    blocks, first_path = _node_blocks(lines)
    at = blocks[0][0] if blocks else (first_path if first_path is not None else len(lines))
    removed = {i for a, b in blocks for i in range(a, b)}
    head = [line for i, line in enumerate(lines[:at]) if i not in removed]
    tail = [line for i, line in enumerate(lines[at:], start=at) if i not in removed]
    if head and head[-1].strip():
        head.append("\n")
    while tail and not tail[0].strip():
        tail.pop(0)
    new = head + _node_text(centers, comment) + tail
    if not tail:
        new.pop()  # no blank line at the end of the file
    data = tomllib.loads(text)
    want = {**data, "node": [{"center": [float(x) for x in c]} for c in centers]}
    if Path(out).resolve().parent != source.resolve().parent:
        ref = mitsuba_reference(spec.mitsuba, Path(out).resolve().parent)
        new = _rewrite_mitsuba(new, ref)
        want["scene"] = {**data["scene"], "mitsuba": ref}
    result = "".join(new)
    if tomllib.loads(result) != want:
        raise UserError(f"{source}: cannot replace its nodes in place (write them as [[node]] tables with "
                        "center = [x, y, z], and [scene] mitsuba as a one-line string)")
    return result


def write_placed(spec: SceneSpec, centers, out: Path, comment: str) -> SceneSpec:
    """Write the placed scene TOML to ``out`` (atomically) and return it as loaded from there."""
    out = Path(out)
    if out.suffix != ".toml":
        raise UserError(f"--out {out} must be a .toml file (the placed scene)")
    if out.is_dir():
        raise UserError(f"--out {out} is a folder; pass the path of the .toml file to write")
    text = placed_text(spec, centers, out, comment)
    write_text_atomic(out, text)
    return load_scene(out)
