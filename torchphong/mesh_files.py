"""Reading mesh files as their authors wrote them: what an OBJ or glTF names, and the
forms trimesh alone would misread or drop without a word.

- OBJ: the MTL libraries and their textures (names may hold spaces, after any options),
  the materials at full precision, and relative (negative) face indices, which count
  back from the last vertex written *before* the face.
- glTF: external buffers and images must exist; a compression extension that cannot be
  decoded (Draco without its decoder) is an error, not a mesh of zeros.
- What a file asks for that is not read is said, or an error where it is required
  (`torchphong.unread`).
- Every file a mesh file names lies in the mesh file's folder tree, unless
  ``TORCHPHONG_ASSETS_ANYWHERE=1``.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ._checks import InputError
from .unread import mtl_unread, notice

#: Set to 1 to let a mesh file name material libraries and textures outside its own folder tree.
ANYWHERE = "TORCHPHONG_ASSETS_ANYWHERE"
#: The MTL texture maps read, and the material term each one multiplies.
MTL_MAPS = {"map_ka": "ka", "map_kd": "kd", "map_ks": "ks", "map_ke": "ke", "norm": "normal", "map_bump": "normal",
            "bump": "normal"}
_MTL_VALUES = {"ka": "ka", "kd": "kd", "ks": "ks", "ns": "shininess", "ke": "ke"}
#: MTL map options and how many arguments each takes (``-o``, ``-s``, ``-t``: 1 to 3 numbers).
_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
                "-mm": 2, "-texres": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3}
#: MTL illumination models without highlights: 0 (colour only) and 1 (ambient and diffuse).
_NO_HIGHLIGHT = (0, 1)
#: The optional package trimesh decodes a glTF extension with, and how to install it.
_DECODERS = {"KHR_draco_mesh_compression": ("DracoPy", "pip install 'torchphong[draco]'")}


def assets_anywhere() -> bool:
    """Whether ``TORCHPHONG_ASSETS_ANYWHERE`` is ``1``, and only that spelling (a security
    switch: ``0``, ``true``, `` 1`` and the rest keep a mesh's files in its folder tree)."""
    return os.environ.get(ANYWHERE) == "1"


def resolver(mesh: Path) -> Any:
    """The trimesh resolver of the files ``mesh`` names: confined to its folder tree by trimesh
    itself (from trimesh 5), and allowed anywhere when `assets_anywhere`."""
    import inspect

    from trimesh.resolvers import FilePathResolver

    if assets_anywhere() and "allow_anywhere" in inspect.signature(FilePathResolver).parameters:
        return FilePathResolver(mesh, allow_anywhere=True)
    return FilePathResolver(mesh)


def beside(named: Path, mesh: Path, where: str, what: str) -> Path:
    """``named``, a file that the mesh file ``mesh`` names, if it lies in ``mesh``'s folder tree
    (a scene's assets stay where the scene is) or ``TORCHPHONG_ASSETS_ANYWHERE=1`` allows it."""
    if not assets_anywhere() and not named.resolve().is_relative_to(mesh.parent.resolve()):
        raise InputError(f"{where}.path: {mesh} names {what} {named}, outside its folder "
                         f"(set {ANYWHERE}=1 to allow that)")
    return named


def map_file_name(line: str) -> str:
    """The file an MTL map statement names: the rest of the line after the keyword and its
    options (``map_Kd -s 2 2 my texture.png`` names ``my texture.png``), spaces kept."""
    words = list(re.finditer(r"\S+", line))[1:]
    i = 0
    while i < len(words) - 1 and words[i].group().lower() in _MAP_OPTIONS:
        count = _MAP_OPTIONS[words[i].group().lower()]
        i += 1
        if count == 3:  # up to three numbers
            taken = 0
            while taken < 3 and i < len(words) - 1 and re.fullmatch(r"[-+]?[\d.]+(e[-+]?\d+)?", words[i].group(), re.I):
                i, taken = i + 1, taken + 1
        else:
            i += count
    name = line[words[min(i, len(words) - 1)].start():].strip() if words else ""
    return name[1:-1] if len(name) > 1 and name[0] == name[-1] == '"' else name


def portable(name: str) -> str:
    """A file name as a tool on Windows writes it (``.\\textures\\wood.jpg``, as 3ds Max
    exports it) with forward slashes, so it names the same file here; others unchanged."""
    return name.replace("\\", "/")


def _library_paths(rest: str, obj: Path, where: str) -> list[Path]:
    """The libraries an ``mtllib`` line names: the whole rest of the line when that file
    exists (a name with spaces), else each word (the format allows several)."""
    rest = portable(rest)
    whole = obj.parent / rest
    names = [whole] if whole.is_file() else [obj.parent / word for word in rest.split()]
    for library in names:
        beside(library, obj, where, "material library")
        if not library.is_file():
            raise InputError(f"{where}.path: {obj} names material library {library}, which does not exist")
    return names


def obj_materials(path: Path, where: str) -> dict[str, dict[str, Any]]:
    """The materials of an OBJ's MTL libraries: ``{name: {"values": {...}, "maps": {key: path}}}``,
    read here at full precision (trimesh keeps 8-bit colours, and drops a library it cannot
    parse, such as one with a single-number ``Ks``, which the format allows). An ``illum``
    of 0 or 1 (no highlights) makes ``ks`` 0.

    Every MTL library and texture the file names must exist: a missing one is an error
    naming it (trimesh would render the mesh without it).
    """
    materials: dict[str, dict[str, Any]] = {}
    unread: list[str] = []
    for line in path.read_text(errors="replace").splitlines():
        words = line.split()
        if len(words) < 2 or words[0] != "mtllib":
            continue
        for library in _library_paths(line.split(None, 1)[1].strip(), path, where):
            _read_library(library, path, where, materials, unread)
    notice(path, where, unread)
    for material in materials.values():
        if material.pop("illum", None) in _NO_HIGHLIGHT:
            material["values"]["ks"] = [0.0, 0.0, 0.0]
    return materials


def _read_library(library: Path, obj: Path, where: str, materials: dict[str, dict[str, Any]],
                  unread: list[str]) -> None:
    """Read the MTL ``library`` into ``materials``; what it asks for that is not read goes
    to ``unread``."""
    current = None
    for number, line in enumerate(library.read_text(errors="replace").splitlines(), start=1):
        words = line.split()
        if not words:
            continue
        key = words[0].lower()
        if mtl_unread(words) is not None:
            unread.append(mtl_unread(words))
        if key == "newmtl":
            current = materials.setdefault(" ".join(words[1:]), {"values": {}, "maps": {}})
        elif current is None or len(words) < 2:
            continue
        elif key in MTL_MAPS:
            texture = beside(library.parent / portable(map_file_name(line)), obj, where, "texture")
            if not texture.is_file():
                raise InputError(f"{where}.path: {library} line {number} names texture {texture}, "
                                 "which does not exist")
            current["maps"][key] = texture
        elif key == "illum":
            current["illum"] = int(words[1]) if words[1].isdigit() else None
        elif key in _MTL_VALUES:
            try:
                numbers = [float(w) for w in words[1:4]]
            except ValueError:
                raise InputError(f"{where}.path: {library} line {number}: {words[0]} needs a number "
                                 "or an RGB triple") from None
            name = _MTL_VALUES[key]
            # "Ks r [g b]": g and b default to r.
            current["values"][name] = numbers[0] if name == "shininess" else (numbers + numbers[:1] * 2)[:3]


#: A vertex, normal or texture coordinate line with a coordinate that is not finite.
_NON_FINITE = re.compile(r"^[ \t]*v[nt]?[ \t][^#\n]*?\b(nan|inf|infinity)\b", re.I | re.M)


def check_finite_obj_numbers(text: str, path: Path, where: str) -> None:
    """An [`InputError`][torchphong._checks.InputError] naming the first line of the OBJ ``text``
    whose coordinates
    are not finite (``nan``, ``inf``: trimesh's reader fails on them with a message about
    unmatched data)."""
    found = _NON_FINITE.search(text)
    if found:
        number = text.count("\n", 0, found.start()) + 1
        line = text[found.start():].split("\n", 1)[0].strip()
        raise InputError(f"{where}.path: {path} line {number}: coordinates must be finite numbers, got {line!r}")


_RELATIVE_FACE = re.compile(r"^[ \t]*f[ \t][^#\n]*-", re.M)
_COUNTED = {"v": 0, "vt": 1, "vn": 2}


def absolute_obj_indices(text: str) -> str | None:
    """``text``, an OBJ, with relative face indices (``f -4 -3 -2 -1``: counted back from
    the last vertex, texture coordinate or normal written before the face) made absolute;
    None when it has none. trimesh counts them back from the end of the file, which folds
    every block of such faces onto the last one."""
    if not _RELATIVE_FACE.search(text):
        return None
    counts = [0, 0, 0]
    lines = text.splitlines()
    for n, line in enumerate(lines):
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        if words[0] in _COUNTED:
            counts[_COUNTED[words[0]]] += 1
        elif words[0] == "f" and "-" in line:
            lines[n] = "f " + " ".join(
                "/".join(str(counts[k] + 1 + int(i)) if i.startswith("-") else i for k, i in enumerate(corner.split("/")))
                for corner in words[1:])
    return "\n".join(lines) + "\n"


def _polygon_triangles(points: np.ndarray) -> np.ndarray | None:
    """The triangles ``(T, 3)`` (corner indices, the polygon's own winding) of a simple
    polygon ``(n, 3)`` that is not convex, by ear clipping (Mapbox's earcut) in its plane;
    None for a convex or flat-degenerate one, which a fan triangulates as well."""
    normal = np.cross(points, np.roll(points, -1, axis=0)).sum(axis=0)  # Newell's: twice the area, along the normal
    axis = int(np.argmax(np.abs(normal)))
    if normal[axis] == 0:
        return None
    plane = np.delete(points, axis, axis=1)
    if normal[axis] * (1 if axis != 1 else -1) < 0:  # seen from the normal's side: counter-clockwise
        plane = plane[:, ::-1]
    edges = np.roll(plane, -1, axis=0) - plane
    turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    if (turns >= 0).all():
        return None
    import mapbox_earcut

    triangles = mapbox_earcut.triangulate_float64(np.ascontiguousarray(plane), np.array([len(plane)], np.uint32))
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    a, b, c = (plane[triangles[:, k]] for k in range(3))
    clockwise = ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]) < 0
    triangles[clockwise] = triangles[clockwise][:, ::-1]
    return triangles


