"""The files a Mitsuba 3 XML scene loads, found the way Mitsuba finds them, and their content hash.

Mitsuba's rules (3.9.1, each checked with ``mi.load_file``; ``tests/harness/scene/test_files.py``):

- ``$name`` in any attribute value is replaced by a parameter's value; ``<default name value>``
  declares one for the elements after it, includes included, unless it is already set. Longer
  names are replaced first, ``\\$`` is a literal dollar, and an unknown ``$name`` is an error.
- ``<include filename>`` is looked up in the including file's folder, then in the folders of the
  files that include it, up to the main scene file's folder.
- Every other file name (``<string name="filename">`` of any plugin: meshes, bitmaps, envmaps,
  volumes; ``<spectrum filename>``) is looked up in the ``<path>`` folders (the last one first),
  then in the main scene file's folder: never in an included file's own folder. (Mitsuba also
  looks for later includes in a ``<path>`` folder; here they are not, and such an include is
  reported missing rather than hashed wrongly.)

Mitsuba falls back to the current directory after these; a scene relying on that renders
differently depending on where it is run, so a file found only there is reported missing. Every file
found must be a regular file of at most `ibr.files.XML_LIMIT` (XML) or `ibr.files.DATA_LIMIT` bytes (the
others), checked before it is read (a FIFO would block, ``/dev/zero`` never ends).

A scene that names a file by an absolute path, or has ``<path>`` folders, has its XML files also in a portable
form (`SceneFiles.portable`: every file named relative to where Mitsuba looks first), which a copy of the files
elsewhere (a Dask worker's) loads, and which its hash covers, so the copy hashes as the scene does.
"""
from __future__ import annotations

import hashlib
import os
import re
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.errors import UserError
from ibr.files import DATA_LIMIT, XML_LIMIT, check_regular

MAX_INCLUDE_DEPTH = 15
"""Deepest chain of ``<include>`` elements accepted (Mitsuba's own limit)."""
FLOAT32_SPACING_REL = 1e-4
"""Largest float32 spacing at the scene's distance from the origin, as a fraction of its bounding-box
diagonal, before `warn_float32_precision` warns. Equal to ``harness.render.mitsuba.NEAR_CLIP_REL``: the near
clip is that fraction of the diagonal, and coordinates coarser than it break the geometry pass
(far enough from the origin shadows vanish and the noise floor collapses; `ibr-harness stress` translates
a scene away from the origin)."""
_EXCERPT_CHARS = 120
"""Longest part of a Mitsuba error message that `load_error_summary` passes on."""


class PrecisionWarning(UserWarning):
    """The scene lies too far from the origin for float32 geometry."""


@dataclass(frozen=True)
class SceneFiles:
    """Every file Mitsuba reads for one scene, absolute paths in first-use order, each listed once."""

    xml: Path
    """The main scene file."""
    includes: tuple[Path, ...]
    """XML files pulled in by ``<include>``, at any depth."""
    data: tuple[Path, ...]
    """Files named by plugins (meshes, textures, spectra, ...), in the main or an included file."""
    portable: tuple[tuple[Path, bytes], ...] = ()
    """The XML files of a scene that names a file by an absolute path or has ``<path>`` folders, as a copy of
    its files elsewhere needs them (a Dask worker's: `harness.render.cluster.bundle`): every file named relative
    to the file that names it, as Mitsuba looks it up first (a plugin's file to the main file, an include to
    the including one), and no ``<path>``; the other files, and every file of other scenes, as they are."""

    def all(self) -> tuple[Path, ...]:
        """The main file, the includes, then the data files."""
        return (self.xml, *self.includes, *self.data)

    def read(self, path: Path) -> bytes:
        """The content of ``path``, one of `all`: the `portable` one where there is one."""
        portable = dict(self.portable)
        return portable[path] if path in portable else path.read_bytes()

    def relative(self, path: Path) -> str:
        """``path`` relative to the main file's folder, '/'-separated: the same on every machine."""
        return _relative(path, self.xml)


