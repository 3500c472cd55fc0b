"""Meshes: the trimesh boundary, vertex normals as the lecture defines them, and packing.

A :class:`Mesh` is one triangle mesh in world space (its transform applied). A
:class:`MeshBatch` packs the meshes of ``B`` images into one vertex list and one face list
(indices global), with the image of each face and per-vertex material values, so that
images with different meshes and vertex counts rasterize in one call.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from ._checks import InputError
from ._numerics import unit_field
from ._tracing import tracing
from .raster import face_corners
from .limits import check_limit
from .mesh_files import absolute_obj_indices, check_gltf_references, decoded_geometry, obj_materials, resolver
from .textures import TextureCache, file_material, sized_by_torchphong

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
    return unit_field(cross.T[None])[0].T


def average_vertex_normals(vertices: Tensor, faces: Tensor) -> Tensor:
    """The lecture's vertex normals ``(V, 3)``: the normalised average of the unit normals of
    the faces that share each vertex (0 for a vertex no face uses).

    Vertices at the same position count as one (welded): a file that duplicates vertices,
    or splits them along a texture seam, gets no crease there. Degenerate faces add nothing
    (their normal is 0). Differentiable with respect to ``vertices``.
    """
    normals = face_normals(vertices, faces)
    _, welded = torch.unique(vertices.detach(), dim=0, return_inverse=True)
    corners = welded[faces.reshape(-1)]
    summed = vertices.new_zeros(len(vertices), 3).index_add_(0, corners, normals.repeat_interleave(3, dim=0))
    return unit_field(summed[welded].T[None])[0].T


@dataclass(frozen=True)
class Mesh:
    """One world-space triangle mesh.

    Attributes:
        vertices: ``(V, 3)`` float64.
        faces: ``(F, 3)`` int64, counter-clockwise = front facing.
        vertex_normals: ``(V, 3)`` unit normals (the file's, or averaged); None (the
            default, for a mesh made from tensors) computes :func:`average_vertex_normals`.
        vertex_colors: ``(V, 3)`` in [0, 1], or None when the mesh has none.
        uv: ``(V, 2)`` texture coordinates, or None.
        material: the material terms the file gives (``kd: [r, g, b]``, ``shininess: n``),
            defaults for the scene's (see :mod:`torchphong.textures`).
        textures: ``kd``/``ks`` textures ``(3, H, W)``, sampled at ``uv``: integer sRGB
            texels or floating linear ones (see :func:`~torchphong.textures.linear_texels`).
    """

    vertices: Tensor
    faces: Tensor
    vertex_normals: Tensor | None = None
    vertex_colors: Tensor | None = None
    uv: Tensor | None = None
    material: dict[str, Any] = field(default_factory=dict)
    textures: dict[str, Tensor] = field(default_factory=dict)

    def __post_init__(self) -> None:
        vertices, faces = self.vertices, self.faces
        if not isinstance(vertices, Tensor) or not vertices.is_floating_point() or vertices.ndim != 2 \
                or vertices.shape[1] != 3:
            raise InputError(f"Mesh.vertices must be a floating tensor of shape (V, 3), got "
                             f"{getattr(vertices, 'shape', type(vertices).__name__)}")
        if not isinstance(faces, Tensor) or faces.is_floating_point() or faces.ndim != 2 or faces.shape[1] != 3:
            raise InputError(f"Mesh.faces must be an integer tensor of shape (F, 3), got "
                             f"{getattr(faces, 'shape', type(faces).__name__)}")
        if len(faces) and not tracing() and (int(faces.min()) < 0 or int(faces.max()) >= len(vertices)):
            raise InputError(f"Mesh.faces: indices must be in [0, {len(vertices)}) for {len(vertices)} vertices")
        if self.vertex_normals is None:
            object.__setattr__(self, "vertex_normals", average_vertex_normals(vertices, faces.long()))

    @staticmethod
    def from_trimesh(mesh: trimesh.Trimesh, *, transform: np.ndarray | None = None,
                     vertex_normals: str = "auto", name: str = "mesh",
                     mtl: dict[str, dict[str, Any]] | None = None, textures: TextureCache | None = None) -> Mesh:
        """A :class:`Mesh` from a trimesh, its 4 x 4 ``transform`` (column vectors) applied.

        ``vertex_normals``: ``"auto"`` uses the normals the file carried where it has them
        (transformed by the inverse transpose), else :func:`average_vertex_normals`;
        ``"average"`` always averages; ``"file"`` requires the file's. A mirroring
        transform reverses the winding, so front faces stay front faces. The visual's
        material, UVs and textures are kept (``mtl``: an OBJ's materials, see
        :func:`~torchphong.mesh_files.obj_materials`; ``textures``: decoded textures to
        share with other meshes).
        """
        if vertex_normals not in NORMAL_SOURCES:
            raise InputError(f"{name}.vertex_normals must be one of {NORMAL_SOURCES}, got {vertex_normals!r}")
        transform = np.eye(4) if transform is None else np.asarray(transform, dtype=np.float64)
        vertices = np.asarray(mesh.vertices, dtype=np.float64) @ transform[:3, :3].T + transform[:3, 3]
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        linear = transform[:3, :3]
        if np.linalg.det(linear) < 0:
            faces = faces[:, ::-1].copy()
        vertices_t, faces_t = torch.from_numpy(vertices), torch.from_numpy(faces)
        if vertex_normals == "file" and not has_file_normals(mesh):
            raise InputError(f"{name}: vertex_normals is 'file' but the mesh file has no vertex normals")
        if vertex_normals != "average" and has_file_normals(mesh):
            normals = np.asarray(mesh.vertex_normals, dtype=np.float64) @ np.linalg.inv(linear)
            normals_t = unit_field(torch.from_numpy(normals).T[None])[0].T
        else:
            normals_t = average_vertex_normals(vertices_t, faces_t)
        colors = uv = None
        if getattr(mesh.visual, "kind", None) == "vertex":
            colors = torch.from_numpy(np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64) / 255.0)
        values, maps = file_material(mesh.visual, mtl or {}, name, textures or TextureCache())
        if getattr(mesh.visual, "uv", None) is not None and len(mesh.visual.uv) == len(vertices):
            uv = torch.from_numpy(np.asarray(mesh.visual.uv, dtype=np.float64)[:, :2].copy())
        else:
            maps = {}  # a texture without coordinates cannot be sampled: its factor stays
        try:
            return Mesh(vertices_t, faces_t, normals_t, colors, uv, values, maps)
        except InputError as error:  # a file's bad face indices, say: name the mesh
            raise InputError(f"{name}: {error}") from None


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


def _load(path: Path, name: str) -> trimesh.Trimesh | trimesh.Scene:
    """trimesh's reading of ``path``, its vertices exactly as written (relative OBJ face
    indices made absolute first, see :func:`~torchphong.mesh_files.absolute_obj_indices`)."""
    import trimesh

    absolute = absolute_obj_indices(path.read_text(errors="replace")) if path.suffix.lower() == ".obj" else None
    with sized_by_torchphong(), decoded_geometry(path, name):
        if absolute is None:
            return trimesh.load(path, process=False, resolver=resolver(path))
        return trimesh.load(trimesh.util.wrap_as_stream(absolute.encode()), file_type="obj", process=False,
                            resolver=resolver(path))


def load_mesh_file(path: str | os.PathLike, *, transform: np.ndarray | None = None,
                   vertex_normals: str = "auto", name: str = "mesh",
                   textures: TextureCache | None = None) -> list[Mesh]:
    """Every mesh in a file trimesh can load (a scene's node transforms applied, then ``transform``).

    A mesh whose normals come from the file keeps its vertices exactly as written, so the
    split vertices of an authored hard edge stay split. A mesh whose normals are averaged
    gets trimesh's default processing (duplicated vertices merged, so a seam does not split
    a normal) and a consistent winding. Materials, UVs and textures come along (see
    :mod:`torchphong.textures`; ``textures`` shares decoded ones between files); a texture
    or material library the file names but that is missing is an error, and so is geometry
    that cannot be decoded (see :mod:`torchphong.mesh_files`).
    """
    import trimesh

    path = Path(path)
    mtl = obj_materials(path, name) if path.suffix.lower() == ".obj" else {}
    if path.suffix.lower() == ".gltf":
        check_gltf_references(path, name)
    try:
        loaded = _load(path, name)
    except InputError:
        raise
    except Exception as error:  # trimesh raises many kinds for unreadable files
        raise InputError(f"{name}.path: cannot load mesh file {path} ({type(error).__name__}: {error})") from None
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
        raise InputError(f"{name}.path: {path} holds no triangle mesh")
    check_limit("faces", sum(len(m.faces) for m, _ in parts), f"{name}.path: {path}: faces")
    for mesh in {id(m): m for m, _ in parts}.values():  # a mesh that several nodes show, once
        if vertex_normals == "average" or (vertex_normals == "auto" and not has_file_normals(mesh)):
            mesh.process()
            consistent_winding(mesh)
    outer = np.eye(4) if transform is None else np.asarray(transform, dtype=np.float64)
    textures = TextureCache() if textures is None else textures
    return [Mesh.from_trimesh(m, transform=outer @ t, vertex_normals=vertex_normals, name=name, mtl=mtl,
                              textures=textures) for m, t in parts]


@dataclass(frozen=True)
class MeshBatch:
    """The meshes of ``B`` images, packed.

    Attributes:
        vertices: ``(V, 3)``; vertex_normals: ``(V, 3)``.
        faces: ``(F, 3)`` int64 indices into the packed vertices.
        vertex_batch: ``(V,)`` and face_batch: ``(F,)`` int64, the image of each.
        materials: per-vertex ``ka``, ``kd``, ``ks`` ``(V, 3)`` and ``shininess`` ``(V, 1)``;
            a term no mesh has is absent from the dict.
        batch_size: ``B``.
        uv: ``(V, 2)`` texture coordinates (0 for meshes without), or None when no mesh
            has a texture.
        textures: ``{term: (T textures (3, H_t, W_t), (F,) index of each face's, -1 none)}``
            for the terms (``kd``, ``ks``) some mesh has a texture of; each multiplies the
            term's per-vertex factor.
    """

    vertices: Tensor
    faces: Tensor
    vertex_normals: Tensor
    vertex_batch: Tensor
    face_batch: Tensor
    materials: dict[str, Tensor]
    batch_size: int
    uv: Tensor | None = None
    textures: dict[str, tuple[tuple[Tensor, ...], Tensor]] = field(default_factory=dict)

    @staticmethod
    def pack(images: Sequence[Sequence[tuple[Mesh, dict[str, Sequence[float] | float]]]]) -> MeshBatch:
        """Pack ``[[(mesh, material), ...] per image]``; a material maps ``ka``/``kd``/``ks``
        to RGB and ``shininess`` to a number, and a mesh's vertex colours replace its ``kd``."""
        vertices, faces, normals, vertex_batch, face_batch, uv = [], [], [], [], [], []
        per_vertex: dict[str, list[Tensor]] = {name: [] for name in ("ka", "kd", "ks", "shininess")}
        textures: dict[str, dict[int, tuple[int, Tensor]]] = {}
        face_texture: dict[str, list[tuple[int, int, int]]] = {}  # (texture, first face, count) per mesh
        present = set()
        offset = face_offset = 0
        for b, meshes in enumerate(images):
            for mesh, material in meshes:
                count = len(mesh.vertices)
                vertices.append(mesh.vertices)
                faces.append(mesh.faces + offset)
                normals.append(mesh.vertex_normals)
                uv.append(mesh.uv if mesh.uv is not None else mesh.vertices.new_zeros(count, 2))
                for name, texture in mesh.textures.items():
                    maps = textures.setdefault(name, {})  # by identity: one image is sampled as one
                    index = maps.setdefault(id(texture), (len(maps), texture))[0]
                    face_texture.setdefault(name, []).append((index, face_offset, len(mesh.faces)))
                face_offset += len(mesh.faces)
                vertex_batch.append(torch.full((count,), b, dtype=torch.int64))
                face_batch.append(torch.full((len(mesh.faces),), b, dtype=torch.int64))
                for name in per_vertex:
                    value = torch.as_tensor(material.get(name, 0.0), dtype=torch.float64)
                    if name == "kd" and mesh.vertex_colors is not None:
                        column = mesh.vertex_colors
                    else:
                        column = value.reshape(-1).expand(count, 1 if name == "shininess" else 3)
                    if name != "shininess" and bool((column != 0).any()):
                        present.add(name)
                    per_vertex[name].append(column)
                offset += count
        if not vertices:
            empty = torch.zeros(0, 3, dtype=torch.float64)
            return MeshBatch(empty, torch.zeros(0, 3, dtype=torch.int64), empty, torch.zeros(0, dtype=torch.int64),
                             torch.zeros(0, dtype=torch.int64), {}, len(images))
        if "ks" in present:
            present.add("shininess")
        materials = {name: torch.cat(columns) for name, columns in per_vertex.items() if name in present}
        packed_textures = {}
        for name, maps in textures.items():
            if name not in present:
                continue  # a texture times a factor of 0 everywhere: nothing to sample
            index = torch.full((face_offset,), -1, dtype=torch.int64)
            for t, first, count in face_texture[name]:
                index[first:first + count] = t
            packed_textures[name] = (tuple(texture for _, texture in maps.values()), index)
        return MeshBatch(torch.cat(vertices), torch.cat(faces), torch.cat(normals), torch.cat(vertex_batch),
                         torch.cat(face_batch), materials, len(images), torch.cat(uv) if packed_textures else None,
                         packed_textures)

    @property
    def material_terms(self) -> tuple[str, ...]:
        """The reflectances some mesh has (``ka``, ``kd``, ``ks``): the terms shading computes."""
        return tuple(name for name in ("ka", "kd", "ks") if name in self.materials)

    def _slots(self, batch: Tensor) -> tuple[Tensor, int]:
        """Each element's position within its image, and the largest count per image."""
        counts = torch.bincount(batch, minlength=self.batch_size)
        slot = torch.arange(len(batch), device=batch.device) - (torch.cumsum(counts, 0) - counts)[batch]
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
        """The inverse of :meth:`padded`: ``(B, C, N_max)`` back to ``(N, C)``."""
        if self.batch_size == 1:
            return padded[0].t()
        slot, _ = self._slots(batch)
        return padded[batch, :, slot]

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> MeshBatch:
        """Move to ``device``; cast the floating fields to ``dtype``."""
        def move(t: Tensor) -> Tensor:
            return t.to(device=device, dtype=dtype if t.is_floating_point() else None)
        return MeshBatch(move(self.vertices), move(self.faces), move(self.vertex_normals), move(self.vertex_batch),
                         move(self.face_batch), {k: move(v) for k, v in self.materials.items()}, self.batch_size,
                         None if self.uv is None else move(self.uv),
                         {k: (tuple(move(m) for m in maps), move(index)) for k, (maps, index) in self.textures.items()})
