"""Meshes: the trimesh boundary, vertex normals as the lecture defines them, and packing.

A [`Mesh`][] is one triangle mesh in world space (its transform applied). A
[`MeshBatch`][] packs the meshes of ``B`` images into one vertex list and one face list
(indices global), with the image of each face and per-vertex material values, so that
images with different meshes and vertex counts rasterize in one call.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from ._checks import InputError, check_choice, shape_text
from ._host_facts import carry, keep_for, kept_for, remember
from ._numerics import unit_rows
from ._pinned import pinned
from ._tracing import tracing
from ._weld import weld_within
from . import gltf_uv
from .raster import face_corners
from .limits import check_limit
from .gltf_material import METALLIC_ROUGHNESS
from .materials import MATERIAL_TERMS, UNIFORM, one_value
from .normal_maps import NORMAL_MAP
from .mesh_files import (absolute_obj_indices, check_finite_obj_numbers, check_gltf_references, decoded_geometry,
                         obj_materials, resolver, triangulated_polygons)
from .textures import TextureCache, file_material, file_vertex_colours, sized_by_torchphong
from .unread import check_gltf, gltf_document

if TYPE_CHECKING:  # trimesh is imported where a mesh is made: it costs a second of start-up
    import trimesh

#: Where vertex normals come from: the file's where it has them (``auto``), always the
#: lecture's average, or always the file's.
NORMAL_SOURCES = ("auto", "average", "file")


def has_file_normals(mesh: trimesh.Trimesh) -> bool:
    """Whether ``mesh`` carries vertex normals its file gave (trimesh keeps those in its
    cache; asking for ``vertex_normals`` otherwise computes and caches them)."""
    return "vertex_normals" in mesh._cache


def face_normals(vertices: Tensor, faces: Tensor) -> Tensor:
    """Unit geometric normals ``(F, 3)`` (counter-clockwise = front); 0 for degenerate faces."""
    corners = face_corners(vertices, faces)
    cross = torch.linalg.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0], dim=-1)
    return unit_rows(cross)


def average_vertex_normals(vertices: Tensor, faces: Tensor, welded: Tensor | None = None) -> Tensor:
    """The lecture's vertex normals ``(V, 3)``: the normalised average of the unit normals of
    the faces that share each vertex (0 for a vertex no face uses).

    Vertices at the same position count as one (welded): a file that duplicates vertices,
    or splits them along a texture seam, gets no crease there. ``welded`` ``(V,)`` gives
    each vertex's representative instead (`MeshBatch.welded`, a rest pose's).
    Degenerate faces add nothing (their normal is 0). Differentiable with respect to
    ``vertices``.
    """
    normals = face_normals(vertices, faces)
    if welded is None:
        welded = weld_within(vertices.detach())
    corners = welded[faces.reshape(-1)]
    summed = vertices.new_zeros(len(vertices), 3).index_add_(0, corners, normals.repeat_interleave(3, dim=0))
    return unit_rows(summed[welded])


def vertex_frames(vertices: Tensor, faces: Tensor) -> Tensor:
    """``(V, 3, 3)`` an orthonormal frame at each vertex, rows ``(tangent, bitangent,
    normal)``: the average of the unit normals of the faces that use this vertex (split
    copies are not welded: a copy along a hard edge sees its own side's faces), the
    direction to the next corner of the vertex's first face made perpendicular to it, and
    their cross product. It turns with the surface: a rigid motion turns every frame by
    its rotation. Zero where it is undefined (a vertex no face uses, an edge along the
    normal)."""
    corners = faces.reshape(-1)
    normal = average_vertex_normals(vertices, faces, torch.arange(len(vertices), device=vertices.device))
    first = torch.full((len(vertices),), len(corners), dtype=corners.dtype, device=corners.device).scatter_reduce(
        0, corners, torch.arange(len(corners), device=corners.device), "amin")
    used = first < len(corners)
    first = torch.where(used, first, torch.zeros_like(first))
    onward = corners[first - first % 3 + (first + 1) % 3] if len(corners) else first
    edge = vertices[onward] - vertices
    tangent = unit_rows(edge - (edge * normal).sum(dim=1, keepdim=True) * normal)
    frame = torch.stack([tangent, torch.linalg.cross(normal, tangent, dim=1), normal], dim=1)
    return frame * used[:, None, None]


def carried_normals(normals: Tensor, rest_vertices: Tensor, vertices: Tensor, faces: Tensor) -> Tensor:
    """``normals`` ``(V, 3)`` given at ``rest_vertices``, carried to ``vertices`` (both
    ``(V, 3)``): each keeps its coordinates in its vertex's [`vertex_frames`][], so it
    turns with the faces around it: exactly under a rigid motion, and a flat face's
    normals stay its normal however it moves (a file's hard edges stay hard). Where a frame
    is undefined, the frame's normal. Differentiable with respect to ``vertices``."""
    rest, now = vertex_frames(rest_vertices, faces), vertex_frames(vertices, faces)
    carried = (now.transpose(1, 2) @ (rest @ normals.unsqueeze(2))).squeeze(2)
    defined = (rest != 0).any(dim=2).all(dim=1) & (now != 0).any(dim=2).all(dim=1)
    return torch.where(defined[:, None], unit_rows(carried), now[:, 2])


@dataclass(frozen=True)
class Mesh:
    """One world-space triangle mesh.

    Attributes:
        vertices: ``(V, 3)`` float64.
        faces: ``(F, 3)`` int64, counter-clockwise = front facing.
        vertex_normals: ``(V, 3)`` unit normals (the file's, or averaged); None (the
            default, for a mesh made from tensors) computes [`average_vertex_normals`][].
        vertex_colors: ``(V, 3)`` in [0, 1], or None when the mesh has none.
        uv: ``(V, 2)`` texture coordinates, or None.
        material: the material terms the file gives (``kd: [r, g, b]``, ``shininess: n``),
            defaults for the scene's (see `torchphong.textures`).
        textures: textures ``(3, H, W)`` of the material terms (``ka``, ``kd``, ``ks``,
            ``ke``) and a ``normal`` map (`torchphong.normal_maps`), sampled at ``uv``:
            integer sRGB texels or floating linear ones (see
            `linear_texels`).

    Examples:
        >>> triangle = Mesh(torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), torch.tensor([[0, 1, 2]]))
        >>> triangle.vertex_normals.tolist()  # averaged: counter-clockwise faces +z
        [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]
    """

    vertices: Tensor
    faces: Tensor
    vertex_normals: Tensor | None = None
    vertex_colors: Tensor | None = None
    uv: Tensor | None = None
    material: dict[str, Any] = field(default_factory=dict)
    textures: dict[str, Tensor] = field(default_factory=dict)
    #: Whether the normals were given (a file's, say): a batch then carries them when its
    #: vertices move; averaged ones are averaged again.
    normals_given: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        vertices, faces = self.vertices, self.faces
        if not isinstance(vertices, Tensor) or not vertices.is_floating_point() or vertices.ndim != 2 \
                or vertices.shape[1] != 3:
            raise InputError(f"Mesh.vertices must be a floating tensor of shape (V, 3), got {shape_text(vertices)}")
        if not isinstance(faces, Tensor) or faces.is_floating_point() or faces.ndim != 2 or faces.shape[1] != 3:
            raise InputError(f"Mesh.faces must be an integer tensor of shape (F, 3), got {shape_text(faces)}")
        if not tracing() and not bool(torch.isfinite(vertices).all()):
            raise InputError("Mesh.vertices must be finite: some coordinates are NaN or infinite")
        if len(faces) and not tracing() and (int(faces.min()) < 0 or int(faces.max()) >= len(vertices)):
            raise InputError(f"Mesh.faces: indices must be in [0, {len(vertices)}) for {len(vertices)} vertices")
        object.__setattr__(self, "normals_given", self.vertex_normals is not None)
        if self.vertex_normals is None:
            object.__setattr__(self, "vertex_normals", average_vertex_normals(vertices, faces.long()))

    @functools.cached_property
    def welded(self) -> Tensor:
        """``(V,)`` each vertex's representative: the first vertex at the same position."""
        return weld_within(self.vertices.detach())

    @staticmethod
    def from_trimesh(mesh: trimesh.Trimesh, *, transform: np.ndarray | None = None,
                     vertex_normals: str = "auto", name: str = "mesh",
                     mtl: dict[str, dict[str, Any]] | None = None, textures: TextureCache | None = None,
                     metallic_roughness: str = "approximate") -> Mesh:
        """A [`Mesh`][] from a trimesh, its 4 x 4 ``transform`` (column vectors) applied.

        ``vertex_normals``: ``"auto"`` uses the normals the file carried where it has them
        (transformed by the inverse transpose), else [`average_vertex_normals`][];
        ``"average"`` always averages; ``"file"`` requires the file's. A mirroring
        transform reverses the winding, so front faces stay front faces. The visual's
        material, UVs and textures are kept (``mtl``: an OBJ's materials, see
        `obj_materials`; ``textures``: decoded textures to
        share with other meshes; ``metallic_roughness``: how a glTF material's is read,
        `torchphong.gltf_material`).
        """
        if vertex_normals not in NORMAL_SOURCES:
            raise InputError(f"{name}.vertex_normals must be one of {NORMAL_SOURCES}, got {vertex_normals!r}")
        transform = np.eye(4) if transform is None else np.asarray(transform, dtype=np.float64)
        with np.errstate(invalid="ignore", over="ignore"):  # a non-finite result is an error below
            vertices = np.asarray(mesh.vertices, dtype=np.float64) @ transform[:3, :3].T + transform[:3, 3]
        check_finite_vertices(vertices, name)
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        linear = transform[:3, :3]
        if np.linalg.det(linear) < 0:
            faces = faces[:, ::-1].copy()
        vertices_t, faces_t = torch.from_numpy(vertices), torch.from_numpy(faces)
        if vertex_normals == "file" and not has_file_normals(mesh):
            raise InputError(f"{name}: vertex_normals is 'file' but the mesh file has no vertex normals")
        if vertex_normals != "average" and has_file_normals(mesh):
            normals = np.asarray(mesh.vertex_normals, dtype=np.float64) @ np.linalg.inv(linear)
            normals_t = unit_rows(torch.from_numpy(normals))
        else:
            normals_t = None  # averaged
        uv = None
        check_choice(f"{name}.metallic_roughness", metallic_roughness, METALLIC_ROUGHNESS)
        values, maps = file_material(mesh.visual, mtl or {}, name, textures or TextureCache(), metallic_roughness)
        colors = file_vertex_colours(mesh.visual, values)
        if getattr(mesh.visual, "uv", None) is not None and len(mesh.visual.uv) == len(vertices):
            uv = torch.from_numpy(np.asarray(mesh.visual.uv, dtype=np.float64)[:, :2].copy())
        else:
            maps = {}  # a texture without coordinates cannot be sampled: its factor stays
        try:
            return Mesh(vertices_t, faces_t, normals_t, colors, uv, values, maps)
        except InputError as error:  # a file's bad face indices, say: name the mesh
            raise InputError(f"{name}: {error}") from None


def check_finite_vertices(vertices: np.ndarray, name: str) -> None:
    """An [`InputError`][torchphong._checks.InputError] naming mesh ``name`` when some of its ``(V,
    3)`` ``vertices``
    are not finite (a file's NaN or infinite coordinates, or a transform that overflows)."""
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        raise InputError(f"{name}: {int((~finite).sum())} of its {len(vertices)} vertices are not finite (NaN or "
                         "infinite coordinates, in the file or after its transforms)")


def consistent_winding(mesh: trimesh.Trimesh) -> None:
    """Make the winding of ``mesh`` consistent across shared edges, in place, keeping the
    winding most of each connected piece's faces had.

    Faces wound against their neighbours would cancel in averaged normals. trimesh's
    ``fix_winding`` aligns each piece with its first face; where that flips most of the
    piece, the piece is flipped back, so one stray face never turns a mesh inside out.
    """
    import trimesh

    before = np.asarray(mesh.faces).copy()
    trimesh.repair.fix_winding(mesh)
    faces = np.asarray(mesh.faces).copy()
    flipped = ~(faces == before).all(axis=1)
    if not flipped.any():
        return
    for piece in trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(faces))):
        if flipped[piece].mean() > 0.5:
            faces[piece] = faces[piece, ::-1]
    mesh.faces = faces


