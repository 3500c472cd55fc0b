"""Alpha-tested (cut-out) surfaces: glTF's ``alphaMode: "MASK"``.

A fragment of such a surface is there where its alpha, the base colour factor's alpha
times its base colour texture's alpha at the fragment's UVs, is at least the material's
``alphaCutoff`` (glTF's rule; 0.5 by default), and not there elsewhere: it takes no part
in the depth test, so what lies behind it shows, in every shading mode and in the
G-buffer's ``mask``. Coverage stays a hard edge along the cut (antialiasing smooths the
triangles' own edges only).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from torch import Tensor

from .textures import sample_textures

if TYPE_CHECKING:
    from .mesh import MeshBatch

#: The mesh batch's texture key of alpha textures, and its per-vertex values.
ALPHA, CUTOFF = "alpha", "alpha_cutoff"


@dataclass(frozen=True)
class AlphaTest:
    """The alpha test of a mesh batch's faces (a `Discard`).

    Attributes:
        tested: ``(F,)`` boolean, the faces of alpha-tested materials.
        cutoff: ``(F,)`` each face's cutoff (0 for the others: any alpha passes).
        alpha: ``(V,)`` each vertex's alpha factor.
        faces: ``(F, 3)``; uv: ``(V, 2)`` or None; textures: ``(maps, face index)`` of the
            alpha textures (their first channel is alpha), or None.
    """

    tested: Tensor
    cutoff: Tensor
    alpha: Tensor
    faces: Tensor
    uv: Tensor | None
    textures: tuple | None

    def __call__(self, face: Tensor, bary: Tensor) -> Tensor:
        """Which fragments of faces ``face`` ``(N,)`` at barycentrics ``bary`` ``(3, N)`` fail."""
        bary = bary.to(self.alpha.dtype)
        corners = self.faces.index_select(0, face)  # (N, 3)
        alpha = sum(bary[i] * self.alpha.index_select(0, corners[:, i]) for i in range(3))
        if self.textures is not None:
            uv = sum(bary[i][:, None] * self.uv.index_select(0, corners[:, i]) for i in range(3))
            alpha = alpha * sample_textures(self.textures[0], self.textures[1], face, uv)[0]
        return alpha < self.cutoff.index_select(0, face)


def alpha_test(meshes: MeshBatch) -> AlphaTest | None:
    """The alpha test of ``meshes``, or None when none of them is alpha-tested."""
    if CUTOFF not in meshes.materials:
        return None
    cutoff = meshes.materials[CUTOFF][:, 0].index_select(0, meshes.faces[:, 0]).detach()  # one per mesh
    return AlphaTest(cutoff > 0, cutoff, meshes.materials[ALPHA][:, 0].detach(), meshes.faces,
                     None if meshes.uv is None else meshes.uv.detach(), meshes.textures.get(ALPHA))
