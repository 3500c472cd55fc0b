"""Rendering meshes: the rasterizer, then one of the three shading modes.

``Renderer(lights, shading=...)`` composes [`rasterize_meshes`][] with
[`FlatShading`][torchphong.shading.FlatShading], [`GouraudShading`][torchphong.shading.GouraudShading] or
[`PhongShading`][torchphong.shading.PhongShading]; each mode gets only the fields it reads.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch
from torch import Tensor, nn

from ._checks import check_choice
from ._host_facts import known, remember
from ._numerics import gradients_needed, unit_field
from ._tracing import tracing
from .alpha import alpha_test
from .antialias import antialias
from .camera import Camera
from .compiled import run_stage, sharing_cores
from .gbuffer import MATERIAL_FIELDS, GBuffer
from .lights import Lights
from .materials import MATERIAL_TERMS, UNIFORM, one_value
from .mesh import MeshBatch, face_normals
from .normal_maps import NORMAL_MAP, mapped_normals, vertex_tangents
from .raster import DEFAULT_CHUNK_PIXELS, Fragments, face_values, interpolate, rasterize
from .relight import shade_in_tiles
from .shading import FlatShading, GouraudShading, PhongShading, known_shininess
from .textures import texture_images

SHADING_MODES = ("flat", "gouraud", "phong")
#: Every field a rendered G-buffer can hold (what ``render --gbuffer`` writes).
GBUFFER_FIELDS = ("position", "normal", "ka", "kd", "ks", "shininess", "ke", "mask", "depth", "face_id", "bary",
                  "eye")


def rasterize_meshes(meshes: MeshBatch, camera: Camera, height: int, width: int, *, cull_backfaces: bool = False,
                     chunk_pixels: int = DEFAULT_CHUNK_PIXELS, count_coverage: bool = False) -> Fragments:
    """[`rasterize`][torchphong.raster.rasterize] of a mesh batch, image ``b`` seen by camera ``b``
    (or every image by a single camera), its alpha-tested surfaces cut out
    (`torchphong.alpha`)."""
    camera = camera.for_images(meshes.batch_size)
    clip, depth = camera.project(meshes.vertices.double(), meshes.vertex_batch)
    return rasterize(clip, depth, meshes.faces, meshes.face_batch, batch_size=meshes.batch_size, height=height,
                     width=width, near=camera.near, far=camera.far, cull_backfaces=cull_backfaces,
                     chunk_pixels=chunk_pixels, count_coverage=count_coverage, dtype=meshes.vertices.dtype,
                     discard=alpha_test(meshes))


def gbuffer_from_fragments(fragments: Fragments, meshes: MeshBatch, camera: Camera, fields: Iterable[str], *,
                           face_normal: bool = False, unit_normals: bool = True) -> GBuffer:
    """The requested G-buffer ``fields`` by interpolating the meshes' vertex attributes.

    ``normal`` is the interpolated vertex normal renormalised at every pixel (left as
    interpolated without ``unit_normals``, for a consumer that normalises it, as the
    reflection model does), perturbed by a mesh's normal map
    (`torchphong.normal_maps`), or with ``face_normal`` the face's geometric normal. A
    reflectance no mesh has is a map of zeros; an emission ``ke`` none has is left out (a
    G-buffer without ``ke`` emits no light). Differentiable with respect to the
    meshes' vertex attributes.
    """
    fields = set(fields)
    dtype = meshes.vertices.dtype
    normal_mapped = "normal" in fields and not face_normal and NORMAL_MAP in meshes.textures
    covered = fragments.mask.to(dtype)
    # Every per-vertex attribute asked for, interpolated in one pass (two, with gradients),
    # then split by channels; a material the same at every vertex (and not learned) is that
    # value on the covered pixels, without interpolating it (half the work of a typical
    # G-buffer).
    per_vertex = {}
    out: dict[str, Tensor] = {}
    if "position" in fields:
        per_vertex["position"] = meshes.vertices
    if "normal" in fields and not face_normal:
        per_vertex["normal"] = meshes.vertex_normals
    if normal_mapped:
        per_vertex["tangent"], per_vertex["bitangent"] = vertex_tangents(meshes.vertices, meshes.faces, meshes.uv)
    asked = [name for name in MATERIAL_FIELDS if name in fields]
    materials = {name: meshes.materials[name] for name in asked if name in meshes.materials}
    uniform = _uniform_materials(materials)
    for name in asked:
        if name not in materials:
            if name != "ke":  # a reflectance no mesh has is zeros; no emission is no ke
                out[name] = covered.new_zeros(covered.shape[0], 1 if name == "shininess" else 3, *covered.shape[2:])
        elif uniform[name]:
            out[name] = covered * materials[name][0].view(1, -1, 1, 1)
        else:
            per_vertex[name] = materials[name]
    # Those with gradients apart from the rest: a gradient is worked out for every channel
    # interpolated together (traced, a mesh's materials are interpolated too:
    # `_uniform_materials`).
    for learned in (True, False):
        group = {name: values for name, values in per_vertex.items() if gradients_needed([values]) == learned}
        if group:
            interpolated = interpolate(torch.cat(list(group.values()), dim=1), meshes.faces, fragments)
            out.update(zip(group, torch.split(interpolated, [v.shape[1] for v in group.values()], dim=1)))
    textured = [name for name in out if name in MATERIAL_TERMS]
    for name, image in texture_images(meshes.textures, textured, meshes.uv, meshes.faces, fragments).items():
        out[name] = out[name] * image  # the texture times the interpolated factor
    if normal_mapped:
        texels = texture_images(meshes.textures, [NORMAL_MAP], meshes.uv, meshes.faces, fragments)[NORMAL_MAP]
        has_map = face_values((meshes.textures[NORMAL_MAP][1] >= 0).to(dtype)[:, None], fragments) > 0.5
        out["normal"] = mapped_normals(out["normal"], out.pop("tangent"), out.pop("bitangent"), texels, has_map)
    if "normal" in fields:
        if face_normal:
            out["normal"] = face_values(face_normals(meshes.vertices, meshes.faces), fragments)
        elif unit_normals:
            out["normal"] = unit_field(out["normal"])
    if "mask" in fields:
        out["mask"] = covered
    if "depth" in fields:
        out["depth"] = fragments.depth.to(dtype)
    if "face_id" in fields:
        out["face_id"] = fragments.face_id
    if "bary" in fields:
        out["bary"] = fragments.bary.to(dtype)
    if "eye" in fields:
        out["eye"] = camera.eye.to(device=meshes.vertices.device, dtype=dtype)
    return GBuffer(**out)


def _uniform_materials(materials: dict[str, Tensor]) -> dict[str, bool]:
    """Which of the per-vertex ``materials`` ``(V, C)`` are one value at every vertex and not
    learned. What the host does not know yet of them (`torchphong._host_facts`) it reads at
    once (one host sync). Traced, none is (the graph does not depend on the values)."""
    uniform = {name: False for name, values in materials.items() if values.requires_grad or tracing()}
    for name, values in materials.items():
        if name not in uniform:
            found, value = known(values, UNIFORM)
            if found:
                uniform[name] = value
    unknown = [name for name in materials if name not in uniform]
    if unknown:
        for name, same in zip(unknown, torch.stack([one_value(materials[name]) for name in unknown]).tolist()):
            remember(materials[name], UNIFORM, same)
            uniform[name] = same
    return uniform


class Renderer(nn.Module):
    """Rasterize, then shade with one of the three modes.

    Args:
        lights: the scene's [`Lights`][torchphong.lights.Lights].
        shading: ``"flat"``, ``"gouraud"`` or ``"phong"``.
        convention: ``"lecture"`` or ``"opengl"``, as [`PhongShading`][torchphong.shading.PhongShading].
        two_sided: flip normals facing away from the eye.
        background: the linear RGB of background pixels.
        specular_power: ``"exact"``, ``"schlick"`` or ``"lyon16"``.
        cull_backfaces: skip triangles facing away from the camera.
        chunk_pixels: the rasterizer's memory bound (see [`torchphong.raster`][torchphong.raster]).
        antialias: antialias silhouette and occlusion edges (`torchphong.antialias`),
            which makes the image continuous in vertex positions and the camera and
            differentiable through them.

    Shape:
        - Input: a [`MeshBatch`][torchphong.mesh.MeshBatch] of ``B`` images, a ``B``-camera
          [`Camera`][torchphong.camera.Camera] (or one camera for every image), and the
          image size.
        - Output: ``(B, 3, H, W)`` linear RGB in the meshes' dtype.

    Examples:
        >>> import trimesh
        >>> import torchphong as tp
        >>> meshes = tp.load_mesh(trimesh.creation.icosphere(), material={"kd": 0.8}).extend(2)
        >>> cameras = tp.Camera.look_at(torch.tensor([[0.0, 0.0, 3.0], [3.0, 0.0, 0.0]]))
        >>> renderer = Renderer(tp.load_lights([{"type": "point", "position": [2, 2, 3], "color": 1}]),
        ...                     antialias=True)
        >>> renderer(meshes, cameras, 32, 32).shape
        torch.Size([2, 3, 32, 32])
    """

    def __init__(self, lights: Lights, *, shading: str = "phong", convention: str = "lecture",
                 two_sided: bool = False, background: Sequence[float] = (0.0, 0.0, 0.0),
                 cull_backfaces: bool = False, chunk_pixels: int = DEFAULT_CHUNK_PIXELS,
                 specular_power: str = "exact", antialias: bool = False) -> None:
        super().__init__()
        check_choice("shading", shading, SHADING_MODES)
        mode = {"flat": FlatShading, "gouraud": GouraudShading, "phong": PhongShading}[shading]
        self.shading = mode(lights, convention=convention, two_sided=two_sided, background=background,
                            specular_power=specular_power)
        self.mode = shading
        self.cull_backfaces = cull_backfaces
        self.chunk_pixels = chunk_pixels
        self.antialias = antialias

    def fragments(self, meshes: MeshBatch, camera: Camera, height: int, width: int) -> Fragments:
        """The hard rasterization of ``meshes`` seen by ``camera`` (one per image, or one for
        all) at ``height x width``: per pixel the nearest face, its barycentrics and depth
        ([`Fragments`][torchphong.raster.Fragments], each ``(B, C, H, W)``)."""
        return rasterize_meshes(meshes, camera, height, width, cull_backfaces=self.cull_backfaces,
                                chunk_pixels=self.chunk_pixels)

    def shade(self, fragments: Fragments, meshes: MeshBatch, camera: Camera) -> Tensor:
        """The image of rasterized ``fragments``; each mode reads only the fields it needs."""
        if self.mode == "phong":  # no maps (and no work) for material terms no mesh has
            stage = self.shading.specialized(material_terms=meshes.material_terms,
                                             shininess=known_shininess(meshes.materials))
            # The reflection model normalises the normals itself.
            gbuffer = gbuffer_from_fragments(fragments, meshes, camera, stage.requires, unit_normals=False)
            # Compiled when it pays (a loop over frames without gradients), as tp.relight is.
            return run_stage(stage, gbuffer, eager=lambda: shade_in_tiles(stage, gbuffer))
        return self.shading(fragments, meshes, camera.eye.to(meshes.vertices))

    def image(self, fragments: Fragments, meshes: MeshBatch, camera: Camera) -> Tensor:
        """[`shade`][torchphong.renderer.Renderer.shade], then its edges antialiased where the
        renderer says so."""
        image = self.shade(fragments, meshes, camera)
        if not self.antialias:
            return image
        clip, _ = camera.for_images(meshes.batch_size).project(meshes.vertices, meshes.vertex_batch)  # with gradients
        return antialias(image, fragments, clip, meshes.faces, meshes.welded)

    def forward(self, meshes: MeshBatch, camera: Camera, height: int, width: int) -> Tensor:
        """The ``(B, 3, H, W)`` image of ``meshes`` seen by ``camera`` (one per image, or one for all)."""
        camera = camera.for_images(meshes.batch_size)
        with sharing_cores():
            return self.image(self.fragments(meshes, camera, height, width), meshes, camera)

    def with_gbuffer(self, meshes: MeshBatch, camera: Camera, height: int, width: int,
                     fields: Iterable[str] = GBUFFER_FIELDS) -> tuple[Tensor, GBuffer]:
        """The image (as [`forward`][torchphong.renderer.Renderer.forward]) and the G-buffer
        ``fields`` of the same hard
        rasterization: ``normal`` is the mode's shading normal, the face's for flat shading
        and the renormalised interpolated vertex normal otherwise. Both differentiable with
        respect to the meshes' vertex attributes (the image through antialiased edges too)."""
        camera = camera.for_images(meshes.batch_size)
        fragments = self.fragments(meshes, camera, height, width)
        gbuffer = gbuffer_from_fragments(fragments, meshes, camera, fields, face_normal=self.mode == "flat")
        return self.image(fragments, meshes, camera), gbuffer