def _load(path: Path, name: str, document: dict[str, Any] | None = None) -> trimesh.Trimesh | trimesh.Scene:
    """trimesh's reading of ``path``, its vertices exactly as written (relative OBJ face
    indices made absolute first, see `absolute_obj_indices`,
    and concave polygons ear-clipped, `triangulated_polygons`;
    a glTF's textures at the coordinates they name, `torchphong.gltf_uv`, from its
    JSON ``document``)."""
    import trimesh

    source, file_type, edited = path, None, None  # edited: the glTF's coordinates, where trimesh misreads them
    if document is not None:
        coordinates, _ = gltf_uv.material_coordinates(document)
        if gltf_uv.needs_edit(coordinates):
            edited = coordinates
            source, file_type = gltf_uv.file_with(gltf_uv.edited(document, coordinates), path), path.suffix.lower()[1:]
    elif path.suffix.lower() == ".obj":
        text = path.read_text(errors="replace")
        check_finite_obj_numbers(text, path, name)
        absolute = absolute_obj_indices(text)
        absolute = triangulated_polygons(text if absolute is None else absolute) or absolute
        if absolute is not None:
            source, file_type = trimesh.util.wrap_as_stream(absolute.encode()), "obj"
    with sized_by_torchphong(), decoded_geometry(path, name):
        loaded = trimesh.load(source, file_type=file_type, process=False, resolver=resolver(path))
    if edited is not None:
        gltf_uv.apply(loaded, document, edited)
    return loaded


