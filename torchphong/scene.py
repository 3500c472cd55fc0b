"""The scene file ([docs/scene-file.md](scene-file.md)): strict validation, then meshes, camera and lights.

Every error names the key (``meshes[1].material.kd``) or the file, and is raised before
anything is rendered or written.
"""

from __future__ import annotations

import inspect
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ._checks import InputError
from ._json_values import check_object, json_type, matrix4, number, read_json_file, rgb, vector3
from .camera import PROJECTIONS, Camera
from .lights import Lights
from .lights_file import parse_lights
from .limits import check_limit
from .gltf_material import METALLIC_ROUGHNESS
from .mesh import NORMAL_SOURCES, Mesh, load_mesh_file
from .textures import TextureCache
from .reflection import CONVENTIONS
from .specular_power import SPECULAR_POWERS

if TYPE_CHECKING:
    import trimesh

SHADING = ("flat", "gouraud", "phong")
#: trimesh.creation functions a scene may name, with their keyword arguments.
PRIMITIVES = ("annulus", "box", "capsule", "cone", "cylinder", "icosahedron", "icosphere", "torus", "uv_sphere")
MATERIAL_DEFAULTS = {"ka": 0.0, "kd": 1.0, "ks": 0.0, "shininess": 1.0, "ke": 0.0}
IMAGE_DEFAULTS = {"width": 256, "height": 256, "background": [0.0, 0.0, 0.0]}
CAMERA_DEFAULTS = {"eye": [0.0, 0.0, 3.0], "target": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y": 45.0,
                   "near": 0.01, "far": 100.0, "projection": "perspective", "ortho_height": 2.0}
_MESH_KEYS = ("path", "primitive", "transform", "material", "vertex_normals", "metallic_roughness")


@dataclass(frozen=True)
class Scene:
    """A validated scene: everything ``render`` needs, meshes already loaded.

    Attributes:
        width: the image's width in pixels.
        height: the image's height in pixels.
        background: the linear RGB of pixels no mesh covers.
        camera: one [`Camera`][torchphong.camera.Camera] (``B = 1``).
        shading: ``"flat"``, ``"gouraud"`` or ``"phong"``.
        meshes: ``[(mesh, material)]`` with every material key resolved.
        lights: the [`Lights`][torchphong.lights.Lights].
        convention: ``"lecture"`` (the mirror direction's ``r.v``) or ``"opengl"``
            ([docs/lighting.md](lighting.md)).
        two_sided: whether a surface seen from behind is lit as its front.
        specular_power: how ``(r.v)^n`` is computed: ``"exact"`` or a faster approximation
            ([docs/scene-file.md](scene-file.md)).
        antialias: whether silhouette and occlusion edges are antialiased.

    Examples:
        >>> scene = load_scene({"meshes": [{"primitive": "box", "material": {"kd": [0.8, 0.2, 0.2]}}],
        ...                     "lights": [{"type": "directional", "direction": [0, -1, -1], "color": 1}]})
        >>> (scene.width, scene.height), scene.camera.eye.shape, scene.meshes[0][1]["kd"]
        ((256, 256), torch.Size([1, 3]), [0.8, 0.2, 0.2])
    """

    width: int
    height: int
    background: tuple[float, float, float]
    camera: Camera
    shading: str
    meshes: list[tuple[Mesh, dict[str, Any]]]
    lights: Lights
    convention: str = "lecture"
    two_sided: bool = False
    specular_power: str = "exact"
    antialias: bool = False