def scene_files(xml: Path) -> SceneFiles:
    """The files Mitsuba loads for the scene ``xml``: includes (recursively) and referenced files.

    Raises
    ------
    UserError
        A file is malformed XML, missing, or names an undefined ``$parameter``; an include cycle.
    """
    xml = Path(os.path.abspath(xml))
    memo = _WALKS.get(xml)
    if memo is not None and memo[0] == _stamps(memo[1].all()):
        return memo[1]
    walk = _Walk(xml)
    walk.file(xml, (xml.parent,), ())
    roots = (*reversed(walk.path_folders), xml.parent)
    data = [_find_data(name, source, roots, xml) for name, source, _ in walk.names]
    files = SceneFiles(xml, tuple(dict.fromkeys(walk.includes)), tuple(dict.fromkeys(data)), walk.portable(data))
    _WALKS[xml] = (_stamps(files.all()), files)
    return files


def _stamps(paths) -> tuple:
    """(mtime, size) of each file, None for one that is gone."""
    out = []
    for p in paths:
        try:
            st = p.stat()
        except OSError:
            out.append(None)
        else:
            out.append((st.st_mtime_ns, st.st_size))
    return tuple(out)


_WALKS: dict[Path, tuple[tuple, SceneFiles]] = {}
"""Each scene's files by its main file, with the `_stamps` of every file listed: every cache key needs the scene
hash, and a scene is walked again only when one of its files changed or went (a file that appears later where
Mitsuba would look first is seen once one of them changes)."""


class _Walk:
    """What one walk over a scene's XML files collects, in document order."""

    def __init__(self, main: Path):
        self.main = main
        self.params: dict[str, str] = {}
        self.includes: list[Path] = []
        # (file name after substitution, the XML file naming it, the attribute holding it)
        self.names: list[tuple[str, Path, tuple[ET.Element, str]]] = []
        self.path_folders: list[Path] = []
        self.trees: dict[Path, ET.Element] = {}  # each XML file's elements, parsed once
        self.included: list[tuple[Path, Path, tuple[ET.Element, str]]] = []  # (includer, included, attribute)
        self.paths: list[tuple[Path, ET.Element]] = []  # (XML file, <path> element)
        self.absolute = False  # whether a file or folder is named by an absolute path

    def file(self, path: Path, folders: tuple[Path, ...], stack: tuple[Path, ...]) -> None:
        """Visit every element of ``path``; ``folders`` is where its includes are looked up."""
        if path in stack:
            chain = " -> ".join(_relative(p, self.main) for p in (*stack[stack.index(path):], path))
            raise UserError(f"{self.main}: include cycle {chain}; remove one of these <include> elements")
        if len(stack) > MAX_INCLUDE_DEPTH:
            raise UserError(f"{self.main}: includes nest deeper than {MAX_INCLUDE_DEPTH} at "
                            f"{_relative(path, self.main)}; flatten them")
        check_regular(path, what="included XML file" if stack else "Mitsuba scene", limit=XML_LIMIT, error=UserError)
        if path not in self.trees:
            try:
                self.trees[path] = ET.parse(path).getroot()
            except ET.ParseError as e:  # expat's message holds a position, never the file's text
                fix = f"fix it or the <include> in {stack[-1]}" if stack else "fix the scene file"
                raise UserError(f"{path}: not a well-formed XML file ({e}); {fix}") from None
        for el in self.trees[path].iter():
            attrs = {k: _substitute(v, self.params, path) for k, v in el.attrib.items()}
            self._element(el, attrs, path, folders, (*stack, path))

    def _element(self, el: ET.Element, attrs: dict, path: Path, folders, stack) -> None:
        tag = el.tag
        if tag == "default" and attrs.get("name"):
            self.params.setdefault(attrs["name"], attrs.get("value", ""))
        elif tag == "include" and "filename" in attrs:
            inc = _find(attrs["filename"], folders)
            if inc is None:
                raise UserError(f"{path}: included file {attrs['filename']} does not exist in "
                                f"{', '.join(map(str, folders))}; add it or fix the filename")
            self.includes.append(inc)
            self.included.append((path, inc, (el, "filename")))
            self.absolute |= Path(attrs["filename"]).is_absolute()
            self.file(inc, (inc.parent, *folders), stack)
        elif tag == "path" and "value" in attrs:
            folder = _find(attrs["value"], folders)
            if folder is None or not folder.is_dir():
                raise UserError(f"{path}: <path> folder {attrs['value']} does not exist; add it or fix the value")
            self.path_folders.append(folder)
            self.paths.append((path, el))
        elif (tag == "string" and attrs.get("name") == "filename" and "value" in attrs) or \
                (tag == "spectrum" and "filename" in attrs):
            key = "value" if tag == "string" else "filename"
            self.names.append((attrs[key], path, (el, key)))
            self.absolute |= Path(attrs[key]).is_absolute()

    def portable(self, data: list[Path]) -> tuple[tuple[Path, bytes], ...]:
        """`SceneFiles.portable`, given the file each of `names` was found to be."""
        if not (self.absolute or self.paths):
            return ()
        named: dict[Path, list[tuple[tuple[ET.Element, str], str]]] = {}  # XML file -> (attribute, new value)
        for (_, source, attr), target in zip(self.names, data):
            named.setdefault(source, []).append((attr, _relative(target, self.main)))
        for source, inc, attr in self.included:
            named.setdefault(source, []).append((attr, _relative(inc, source)))
        for source, el in self.paths:
            named.setdefault(source, [])
        out = []
        for source, values in named.items():
            root = self.trees[source]
            for (el, key), value in values:
                el.set(key, value.replace("$", "\\$"))  # taken as it is, not as a parameter
            for parent in list(root.iter()):
                for el in [c for c in parent if c.tag == "path"]:
                    parent.remove(el)
            out.append((source, ET.tostring(root, encoding="utf-8")))
        return tuple(out)