def load_mesh_file(path: str | os.PathLike, *, transform: np.ndarray | None = None,
                   vertex_normals: str = "auto", name: str = "mesh",
                   textures: TextureCache | None = None, metallic_roughness: str = "approximate") -> list[Mesh]:
    """Every mesh in a file trimesh can load (a scene's node transforms applied, then ``transform``).

    A mesh whose normals come from the file keeps its vertices exactly as written, so the
    split vertices of an authored hard edge stay split. A mesh whose normals are averaged
    gets trimesh's default processing (duplicated vertices merged, so a seam does not split
    a normal) and a consistent winding. Materials, UVs and textures come along (see
    `torchphong.textures`; ``textures`` shares decoded ones between files); a texture
    or material library the file names but that is missing is an error, and so is geometry
    that cannot be decoded (see `torchphong.mesh_files`). ``metallic_roughness``: how
    a glTF's is read (`torchphong.gltf_material`).
    """
    path = Path(path)
    mtl = obj_materials(path, name) if path.suffix.lower() == ".obj" else {}
    document = None
    if path.suffix.lower() in (".gltf", ".glb"):
        document = gltf_document(path, name)
        if path.suffix.lower() == ".gltf":
            check_gltf_references(document, path, name)
        check_gltf(document, path, name, metallic_roughness=metallic_roughness)
    try:
        loaded = _load(path, name, document)
    except InputError:
        raise
    except Exception as error:  # trimesh raises many kinds for unreadable files
        raise InputError(f"{name}.path: cannot load mesh file {path} ({type(error).__name__}: {error})") from None
    return meshes_of_trimesh(loaded, transform=transform, vertex_normals=vertex_normals, name=name, mtl=mtl,
                             textures=textures, source=f"{name}.path: {path}", metallic_roughness=metallic_roughness)


