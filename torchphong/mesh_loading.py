"""``tp.load_mesh``: a mesh file, or a trimesh mesh or scene, as a one-image
[`MeshBatch`][], its materials resolved as a scene file resolves them."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ._checks import InputError, check_choice
from ._json_values import matrix4
from .gltf_material import METALLIC_ROUGHNESS
from .mesh import NORMAL_SOURCES, MeshBatch, load_mesh_file, meshes_of_trimesh
from .scene import resolve_material

if TYPE_CHECKING:
    import trimesh


def load_mesh(source: str | os.PathLike | trimesh.Trimesh | trimesh.Scene, *,
              material: Mapping[str, Sequence[float] | float] | None = None,
              transform: np.ndarray | Sequence[Sequence[float]] | None = None, vertex_normals: str = "auto",
              metallic_roughness: str = "approximate", dtype: torch.dtype = torch.float32,
              device: torch.device | str | None = None) -> MeshBatch:
    """Every mesh of a file (OBJ with its MTL, glTF/GLB, PLY, STL, ... as trimesh reads them),
    or of a trimesh mesh or scene, as one image's [`MeshBatch`][].

    The material of each mesh is the scene file's: the keys of ``material`` (``ka``, ``kd``,
    ``ks`` as RGB or one number, ``shininess``) over the file's own (an MTL's ``Kd``, a
    glTF's base colour, their textures) over the defaults; a file's colour textures are
    sampled at its UVs and its vertex colours are ``kd``. Vertex normals as a scene file's
    ``vertex_normals`` (``"auto"``: the file's where it has them); they follow the vertices
    when the batch gets new ones ([`vertex_normals`][torchphong.mesh.MeshBatch.vertex_normals]).

    Args:
        source: a path, or a ``trimesh.Trimesh`` / ``trimesh.Scene`` (not changed).
        material: overrides of the file's material.
        transform: a 4 x 4 matrix (column vectors) applied after the file's own transforms.
        vertex_normals: ``"auto"``, ``"average"`` or ``"file"``.
        metallic_roughness: ``"approximate"`` (a glTF's metallic-roughness as ``kd``, ``ks``
            and shininess, `torchphong.gltf_material`) or ``"ignore"`` (its base
            colour as ``kd`` alone), as a scene file's mesh key.
        dtype: of the batch's floating fields (float32 by default, as torch's).
        device: where the batch is (default cpu).

    Returns:
        A [`MeshBatch`][] with ``batch_size`` 1; ``.extend(n)`` for ``n`` views.

    Examples:
        >>> import trimesh
        >>> meshes = load_mesh(trimesh.creation.icosphere(subdivisions=2), material={"kd": [0.8, 0.2, 0.2]})
        >>> meshes.vertices.shape, meshes.vertices.dtype, meshes.materials["kd"][0].tolist()
        (torch.Size([162, 3]), torch.float32, [0.800000011920929, 0.20000000298023224, 0.20000000298023224])
    """
    import trimesh

    check_choice("vertex_normals", vertex_normals, NORMAL_SOURCES)
    check_choice("metallic_roughness", metallic_roughness, METALLIC_ROUGHNESS)
    overrides = {} if material is None else dict(material) if isinstance(material, Mapping) else material
    resolve_material(overrides, "material")  # checked before any file is read
    matrix = None if transform is None else matrix4(_rows(transform), "transform")
    if isinstance(source, (trimesh.Trimesh, trimesh.Scene)):
        meshes = meshes_of_trimesh(source.copy(), transform=matrix, vertex_normals=vertex_normals,
                                   metallic_roughness=metallic_roughness)
        where = "the trimesh object"
    elif isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not path.is_file():
            raise InputError(f"mesh file {path} does not exist")
        meshes = load_mesh_file(path, transform=matrix, vertex_normals=vertex_normals, name="mesh",
                                metallic_roughness=metallic_roughness)
        where = str(path)
    else:
        raise InputError(f"load_mesh: expected a path or a trimesh mesh or scene, got {type(source).__name__}")
    resolved = [(mesh, resolve_material(overrides, "material", mesh.material, where)) for mesh in meshes]
    return MeshBatch.pack([resolved]).to(device=device, dtype=dtype)


def _rows(value: Any) -> Any:
    """A matrix given as a tensor or an array, as a scene file writes it (a list of rows)."""
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().tolist()
    return value.tolist() if isinstance(value, np.ndarray) else value