def _relative(path: Path, main: Path) -> str:
    return Path(os.path.relpath(path, main.parent)).as_posix()


def _substitute(value: str, params: dict[str, str], path: Path) -> str:
    """``value`` with Mitsuba's ``$name`` substitution applied."""
    if "$" not in value:
        return value
    for name in sorted(params, key=len, reverse=True):
        key, out, pos = "$" + name, [], 0
        while (hit := value.find(key, pos)) >= 0:
            escaped = hit > 0 and value[hit - 1] == "\\"
            out.append(value[pos:hit] + (key if escaped else params[name]))
            pos = hit + len(key)
        value = "".join(out) + value[pos:]
    left = re.search(r"(?<!\\)\$(\w*)", value)
    if left:
        raise UserError(f"{path}: undefined parameter ${left.group(1)}; declare it with "
                        f'<default name="{left.group(1)}" value="..."/> before its first use')
    return value.replace("\\$", "$")


def _find(name: str, folders) -> Path | None:
    """The first ``folder / name`` that exists (``name`` itself when absolute), or None."""
    p = Path(name)
    if p.is_absolute():
        return Path(os.path.abspath(p)) if p.exists() else None
    for folder in folders:
        if (folder / p).exists():
            return Path(os.path.abspath(folder / p))
    return None


def _find_data(name: str, source: Path, roots, main: Path) -> Path:
    p = _find(name, roots)
    if p is None:
        where = "" if source == main else \
            f" (named in {source}: Mitsuba looks for it next to the main scene file, not next to the include)"
        raise UserError(f"{main}: referenced file {main.parent / name} does not exist{where}; add it or fix the "
                        "filename")
    check_regular(p, what="file the scene names", limit=DATA_LIMIT, error=UserError)
    return p