def meshes_of_trimesh(loaded: trimesh.Trimesh | trimesh.Scene, *, transform: np.ndarray | None = None,
                      vertex_normals: str = "auto", name: str = "mesh", mtl: dict[str, dict[str, Any]] | None = None,
                      textures: TextureCache | None = None, source: str = "",
                      metallic_roughness: str = "approximate") -> list[Mesh]:
    """Every triangle mesh of a trimesh mesh or scene (node transforms applied, then
    ``transform``), as [`load_mesh_file`][] makes them: processed (duplicated vertices
    merged, winding made consistent) where normals are averaged. ``loaded`` is changed by
    that processing: pass a copy of what must stay. ``source`` names it in errors.
    """
    import trimesh

    source = source or f"{name}: the trimesh object"
    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            node_transform, geometry = loaded.graph[node]
            if isinstance(loaded.geometry[geometry], trimesh.Trimesh):
                parts.append((loaded.geometry[geometry], node_transform))
    elif isinstance(loaded, trimesh.Trimesh):
        parts = [(loaded, np.eye(4))]
    else:
        parts = []
    parts = [(m, t) for m, t in parts if len(m.faces)]
    if not parts:
        raise InputError(f"{source} holds no triangle mesh")
    check_limit("faces", sum(len(m.faces) for m, _ in parts), f"{source}: faces")
    for mesh in {id(m): m for m, _ in parts}.values():  # a mesh that several nodes show, once
        check_finite_vertices(np.asarray(mesh.vertices), name)  # before processing drops them
        if vertex_normals == "average" or (vertex_normals == "auto" and not has_file_normals(mesh)):
            mesh.process()
            consistent_winding(mesh)
    outer = np.eye(4) if transform is None else np.asarray(transform, dtype=np.float64)
    textures = TextureCache() if textures is None else textures
    return [Mesh.from_trimesh(m, transform=outer @ t, vertex_normals=vertex_normals, name=name, mtl=mtl,
                              textures=textures, metallic_roughness=metallic_roughness) for m, t in parts]


#: The channels of each per-vertex material term of a [`MeshBatch`][].
MATERIAL_CHANNELS = {"ka": 3, "kd": 3, "ks": 3, "shininess": 1, "ke": 3, "alpha": 1, "alpha_cutoff": 1}


def _check_field(value: Any, name: str, sizes: tuple[int | None, ...], shape: str, floating: bool,
                 device: torch.device) -> None:
    """An [`InputError`][torchphong._checks.InputError] unless ``value`` is a tensor of ``sizes``
    (None: any size; an
    error writes them as ``shape``), floating or integer, on ``device``."""
    kind = "a floating" if floating else "an integer"
    if not isinstance(value, Tensor) or value.ndim != len(sizes) or any(
            want is not None and got != want for got, want in zip(value.shape, sizes)):
        raise InputError(f"MeshBatch.{name} must be {kind} tensor of shape {shape}, got {shape_text(value)}")
    if value.is_floating_point() != floating or value.dtype == torch.bool or value.is_complex():
        raise InputError(f"MeshBatch.{name} must be {kind} tensor {shape}, got {value.dtype}")
    if value.device != device:
        raise InputError(f"MeshBatch.{name} is on {value.device}, the vertices on {device}")


