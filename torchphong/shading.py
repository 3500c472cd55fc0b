"""The three polygon shading modes over the one reflection model: *where* it is evaluated.

- [`PhongShading`][]: at every pixel of a G-buffer (interpolated, renormalised normals).
  It is the shading stage (G-buffer in, image out) that ``relight``, the renderer and the
  ONNX export share, and it reads only the fields it [`requires`][torchphong.shading.PhongShading.requires].
- [`GouraudShading`][]: at every vertex, colours interpolated per pixel.
- [`FlatShading`][]: once per triangle, at its centroid with its geometric normal.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ._checks import InputError, check_choice
from ._numerics import gradients_needed, is_exporting
from ._tracing import tracing
from .gbuffer import MATERIAL_FIELDS, GBuffer
from .lights import Lights, check_is_lights
from .materials import MATERIAL_TERMS, PhongMaterial
from .mesh import MeshBatch, face_normals
from .raster import Fragments, face_corners, face_values, interpolate
from .reflection import CONVENTIONS, phong_illumination, uses_position, uses_view
from .specular_power import SPECULAR_POWERS, shared_shininess
from .textures import texture_images


def _hit(value: Tensor | None, mask: Tensor, safe_gradients: bool) -> Tensor | None:
    """``value`` on hit pixels and 0 elsewhere, so background garbage (even NaN) never reaches
    a normalisation or a power, and its gradient is exactly 0.

    Without gradients to keep the garbage is let through: every pixel is shaded on its own
    and the background is composited over it at the end, so it never shows.
    """
    if value is None or not safe_gradients:
        return value
    return torch.where(mask, value, torch.zeros((), dtype=value.dtype, device=value.device))


def background_buffer(background: Sequence[float] | Tensor) -> Tensor:
    """The background colour as a ``(3,)`` tensor, or a clear error."""
    background = torch.as_tensor(background, dtype=torch.get_default_dtype())
    if background.shape != (3,):
        raise InputError(f"background must be 3 numbers, got shape {tuple(background.shape)}")
    return background


def over_background(rgb: Tensor, mask: Tensor, background: Tensor | None) -> Tensor:
    """``rgb`` ``(B, 3, H, W)`` where ``mask`` (bool) is set, ``background`` ``(3,)`` (or black) elsewhere."""
    if is_exporting():
        return _over_background_exported(rgb, mask, background)
    if background is None:
        return torch.where(mask, rgb, torch.zeros((), dtype=rgb.dtype, device=rgb.device))
    return torch.where(mask, rgb, background.to(rgb.dtype).view(1, 3, 1, 1))


def _over_background_exported(rgb: Tensor, mask: Tensor, background: Tensor | None) -> Tensor:
    """`over_background` for exported graphs: ``rgb * hit + background * (1 - hit)``
    when every value of ``rgb`` is finite, the ``where`` otherwise (an ONNX ``If``).

    onnxruntime's ``Where`` is neither vectorised nor threaded (about 8x a ``Mul`` over the
    same planes). The products are exact for finite ``rgb`` (``x * 1 + 0 = x``,
    ``x * 0 + b = b``), but background garbage (NaN, infinite positions) shaded into NaN or
    infinity would stay NaN through them; one scalar check, the sum of ``rgb``, sends such
    frames to the ``where``. The branches read the outer graph's computed values, never its
    constants (``onnx.compose`` renames a branch's references to those too late), nor a
    ``Cast`` that onnxruntime would like to remove (it warns when it cannot).
    """
    # What background pixels get, (B, 1 or 3, H, W); hit pixels ignore it.
    fill = (torch.zeros_like(mask, dtype=rgb.dtype) if background is None
            else background.to(rgb.dtype).view(1, 3, 1, 1) * (1.0 - mask.to(rgb.dtype)))

    def arithmetic(rgb: Tensor, mask: Tensor, fill: Tensor) -> Tensor:
        masked = rgb * mask.to(rgb.dtype)
        return masked if background is None else masked + fill

    def selected(rgb: Tensor, mask: Tensor, fill: Tensor) -> Tensor:
        return torch.where(mask, rgb, fill)

    total = rgb.sum(dtype=torch.float32)
    finite = (total - total) == 0  # isfinite in two nodes (onnx has it as five): inf - inf and NaN are NaN
    return torch.cond(finite, arithmetic, selected, (rgb, mask, fill))


def check_lights_fit(lights: Lights, gbuffer: GBuffer) -> None:
    """Raise unless every light tensor is on the G-buffer's device with batch size 1 or ``B``."""
    check_is_lights(lights)
    if tracing():  # traced sizes are symbolic; the tracer checks them
        return
    device, batch = gbuffer.mask.device, gbuffer.mask.shape[0]
    for name, value in list(lights.named_buffers()) + list(lights.named_parameters()):
        if value.device != device:
            raise InputError(f"lights.{name} is on {value.device}, the G-buffer on {device}: move one with .to()")
        if value.shape[0] not in (1, batch):
            raise InputError(f"lights.{name} has batch size {value.shape[0]}, the G-buffer {batch}")


def required_fields(lights: Lights, *, convention: str = "lecture", two_sided: bool = False,
                    material_terms: Sequence[str] = MATERIAL_TERMS, shininess_known: bool = False) -> tuple[str, ...]:
    """The G-buffer fields shading under ``lights`` reads: exactly an exported model's inputs.

    ``normal`` and ``mask`` always; a material map for each term that some light has *and*
    some material has (``material_terms``): ``ka`` for ambient, ``kd`` diffuse, ``ks`` and
    ``shininess`` specular (not ``shininess`` when it is ``shininess_known`` as a number);
    ``ke`` when some material emits, whatever the lights; ``eye`` for highlights or
    two-sided shading; ``position`` for those, or for a positional light that does
    per-point work.
    """
    emitters = lights.emitters()
    has = lambda term: any(getattr(group, term) is not None for group in emitters)  # noqa: E731
    materials = []
    if "ka" in material_terms and (lights.ambient is not None or has("ambient")):
        materials.append("ka")
    if "kd" in material_terms and has("diffuse"):
        materials.append("kd")
    if "ks" in material_terms and has("specular"):
        materials += ["ks"] if shininess_known else ["ks", "shininess"]
    emission = ["ke"] if "ke" in material_terms else []
    view = uses_view(lights, specular="ks" in materials, two_sided=two_sided)
    positions = uses_position(lights, view=view, terms=materials, opengl=convention == "opengl")
    geometry = (["position"] if positions else []) + ["normal", "mask"] + (["eye"] if view else [])
    return (*geometry, *materials, *emission)


def shade_gbuffer(gbuffer: GBuffer, lights: Lights, *, required: Sequence[str], convention: str = "lecture",
                  two_sided: bool = False, background: Tensor | None = None, specular_power: str = "exact",
                  shininess: float | None = None) -> Tensor:
    """Phong shading of the ``required`` fields of ``gbuffer`` (see `required_fields`).

    ``shininess``, a number, stands for the G-buffer's shininess map (which is then not
    read); ``specular_power`` as [`phong_illumination`][torchphong.reflection.phong_illumination].

    Returns:
        ``(B, 3, H, W)``: the reflection model on hit pixels, ``background`` (``(3,)``,
        default black) elsewhere.
    """
    for name in ("position", "normal", "mask", "eye"):
        if name in required and getattr(gbuffer, name) is None:
            raise InputError(f"G-buffer has no {name!r}, which shading needs")
    check_lights_fit(lights, gbuffer)
    mask = gbuffer.mask > 0.5
    read = [getattr(gbuffer, name) for name in required if name != "mask"]
    safe = gradients_needed([*read, *lights.tensors()])
    material = PhongMaterial(
        **{name: _hit(getattr(gbuffer, name), mask, safe) for name in MATERIAL_FIELDS if name in required},
        **({"shininess": shininess} if shininess is not None else {}),
    )
    rgb = phong_illumination(
        _hit(gbuffer.position, mask, safe) if "position" in required else None,
        _hit(gbuffer.normal, mask, safe),
        gbuffer.eye if "eye" in required else None,
        material,
        lights,
        convention=convention,
        two_sided=two_sided,
        specular_power=specular_power,
    )
    return over_background(rgb, mask, background)


class _Shading(nn.Module):
    """What every shading mode stores: the lights, the convention, two-sidedness, the
    background and how the specular power is evaluated."""

    def __init__(self, lights: Lights, *, convention: str = "lecture", two_sided: bool = False,
                 background: Sequence[float] | Tensor = (0.0, 0.0, 0.0), specular_power: str = "exact") -> None:
        """A shading mode over a mesh's rasterization.

        Args:
            lights: the scene's [`Lights`][torchphong.lights.Lights].
            convention: ``"lecture"`` or ``"opengl"``, the specular term's form
                ([docs/lighting.md](lighting.md)).
            two_sided: light a surface seen from behind as its front (normals flipped
                towards the eye).
            background: the linear RGB of uncovered pixels (default black).
            specular_power: ``"exact"`` (default) or an approximation named in
                `torchphong.specular_power.ERROR_BOUNDS`.

        Raises:
            InputError: ``lights`` is not a `Lights`, or ``convention`` or
                ``specular_power`` is not one of its names.
        """
        super().__init__()
        check_is_lights(lights)
        check_choice("convention", convention, CONVENTIONS)
        check_choice("specular_power", specular_power, SPECULAR_POWERS)
        self.lights = lights
        self.convention = convention
        self.two_sided = two_sided
        self.specular_power = specular_power
        self.register_buffer("background", background_buffer(background))


class PhongShading(_Shading):
    """Shade a G-buffer per pixel; background pixels (``mask`` 0) get ``background``.

    Args:
        lights: the scene's [`Lights`][torchphong.lights.Lights].
        convention: ``"lecture"`` or ``"opengl"`` ([docs/lighting.md](lighting.md)).
        two_sided: flip normals facing away from the eye.
        background: linear RGB of the background, 3 numbers (default black).
        material_terms: the material terms the scene's materials have (default all:
            ``ka``, ``kd``, ``ks``, ``ke``); a term left out is not read or computed (see
            `required_fields`), and a G-buffer without a term's field has none of it.
        specular_power: ``"exact"`` (default) or an approximation named in
            `torchphong.specular_power.ERROR_BOUNDS`.
        shininess: the one shininess of every specular pixel, when known as a number:
            the ``shininess`` map is then not read, and the exact power takes its fast
            paths (see `shared_shininess`).

    Shape:
        - Input: a [`GBuffer`][torchphong.gbuffer.GBuffer] with ``(B, C, H, W)`` fields and ``eye`` ``(B, 3)``;
          material fields that are None are absent terms.
        - Output: ``(B, 3, H, W)`` linear RGB, in the G-buffer's dtype.

    Examples:
        >>> from torchphong.lights import DirectionalLights
        >>> shade = PhongShading(Lights(directional=DirectionalLights(torch.tensor([[[0.0, 0, -1]]]),
        ...                                                          diffuse=torch.ones(1, 1, 3))))
        >>> shade.requires
        ('normal', 'mask', 'kd', 'ke')
        >>> shade.specialized(material_terms=["kd"]).requires  # a scene that emits no light
        ('normal', 'mask', 'kd')
    """

    def __init__(
        self,
        lights: Lights,
        *,
        convention: str = "lecture",
        two_sided: bool = False,
        background: Sequence[float] | Tensor = (0.0, 0.0, 0.0),
        material_terms: Sequence[str] = MATERIAL_TERMS,
        specular_power: str = "exact",
        shininess: float | None = None,
    ) -> None:
        super().__init__(lights, convention=convention, two_sided=two_sided, background=background,
                         specular_power=specular_power)
        self.material_terms = tuple(material_terms)
        self.shininess = None if shininess is None else float(shininess)

    @property
    def requires(self) -> tuple[str, ...]:
        """The G-buffer fields this module reads (`required_fields`)."""
        return required_fields(self.lights, convention=self.convention, two_sided=self.two_sided,
                               material_terms=self.material_terms, shininess_known=self.shininess is not None)

    def specialized(self, *, material_terms: Sequence[str] | None = None,
                    shininess: float | None = None) -> PhongShading:
        """This stage reading only ``material_terms`` and/or with a known ``shininess``
        (the same lights and buffers, shared); itself when nothing changes."""
        material_terms = self.material_terms if material_terms is None else tuple(material_terms)
        if material_terms == self.material_terms and shininess == self.shininess:
            return self
        return self._replaced(material_terms=material_terms, shininess=shininess)

    def with_lights(self, lights: Lights) -> PhongShading:
        """This stage under ``lights`` (for example [`fixed`][torchphong.lights.Lights.fixed]
        ones), its other settings shared."""
        return self._replaced(lights=lights)

    def _replaced(self, **changes) -> PhongShading:
        settings = dict(lights=self.lights, convention=self.convention, two_sided=self.two_sided,
                        background=self.background, material_terms=self.material_terms,
                        specular_power=self.specular_power, shininess=self.shininess)
        settings.update(changes)
        return PhongShading(settings.pop("lights"), **settings)

    def forward(self, gbuffer: GBuffer) -> Tensor:
        return shade_gbuffer(gbuffer, self.lights, required=self.requires, convention=self.convention,
                             two_sided=self.two_sided, background=self.background,
                             specular_power=self.specular_power, shininess=self.shininess)


#: aten ops that only describe or re-view tensors; `count_compute_ops` leaves them out.
_METADATA_OPS = ("_assert_tensor_metadata", "to.", "_to_copy", "view", "reshape", "expand", "select",
                 "slice", "unsqueeze", "squeeze", "alias", "detach", "zeros.default", "ones_like", "zeros_like",
                 "scalar_tensor")


def count_compute_ops(program: torch.export.ExportedProgram) -> int:
    """How many aten calls in an exported shading graph compute values (not metadata or views)."""
    targets = [str(node.target) for node in program.graph.nodes if node.op == "call_function"]
    return sum(1 for target in targets if not any(op in target for op in _METADATA_OPS))


def known_shininess(values: dict[str, Tensor]) -> float | None:
    """The shininess every mesh element of ``values`` (``name: (N, C)``) shares, as a number,
    or None (also when it is being learned, or while compiling)."""
    shininess = values.get("shininess")
    if shininess is None or shininess.requires_grad or tracing():
        return None
    return shared_shininess(shininess, 1.0)


def _material(values: dict[str, Tensor], meshes: MeshBatch, batch: Tensor) -> PhongMaterial:
    """A [`PhongMaterial`][torchphong.materials.PhongMaterial] of ``(B, C, N_max)`` maps from
    per-element ``(N, C)`` values;
    a shininess every element shares becomes a number (for the exact fast paths)."""
    maps = {name: meshes.padded(value, batch) for name, value in values.items()}
    shared = known_shininess(values)
    if shared is not None:
        maps["shininess"] = shared
    return PhongMaterial(**maps)


def _term_groups(materials: dict[str, Tensor], textured: Sequence[str]) -> list[tuple[dict[str, Tensor], str | None]]:
    """``materials`` split into the groups a mesh shading mode evaluates apart: the terms
    without a texture together, each textured term alone, each group with the texture's
    term (or None). ``shininess`` goes with ``ks``; with no texture, one group of all."""
    def values(terms: Sequence[str]) -> dict[str, Tensor]:
        chosen = [*terms, "shininess"] if "ks" in terms else terms
        return {name: materials[name] for name in chosen if name in materials}
    plain = [term for term in MATERIAL_TERMS if term in materials and term not in textured]
    groups = [(values(plain), None)] if plain or not textured else []
    return groups + [(values([term]), term) for term in textured]


class _MeshShading(_Shading):
    """The modes that evaluate the model on mesh elements (vertices, faces), not pixels."""

    #: The fragment fields these modes read.
    requires = ("face_id", "bary", "mask")

    def _illuminate(self, points: Tensor, normals: Tensor, eye: Tensor, material: PhongMaterial) -> Tensor:
        return phong_illumination(points, normals, eye, material, self.lights, convention=self.convention,
                                  two_sided=self.two_sided, specular_power=self.specular_power)

    def _image(self, materials: dict[str, Tensor], points: Tensor, normals: Tensor, eye: Tensor, batch: Tensor,
               spread, fragments: Fragments, meshes: MeshBatch) -> Tensor:
        """The image over the background: the model evaluated at mesh elements (``points``
        and ``normals`` ``(B, 3, N_max)``, each of image ``batch`` ``(N,)``, with
        ``materials`` ``(N, C)``), then ``spread`` from ``(N, 3)`` to ``(B, 3, H, W)`` pixels.

        A texture multiplies its own term, as in Phong shading: each textured term is
        evaluated on its own, spread, and multiplied by its texture at every pixel (the
        lighting of a term is linear in its reflectance, so without textures this is the
        plain mode).
        """
        textured = [term for term in MATERIAL_TERMS if term in meshes.textures and term in materials]
        images = texture_images(meshes.textures, textured, meshes.uv, meshes.faces, fragments)
        rgb = None
        for values, term in _term_groups(materials, textured):
            rgb_at = self._illuminate(points, normals, eye, _material(values, meshes, batch))
            part = spread(meshes.packed(rgb_at, batch))
            part = part if term is None else part * images[term]
            rgb = part if rgb is None else rgb + part
        return over_background(rgb, fragments.mask, self.background)


class GouraudShading(_MeshShading):
    """Gouraud shading: the model evaluated at every vertex (with its vertex normal), the
    colours interpolated across each triangle with perspective-correct barycentrics.

    Shape:
        - Input: [`Fragments`][], the [`MeshBatch`][torchphong.mesh.MeshBatch]
          and ``eye`` ``(B, 3)``.
        - Output: ``(B, 3, H, W)``.

    Examples:
        >>> import trimesh, torchphong as tp
        >>> meshes = tp.load_mesh(trimesh.creation.icosphere(subdivisions=1), material={"kd": 0.8})
        >>> camera = tp.Camera.look_at([0.0, 0.0, 3.0])
        >>> fragments = tp.renderer.rasterize_meshes(meshes, camera, 16, 16)
        >>> lights = tp.parse_lights([{"type": "directional", "direction": [0, 0, -1], "color": 1}])
        >>> GouraudShading(lights)(fragments, meshes, camera.eye).shape
        torch.Size([1, 3, 16, 16])
    """

    def forward(self, fragments: Fragments, meshes: MeshBatch, eye: Tensor) -> Tensor:
        batch = meshes.vertex_batch
        points, normals = meshes.padded(meshes.vertices, batch), meshes.padded(meshes.vertex_normals, batch)
        return self._image(meshes.materials, points, normals, eye, batch,
                           lambda rgb: interpolate(rgb, meshes.faces, fragments), fragments, meshes)


class FlatShading(_MeshShading):
    """Flat shading: one colour per triangle, the model evaluated at its centroid with its
    geometric normal (and the mean of its corners' materials).

    Shape: as [`GouraudShading`][].

    Examples:
        >>> import trimesh, torchphong as tp
        >>> box, camera = tp.load_mesh(trimesh.creation.box(), material={"kd": 0.8}), tp.Camera.look_at([2.0, 1.5, 3.0])
        >>> fragments = tp.renderer.rasterize_meshes(box, camera, 24, 24)
        >>> image = FlatShading(tp.parse_lights([{"type": "point", "position": [1, 3, 2], "color": 1}]))(
        ...     fragments, box, camera.eye)
        >>> face = fragments.face_id[0, 0]
        >>> centre = image[0][:, face == face[12, 12]]  # the pixels of the triangle at the centre
        >>> bool((centre == centre[:, :1]).all())  # one colour, though a point light is near
        True
    """

    requires = ("face_id", "mask")

    def forward(self, fragments: Fragments, meshes: MeshBatch, eye: Tensor) -> Tensor:
        batch = meshes.face_batch
        materials = {name: face_corners(value, meshes.faces).mean(dim=1) for name, value in meshes.materials.items()}
        points = meshes.padded(face_corners(meshes.vertices, meshes.faces).mean(dim=1), batch)
        normals = meshes.padded(face_normals(meshes.vertices, meshes.faces), batch)
        return self._image(materials, points, normals, eye, batch, lambda rgb: face_values(rgb, fragments),
                           fragments, meshes)