def _integer(value: Any, where: str, *, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{where}: expected an integer, got {json_type(value)}")
    if value < minimum:
        raise InputError(f"{where}: must be >= {minimum}, got {value}")
    return value


def _choice(value: Any, where: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise InputError(f"{where}: must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def _boolean(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"{where}: expected true or false, got {json_type(value)}")
    return value


def resolve_material(value: Any, where: str, file: dict[str, Any] | None = None, file_where: str = "") -> dict[str, Any]:
    """``value``'s material keys over ``file``'s (a mesh file's own material) over the
    defaults, resolved. Only the values used are checked: a file's value out of range is
    an error (naming ``file_where``) unless the scene overrides it."""
    check_object(value, where, allowed=MATERIAL_DEFAULTS)

    def source(name: str) -> tuple[Any, str]:
        """The value of key ``name`` and what to call it in an error."""
        if name in value:
            return value[name], f"{where}.{name}"
        if file and name in file:
            return file[name], f"{file_where}: the file's material {name}"
        return MATERIAL_DEFAULTS[name], name

    sources = {name: source(name) for name in MATERIAL_DEFAULTS}
    resolved = {}
    for name in ("ka", "kd", "ks"):
        given, label = sources[name]
        resolved[name] = rgb(given, label)
        if max(resolved[name]) > 1.0:
            override = f" (set {where}.{name} to override it)" if name not in value else ""
            raise InputError(f"{label}: coefficients must be in [0, 1], got {given}{override}")
    resolved["shininess"] = number(sources["shininess"][0], sources["shininess"][1], minimum=0.0)
    resolved["ke"] = rgb(*sources["ke"])  # an emission: at least 0, and it may exceed 1
    for name in ("alpha", "alpha_cutoff"):  # a file's alpha test (torchphong.alpha)
        if file and name in file:
            resolved[name] = file[name]
    return resolved


def _primitive(entry: dict, where: str) -> trimesh.Trimesh:
    name = entry["primitive"]
    if name not in PRIMITIVES:
        raise InputError(f"{where}.primitive: unknown primitive {name!r} (one of {', '.join(PRIMITIVES)})")
    import trimesh.creation  # here, not at import: it costs a second of start-up

    if name == "icosphere" and isinstance(entry.get("subdivisions"), int):  # 20 faces, x4 per subdivision
        check_limit("faces", 20 * 4 ** min(max(entry["subdivisions"], 0), 64), f"{where}.subdivisions: faces")
    create = getattr(trimesh.creation, name)
    parameters = [p for p, spec in inspect.signature(create).parameters.items()
                  if spec.kind not in (spec.VAR_KEYWORD, spec.VAR_POSITIONAL) and p != "transform"]
    arguments = {k: v for k, v in entry.items() if k not in _MESH_KEYS}
    check_object(arguments, where, allowed=set(parameters) | set(_MESH_KEYS))
    try:
        mesh = create(**arguments)
    except Exception as error:  # trimesh raises many kinds for bad arguments
        raise InputError(f"{where}: trimesh.creation.{name}({arguments}) failed: {error}") from None
    if len(mesh.faces) == 0:
        raise InputError(f"{where}: trimesh.creation.{name}({arguments}) made no faces")
    check_limit("faces", len(mesh.faces), f"{where}: faces")
    return mesh


def _meshes(value: Any, base: Path) -> list[tuple[Mesh, dict[str, Any]]]:
    if not isinstance(value, list):
        raise InputError(f"meshes: expected a list of meshes, got {json_type(value)}")
    loaded = []
    textures = TextureCache()  # an image that several meshes name is decoded once
    for i, entry in enumerate(value):
        where = f"meshes[{i}]"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: expected an object, got {json_type(entry)}")
        if ("path" in entry) == ("primitive" in entry):
            raise InputError(f"{where}: give exactly one of 'path' and 'primitive'")
        transform = matrix4(entry["transform"], f"{where}.transform") if "transform" in entry else None
        normals = _choice(entry.get("vertex_normals", "auto"), f"{where}.vertex_normals", NORMAL_SOURCES)
        given = entry.get("material", {})
        resolve_material(given, f"{where}.material")  # checked before any file is read
        if "path" in entry:
            check_object(entry, where, allowed=_MESH_KEYS)
            if not isinstance(entry["path"], str):
                raise InputError(f"{where}.path: expected a string, got {json_type(entry['path'])}")
            path = base / entry["path"]
            if not path.is_file():
                raise InputError(f"{where}.path: mesh file {path} does not exist")
            pbr = _choice(entry.get("metallic_roughness", "approximate"), f"{where}.metallic_roughness",
                          METALLIC_ROUGHNESS)
            meshes = load_mesh_file(path, transform=transform, vertex_normals=normals, name=where, textures=textures,
                                    metallic_roughness=pbr)
        else:
            meshes = [Mesh.from_trimesh(_primitive(entry, where), transform=transform, vertex_normals=normals,
                                        name=where)]
        # The scene's keys override the file's material, which overrides the defaults.
        loaded += [(mesh, resolve_material(given, f"{where}.material", mesh.material, f"{where}.path: {entry.get('path')}"))
                   for mesh in meshes]
    return loaded


def parse_scene(document: Any, *, base: Path = Path(".")) -> Scene:
    """A [`Scene`][] from a parsed scene JSON; mesh paths are relative to ``base``."""
    check_object(document, "scene", allowed=("image", "camera", "shading", "meshes", "lights", "convention",
                                             "two_sided", "specular_power", "antialias"), required=("meshes",))
    convention = _choice(document.get("convention", "lecture"), "convention", CONVENTIONS)
    image = dict(IMAGE_DEFAULTS, **check_object(document.get("image", {}), "image", allowed=IMAGE_DEFAULTS))
    width = _integer(image["width"], "image.width", minimum=1)
    height = _integer(image["height"], "image.height", minimum=1)
    check_limit("pixels", width * height, "image: width x height")
    background = tuple(rgb(image["background"], "image.background"))
    camera = dict(CAMERA_DEFAULTS, **check_object(document.get("camera", {}), "camera", allowed=CAMERA_DEFAULTS))
    # Types here; ranges (near < far, fov_y, eye != target, ...) in Camera.look_at.
    camera_t = Camera.look_at(
        vector3(camera["eye"], "camera.eye"), vector3(camera["target"], "camera.target"),
        vector3(camera["up"], "camera.up", nonzero=True), aspect=width / height,
        fov_y=number(camera["fov_y"], "camera.fov_y"), near=number(camera["near"], "camera.near"),
        far=number(camera["far"], "camera.far"),
        projection=_choice(camera["projection"], "camera.projection", PROJECTIONS),
        ortho_height=number(camera["ortho_height"], "camera.ortho_height"))
    return Scene(
        width=width,
        height=height,
        background=background,
        camera=camera_t,
        shading=_choice(document.get("shading", "phong"), "shading", SHADING),
        meshes=_meshes(document["meshes"], base),
        lights=parse_lights(document.get("lights", []), convention=convention),
        convention=convention,
        two_sided=_boolean(document.get("two_sided", False), "two_sided"),
        specular_power=_choice(document.get("specular_power", "exact"), "specular_power", SPECULAR_POWERS),
        antialias=_boolean(document.get("antialias", False), "antialias"),
    )


def load_scene(source: str | os.PathLike | dict) -> Scene:
    """Read and validate a scene file (or a parsed scene); mesh paths are relative to the file.

    Args:
        source: a scene file's path, or its parsed JSON ([docs/scene-file.md](scene-file.md));
            a parsed scene's mesh paths are relative to the working directory.

    Raises:
        InputError (a ValueError): naming the key or file that is wrong.

    Examples:
        >>> scene = load_scene({"image": {"width": 32, "height": 24}, "meshes": [{"primitive": "icosphere"}],
        ...                     "lights": [{"type": "point", "position": [1, 2, 3], "color": 1}]})
        >>> scene.width, scene.height, scene.shading, scene.lights.point.count
        (32, 24, 'phong', 1)
    """
    if isinstance(source, dict):
        return parse_scene(source)
    path = Path(source)
    document = read_json_file(path, "scene")
    try:
        return parse_scene(document, base=path.parent)
    except InputError as error:
        raise InputError(f"{path}: {error}") from None