def _members_of(image: int, images: Tensor, batch_size: int) -> Tensor:
    """The indices of the items (vertices or faces) of ``images`` ``(N,)`` drawn into
    ``image``, in order: ``(n,)`` (all of them, without asking the device, for one image)."""
    if batch_size == 1:
        return torch.arange(len(images), device=images.device)
    return torch.nonzero(images == image).squeeze(1)


def check_mesh_batch(batch: MeshBatch) -> None:
    """An [`InputError`][torchphong._checks.InputError] naming the field of ``batch`` whose shape,
    dtype or device does
    not fit its vertex and face counts (``V``, ``F``); the data itself is not read."""
    vertices, faces = batch.vertices, batch.faces
    if not isinstance(vertices, Tensor):
        raise InputError(f"MeshBatch.vertices must be a floating tensor of shape (V, 3), got {shape_text(vertices)}")
    device = vertices.device
    _check_field(vertices, "vertices", (None, 3), "(V, 3)", True, device)
    _check_field(faces, "faces", (None, 3), "(F, 3)", False, device)
    v, f = len(vertices), len(faces)
    _check_field(batch.vertex_batch, "vertex_batch", (v,), f"(V,) = ({v},)", False, device)
    _check_field(batch.face_batch, "face_batch", (f,), f"(F,) = ({f},)", False, device)
    if not isinstance(batch.batch_size, int) or isinstance(batch.batch_size, bool) or batch.batch_size < 0:
        raise InputError(f"MeshBatch.batch_size must be a non-negative integer, got {batch.batch_size!r}")
    if not isinstance(batch.materials, dict):
        raise InputError(f"MeshBatch.materials must be a dict of per-vertex terms, got {type(batch.materials).__name__}")
    for name, value in batch.materials.items():
        if name not in MATERIAL_CHANNELS:
            raise InputError(f"MeshBatch.materials: unknown term {name!r} (known: {', '.join(MATERIAL_CHANNELS)})")
        c = MATERIAL_CHANNELS[name]
        _check_field(value, f"materials[{name!r}]", (v, c), f"(V, {c}) = ({v}, {c})", True, device)
    if batch.uv is not None:
        _check_field(batch.uv, "uv", (v, 2), f"(V, 2) = ({v}, 2)", True, device)
    for name, (maps, index) in batch.textures.items():
        _check_field(index, f"textures[{name!r}] face index", (f,), f"(F,) = ({f},)", False, device)
        for map_ in maps:
            _check_field(map_, f"textures[{name!r}] image", (3, None, None), "(3, H, W)",
                         map_.is_floating_point() if isinstance(map_, Tensor) else True, device)
    if batch.textures and batch.uv is None:
        raise InputError("MeshBatch.textures need uv (V, 2) texture coordinates")
    if batch.welded is not None:
        _check_field(batch.welded, "welded", (v,), f"(V,) = ({v},)", False, device)
    for name in ("rest_normals", "rest_vertices"):
        if getattr(batch, name) is not None:
            _check_field(getattr(batch, name), name, (v, 3), f"(V, 3) = ({v}, 3)", True, device)