def content_hash(files: SceneFiles) -> str:
    """sha256 over the main file's content and each other file's relative name and content, the XML files as
    `SceneFiles.portable` has them: a copy of the scene's files in that form hashes the same wherever it is.

    A scene without includes or referenced files hashes to the sha256 of its XML text.
    """
    portable = dict(files.portable)
    h = hashlib.sha256(files.read(files.xml))
    for p in files.all()[1:]:
        name = files.relative(p).encode()
        h.update(b"%d:%s" % (len(name), name))
        h.update(hashlib.sha256(portable[p]).digest() if p in portable else _digest(p))
    return h.hexdigest()


def _digest(path: Path) -> bytes:
    # Every cache key needs the hash: a large mesh is re-read only when its mtime or size changed.
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _DIGESTS:
        with open(path, "rb") as f:
            _DIGESTS[key] = hashlib.file_digest(f, "sha256").digest()
    return _DIGESTS[key]


_DIGESTS: dict[tuple[str, int, int], bytes] = {}
"""sha256 of each file by (path, mtime, size)."""

_LOCATION = re.compile(r"(?:At|Error while loading) (.+?) \((line \d+, col \d+)\): ")
_PLUGIN = re.compile(r'failed to instantiate ([a-z_]{1,32}) plugin of type "([A-Za-z0-9_]{1,32})"')


def load_error_summary(error: BaseException, files: SceneFiles) -> str:
    """A one-line account of a Mitsuba load error that holds no byte of the files the scene references.

    Kept: the exception type; the innermost location, when it is one of the scene's XML files; the
    plugin that failed and its type (XML attributes); for an XML-level error, Mitsuba's phrase up to
    its first ": ", without quoted strings, tags or parameters. Dropped: everything a plugin says
    about its input (a PLY reader quotes the header it could not parse) and every nested cause.
    """
    text = str(error)
    loc = None
    for loc in _LOCATION.finditer(text):  # nested includes: the last location is the innermost
        pass
    where = ""
    if loc is not None:
        xmls = {Path(os.path.abspath(p)): p for p in (files.xml, *files.includes)}
        found = xmls.get(Path(os.path.abspath(loc.group(1))))
        where = f" at {files.relative(found)} {loc.group(2)}" if found is not None else ""
    plugin = _PLUGIN.search(text)
    if plugin:
        what = f"cannot create the {plugin.group(1)} plugin {plugin.group(2)!r}; check its type and the files it names"
    else:
        rest = text[loc.end():] if loc is not None else re.sub(r"^\[[^\]]*\]\s*", "", text)
        phrase = re.sub(r'"[^"]*"|<[^>]*>|\$\w*', "", rest.split(": ")[0].split("\n")[0])
        what = re.sub(r"[^A-Za-z0-9 ,.()_-]", "", " ".join(phrase.split()))[:_EXCERPT_CHARS]
    return f"{type(error).__name__}{where}: {what}" if what else f"{type(error).__name__}{where}"


def warn_float32_precision(xml: Path, lo: np.ndarray, hi: np.ndarray) -> None:
    """Warn (`PrecisionWarning`) when float32 cannot resolve the scene at its distance from the origin.

    The spacing of float32 values at the bounding box's largest absolute coordinate is compared with
    `FLOAT32_SPACING_REL` times the box's diagonal.
    """
    offset = float(np.max(np.abs(np.concatenate([lo, hi]))))
    diag = float(np.linalg.norm(np.asarray(hi) - np.asarray(lo)))
    spacing = offset * 2.0 ** -23
    if spacing > FLOAT32_SPACING_REL * diag:
        warnings.warn(f"{xml}: the scene lies {offset:.3g} from the origin but is only {diag:.3g} across: "
                      f"float32 spacing there ({spacing:.3g}) exceeds {FLOAT32_SPACING_REL:g} of its size, so "
                      "depth, shadows and ground truth lose precision; move the scene near the origin",
                      PrecisionWarning, stacklevel=3)