def triangulated_polygons(text: str) -> str | None:
    """``text``, an OBJ with absolute face indices, with each face of four or more corners
    that is not convex written as the triangles of its ear clipping (trimesh fans every
    polygon from its first corner, which fills a concave one's notches: a ring drawn as a
    disc); None when it has no such face. Convex faces are left as they are."""
    lines = text.splitlines()
    polygons = [n for n, line in enumerate(lines) if line[:2] == "f " and len(line.split()) > 4]
    if not polygons:
        return None
    vertices = np.array([[float(x) for x in line.split()[1:4]] for line in lines if line[:2] == "v "], np.float64)
    changed = False
    for n in polygons:
        corners = lines[n].split("#", 1)[0].split()[1:]
        try:
            points = vertices[[int(corner.split("/")[0]) - 1 for corner in corners]]
        except (ValueError, IndexError):  # a bad index: trimesh's reading says what it says of it
            continue
        triangles = _polygon_triangles(points)
        if triangles is not None:
            lines[n] = "\n".join("f " + " ".join(corners[i] for i in triangle) for triangle in triangles)
            changed = True
    return "\n".join(lines) + "\n" if changed else None


def check_gltf_references(document: dict[str, Any], path: Path, where: str) -> None:
    """A ``.gltf``'s external buffers and images (its JSON ``document``) must exist (a
    ``.glb`` embeds its own)."""
    for kind in ("buffers", "images"):
        if not isinstance(document.get(kind, []), list):
            raise InputError(f"{where}.path: {path}: glTF {kind!r} must be a list")
        for item in document.get(kind, []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:") and \
                    not beside(path.parent / uri, path, where, kind[:-1]).is_file():
                raise InputError(f"{where}.path: {path} names {kind[:-1]} {path.parent / uri}, which does not exist")


class _UndecodedExtensions(logging.Filter):
    """Takes out of trimesh's log the glTF extensions it reports it could not decode (it
    leaves their geometry as placeholder zeros), keeping their names."""

    def __init__(self) -> None:
        super().__init__()
        self.extensions: list[str] = []

    def filter(self, record: logging.LogRecord) -> bool:
        if "didn't decode" in str(record.msg):
            self.extensions += [name.strip() for arg in record.args or () for name in str(arg).split(",")]
            return False
        return "failed to process extension" not in str(record.msg)  # the same failure, said first


@contextlib.contextmanager
def decoded_geometry(path: Path, where: str) -> Iterator[None]:
    """Within, trimesh loads ``path``; an extension it could not decode (Draco-compressed
    geometry without a Draco decoder, for one) is an error naming the file, the extension
    and what to install."""
    import trimesh.util

    logger, undecoded = trimesh.util.log, _UndecodedExtensions()
    level = logger.level
    logger.addFilter(undecoded)
    if logger.getEffectiveLevel() > logging.WARNING:  # the report must be made to be seen
        logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.removeFilter(undecoded)
        logger.setLevel(level)
    if undecoded.extensions:
        reasons = "; ".join(_why_undecoded(name) for name in dict.fromkeys(undecoded.extensions))
        raise InputError(f"{where}.path: {path}: its geometry cannot be decoded ({reasons})")


def _why_undecoded(extension: str) -> str:
    if extension not in _DECODERS:
        return f"{extension}: trimesh has no decoder for it"
    module, install = _DECODERS[extension]
    try:
        installed = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a module set to None in sys.modules, so blocked
        installed = False
    if not installed:
        return f"{extension} needs the {module} decoder: {install}"
    return f"{extension}: {module} could not decode it (damaged data?)"