@dataclass(frozen=True)
class MeshBatch:
    """The meshes of ``B`` images, packed into one vertex list and one face list.

    Its vertex normals are not stored: they follow the vertices
    ([`vertex_normals`][torchphong.mesh.MeshBatch.vertex_normals]),
    so a batch made with new vertices ([`replace`][torchphong.mesh.MeshBatch.replace], or
    ``dataclasses.replace``) is
    shaded by its own geometry. The batch is checked when made: every field's shape
    against the vertex and face counts.

    Attributes:
        vertices: ``(V, 3)`` world-space positions.
        faces: ``(F, 3)`` int64 indices into the packed vertices, counter-clockwise = front.
        vertex_batch: ``(V,)`` int64, the image of each vertex.
        face_batch: ``(F,)`` int64, the image of each face.
        materials: per-vertex ``ka``, ``kd``, ``ks``, the emission ``ke`` ``(V, 3)`` and
            ``shininess`` ``(V, 1)``, and for alpha-tested meshes ``alpha`` and
            ``alpha_cutoff`` ``(V, 1)`` (`torchphong.alpha`); a term no mesh has is
            absent from the dict.
        batch_size: ``B``.
        uv: ``(V, 2)`` texture coordinates (0 for meshes without), or None when no mesh
            has a texture.
        textures: ``{term: (T textures (3, H_t, W_t), (F,) index of each face's, -1 none)}``
            for the terms (``ka``, ``kd``, ``ks``, ``ke``) some mesh has a texture of; each
            multiplies the term's per-vertex factor; and ``normal``, the normal maps of
            Phong shading (`torchphong.normal_maps`).
        welded: ``(V,)`` int64, each vertex's representative: the first vertex of its mesh
            at the same rest position. Split copies of a vertex (along a UV seam or a hard
            edge) share one. Averaged normals and antialiased edges use this topology, so
            seams stay interior however the vertices move. None (the default) welds the
            vertices as given.
        rest_normals: ``(V, 3)`` the normals at the rest pose ``rest_vertices`` (the files'
            normals, or averaged ones), or None.
        rest_vertices: ``(V, 3)``, the vertices ``rest_normals`` belong to (None: ``vertices``).
        carry_normals: whether new vertices carry ``rest_normals`` with them (some mesh has
            normals of its own, a file's) rather than average their own faces' normals.

    Examples:
        >>> import trimesh
        >>> sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=1))
        >>> batch = MeshBatch.pack([[(sphere, {"kd": 0.8})]])      # one image, one mesh
        >>> views = batch.replace(vertices=batch.vertices * 1.5).extend(4)  # 4 views; normals follow
        >>> views.batch_size, tuple(views.vertices.shape), tuple(views.vertex_normals.shape)
        (4, (168, 3), (168, 3))
    """

    vertices: Tensor
    faces: Tensor
    vertex_batch: Tensor
    face_batch: Tensor
    materials: dict[str, Tensor]
    batch_size: int
    uv: Tensor | None = None
    textures: dict[str, tuple[tuple[Tensor, ...], Tensor]] = field(default_factory=dict)
    welded: Tensor | None = None
    rest_normals: Tensor | None = None
    rest_vertices: Tensor | None = None
    carry_normals: bool = False

    def __post_init__(self) -> None:
        check_mesh_batch(self)
        if self.welded is None:
            object.__setattr__(self, "welded", weld_within(self.vertices.detach(), self.vertex_batch))
        if self.rest_normals is not None and self.rest_vertices is None:
            object.__setattr__(self, "rest_vertices", self.vertices)

    @property
    def vertex_normals(self) -> Tensor:
        """``(V, 3)`` unit vertex normals of the current vertices, by the batch's rule:

        - at the rest pose, ``rest_normals`` (a file's normals, exactly);
        - elsewhere, the lecture's average of the faces' normals over the welded vertices
          ([`average_vertex_normals`][]), or with ``carry_normals`` the rest normals
          carried with the faces around each vertex ([`carried_normals`][]): a rigid
          motion turns them with it, and a file's hard edges stay hard.

        Differentiable with respect to ``vertices``. Worked out once per batch (not cached
        while traced: a cache is state that ``torch.compile`` cannot carry across calls).
        """
        normals = self.__dict__.get("_vertex_normals")
        if normals is None:
            normals = self._current_normals()
            if not tracing():
                self.__dict__["_vertex_normals"] = normals  # a frozen dataclass: set beside its fields
        return normals

    def _current_normals(self) -> Tensor:
        if self.rest_normals is not None and self.vertices is self.rest_vertices:
            return self.rest_normals
        if self.rest_normals is None or not self.carry_normals:
            return average_vertex_normals(self.vertices, self.faces, self.welded)
        return carried_normals(self.rest_normals, self.rest_vertices, self.vertices, self.faces)

    def replace(self, **changes: Any) -> MeshBatch:
        """This batch with some fields replaced (``vertices=`` say), checked; its normals
        follow new vertices ([`vertex_normals`][torchphong.mesh.MeshBatch.vertex_normals])."""
        return dataclasses.replace(self, **changes)

    def extend(self, count: int) -> MeshBatch:
        """Each image's meshes ``count`` times, as PyTorch3D's ``Meshes.extend``: image ``b``
        becomes images ``b * count`` to ``b * count + count - 1``, for ``count`` views of
        one batch. Differentiable: the gradients of the copies add up in this batch's tensors."""
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise InputError(f"MeshBatch.extend: count must be a positive integer, got {count!r}")
        if count == 1:
            return self
        copied, copied_faces, faces, vertex_image, face_image, welded = self._copies(count)
        pick = lambda t: None if t is None else t[copied]  # noqa: E731
        at_rest = self.rest_vertices is self.vertices  # then so are the copies (None: their vertices)
        materials = self._materials_through(lambda value: value[copied])  # copies of one value are one value
        return MeshBatch(self.vertices[copied], faces, vertex_image, face_image, materials, self.batch_size * count,
                         pick(self.uv), {name: (maps, index[copied_faces]) for name, (maps, index) in self.textures.items()},
                         welded, pick(self.rest_normals), None if at_rest else pick(self.rest_vertices),
                         self.carry_normals)

    def _copies(self, count: int) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """`extend`'s topology: the vertex and face each copied vertex and face is a copy of
        ``(count * V,)``, ``(count * F,)``, and the copies' ``faces``, ``vertex_batch``,
        ``face_batch`` and ``welded``. Worked out once for these tensors and reused while they
        are unchanged (`torchphong._host_facts.keep_for`): each frame of a loop that extends
        the same batch gets the same faces, whose edge neighbours are then known, and asks
        the device nothing."""
        sources = (self.faces, self.vertex_batch, self.face_batch, self.welded)
        found, copies = kept_for(sources, f"copies {count}")
        if found:
            return copies
        vertex_order, face_order, faces, welded, vertex_image, face_image = [], [], [], [], [], []
        new_index = torch.zeros_like(self.vertex_batch)  # an old vertex's index in the copy being made
        total = 0
        for b in range(self.batch_size):
            own_vertices, own_faces = (_members_of(b, images, self.batch_size) for images in (self.vertex_batch,
                                                                                           self.face_batch))
            for k in range(count):
                image = b * count + k
                new_index = new_index.index_copy(0, own_vertices, torch.arange(
                    total, total + len(own_vertices), device=new_index.device))
                vertex_order.append(own_vertices)
                face_order.append(own_faces)
                faces.append(new_index[self.faces[own_faces]])
                welded.append(new_index[self.welded[own_vertices]])
                vertex_image.append(torch.full_like(own_vertices, image))
                face_image.append(torch.full_like(own_faces, image))
                total += len(own_vertices)
        copies = tuple(torch.cat(t) for t in (vertex_order, face_order, faces, vertex_image, face_image, welded))
        return keep_for(sources, f"copies {count}", copies, outputs=copies[2:])

    @staticmethod
    def pack(images: Sequence[Sequence[tuple[Mesh, dict[str, Sequence[float] | float]]]]) -> MeshBatch:
        """Pack ``[[(mesh, material), ...] per image]``; a material maps ``ka``/``kd``/``ks``
        and the emission ``ke`` to RGB and ``shininess`` to a number; a term it leaves out is the mesh's own (its
        file's, `Mesh.material`), else 0. A mesh's vertex colours replace its ``kd``.
        The meshes' normals are the batch's rest normals, carried when some mesh has
        normals of its own (a file's); each mesh's vertices are welded within it
        ([`welded`][torchphong.mesh.Mesh.welded])."""
        vertices, faces, normals, vertex_batch, face_batch, uv, welded = [], [], [], [], [], [], []
        per_vertex: dict[str, list[Tensor]] = {name: [] for name in MATERIAL_CHANNELS}
        textures: dict[str, dict[int, tuple[int, Tensor]]] = {}
        face_texture: dict[str, list[tuple[int, int, int]]] = {}  # (texture, first face, count) per mesh
        present = set()
        offset = face_offset = 0
        carried = False  # whether some mesh has normals of its own, which the batch then carries
        for b, meshes in enumerate(images):
            for mesh, material in meshes:
                count = len(mesh.vertices)
                vertices.append(mesh.vertices)
                faces.append(mesh.faces + offset)
                normals.append(mesh.vertex_normals)
                carried = carried or mesh.normals_given
                welded.append(mesh.welded + offset)
                uv.append(mesh.uv if mesh.uv is not None else mesh.vertices.new_zeros(count, 2))
                for name, texture in mesh.textures.items():
                    maps = textures.setdefault(name, {})  # by identity: one image is sampled as one
                    index = maps.setdefault(id(texture), (len(maps), texture))[0]
                    face_texture.setdefault(name, []).append((index, face_offset, len(mesh.faces)))
                face_offset += len(mesh.faces)
                vertex_batch.append(torch.full((count,), b, dtype=torch.int64))
                face_batch.append(torch.full((len(mesh.faces),), b, dtype=torch.int64))
                for name in per_vertex:
                    default = 1.0 if name == "alpha" else 0.0  # no alpha test (a cutoff of 0): opaque
                    value = torch.as_tensor(material.get(name, mesh.material.get(name, default)), dtype=torch.float64)
                    if name == "kd" and mesh.vertex_colors is not None:
                        column = mesh.vertex_colors
                    else:
                        column = value.reshape(-1).expand(count, MATERIAL_CHANNELS[name])
                    if name != "shininess" and bool((column != 0).any()):
                        present.add(name)
                    per_vertex[name].append(column)
                offset += count
        if not vertices:
            empty = torch.zeros(0, 3, dtype=torch.float64)
            return MeshBatch(empty, torch.zeros(0, 3, dtype=torch.int64), torch.zeros(0, dtype=torch.int64),
                             torch.zeros(0, dtype=torch.int64), {}, len(images))
        if "ks" in present:
            present.add("shininess")
        if "alpha_cutoff" in present:  # an alpha test (torchphong.alpha), with every vertex's alpha
            present.add("alpha")
        else:
            present.discard("alpha")
        materials = {name: torch.cat(columns) for name, columns in per_vertex.items() if name in present}
        for values in materials.values():  # known now, so that a frame need not ask the device
            remember(values, UNIFORM, bool(one_value(values)))
        packed_textures = {}
        for name, maps in textures.items():
            if name not in present and name != NORMAL_MAP:
                continue  # a texture times a factor of 0 everywhere: nothing to sample
            index = torch.full((face_offset,), -1, dtype=torch.int64)
            for t, first, count in face_texture[name]:
                index[first:first + count] = t
            packed_textures[name] = (tuple(texture for _, texture in maps.values()), index)
        return MeshBatch(torch.cat(vertices), torch.cat(faces), torch.cat(vertex_batch), torch.cat(face_batch),
                         materials, len(images), torch.cat(uv) if packed_textures else None, packed_textures,
                         torch.cat(welded), torch.cat(normals), carry_normals=carried)

    @property
    def material_terms(self) -> tuple[str, ...]:
        """The terms some mesh has (``ka``, ``kd``, ``ks``, ``ke``): those shading computes."""
        return tuple(name for name in MATERIAL_TERMS if name in self.materials)

    def _slots(self, batch: Tensor) -> tuple[Tensor, int]:
        """Each element's position within its image, and the largest count per image (traced,
        the number of elements: a size that does not depend on the data)."""
        counts = torch.zeros(self.batch_size, dtype=torch.int64, device=batch.device).index_add_(
            0, batch, torch.ones_like(batch))
        slot = torch.arange(len(batch), device=batch.device) - (torch.cumsum(counts, 0) - counts)[batch]
        if tracing():
            return slot, len(batch)
        return slot, int(counts.max()) if len(batch) else 0

    def padded(self, values: Tensor, batch: Tensor) -> Tensor:
        """Per-element values ``(N, C)`` with image ``batch`` ``(N,)`` as ``(B, C, N_max)``, zero-padded
        (a view for a single image)."""
        if self.batch_size == 1:
            return values.t().unsqueeze(0)
        slot, size = self._slots(batch)
        out = values.new_zeros(self.batch_size, values.shape[1], size)
        out[batch, :, slot] = values
        return out

    def packed(self, padded: Tensor, batch: Tensor) -> Tensor:
        """The inverse of [`padded`][torchphong.mesh.MeshBatch.padded]: ``(B, C, N_max)`` back to ``(N, C)``."""
        if self.batch_size == 1:
            return padded[0].t()
        slot, _ = self._slots(batch)
        return padded[batch, :, slot]

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None, *,
           non_blocking: bool = False) -> MeshBatch:
        """Move to ``device``; cast the floating fields to ``dtype``."""
        return self._map(lambda t: t.to(device=device, dtype=dtype if t.is_floating_point() else None,
                                        non_blocking=non_blocking))

    def pin_memory(self) -> MeshBatch:
        """The batch in pinned (page-locked) memory, for ``DataLoader(pin_memory=True)`` and
        fast copies to a GPU; itself where pinning is not available (no GPU)."""
        return self._map(pinned)

    def _materials_through(self, change: Callable[[Tensor], Tensor]) -> dict[str, Tensor]:
        """Every material through ``change``, which keeps a material of one value one value:
        what the host knows of that (`torchphong._host_facts`) goes with it."""
        materials = {name: change(value) for name, value in self.materials.items()}
        for name, value in materials.items():
            carry(self.materials[name], value, UNIFORM)
        return materials

    def _map(self, move: Callable[[Tensor], Tensor]) -> MeshBatch:
        """Every tensor of the batch through ``move`` (rest vertices that are the vertices stay so)."""
        optional = lambda t: None if t is None else move(t)  # noqa: E731
        at_rest = self.rest_vertices is self.vertices
        materials = self._materials_through(move)  # moved or cast, one value stays one value
        return MeshBatch(move(self.vertices), move(self.faces), move(self.vertex_batch), move(self.face_batch),
                         materials, self.batch_size, optional(self.uv),
                         {k: (tuple(move(m) for m in maps), move(index)) for k, (maps, index) in self.textures.items()},
                         move(self.welded), optional(self.rest_normals),
                         None if at_rest else optional(self.rest_vertices), self.carry_normals)
