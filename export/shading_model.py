"""The exportable shading stage: plain tensors in (named as the G-buffer), ``rgb`` out.

[`ShadingModel`][] wraps a scene's [`PhongShading`][torchphong.shading.PhongShading] so that
``torch.onnx.export`` sees one tensor argument per input the scene needs ([docs/onnx.md](onnx.md)), in the
order of `ShadingModel.input_names`. With ``dynamic_lights`` the light
fields become inputs too (``KIND_FIELD``, ``B x L x 3`` or ``B x L``), so one model relights
with any lights of the same kinds and counts.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchphong.gbuffer import CHANNELS, GBuffer
from torchphong.lights import AmbientLights, DirectionalLights, Lights, PointLights, SpotLights
from torchphong.shading import PhongShading, shade_gbuffer

#: Light kinds in model-input order, with their classes and fields.
LIGHT_KINDS = {
    "ambient": (AmbientLights, ("color",)),
    "directional": (DirectionalLights, ("direction", "ambient", "diffuse", "specular")),
    "point": (PointLights, ("position", "attenuation", "ambient", "diffuse", "specular")),
    "spot": (SpotLights, ("position", "direction", "cutoff", "exponent", "attenuation", "ambient", "diffuse",
                          "specular")),
}


def light_inputs(lights: Lights) -> list[tuple[str, str, str, tuple[str, ...]]]:
    """``(input name, kind, field, shape)`` of every light field present, e.g.
    ``("point_position", "point", "position", ("B", "L_point", "3"))``."""
    specs = []
    for kind, (_, fields) in LIGHT_KINDS.items():
        group = getattr(lights, kind)
        if group is None:
            continue
        for field in fields:
            value = getattr(group, field, None)
            if value is not None:
                shape = ("B", f"L_{kind}") + (("3",) if value.ndim == 3 else ())
                specs.append((f"{kind}_{field}", kind, field, shape))
    return specs


class ShadingModel(nn.Module):
    """``forward(*inputs) -> rgb``: a scene's shading stage over plain tensors.

    Args:
        shading: the scene's [`PhongShading`][torchphong.shading.PhongShading].
        dynamic_lights: take the light fields as inputs (after the G-buffer inputs).

    Examples:
        >>> import torchphong as tp
        >>> from torchphong.export import scene_shading, synthetic_gbuffer
        >>> scene = tp.load_scene({"meshes": [{"primitive": "icosphere", "material": {"kd": 0.8}}],
        ...                        "lights": [{"type": "point", "position": [1, 2, 3], "color": 1}]})
        >>> model = ShadingModel(scene_shading(scene), dynamic_lights=True)
        >>> model.input_names  # the G-buffer's fields, then the lights'
        ['position', 'normal', 'mask', 'kd', 'point_position', 'point_attenuation', 'point_diffuse', 'point_specular']
        >>> model(*model.example_inputs(synthetic_gbuffer(2, 5, 7))).shape
        torch.Size([2, 3, 5, 7])
    """

    def __init__(self, shading: PhongShading, *, dynamic_lights: bool = False) -> None:
        super().__init__()
        self.shading = shading
        self.dynamic_lights = dynamic_lights
        self.gbuffer_names = shading.requires
        self.light_specs = light_inputs(shading.lights) if dynamic_lights else []
        #: A black background needs no compositing term in the graph.
        self.black_background = not bool(shading.background.any())

    @property
    def input_names(self) -> list[str]:
        return list(self.gbuffer_names) + [name for name, *_ in self.light_specs]

    def input_shapes(self) -> dict[str, tuple[str, ...]]:
        """Symbolic shape of every input, for the model's metadata (``eye`` ``B x 3``, the
        G-buffer's fields ``B x C x H x W``)."""
        shapes = {name: ("B", "3") if name == "eye" else ("B", str(CHANNELS[name]), "H", "W")
                  for name in self.gbuffer_names}
        shapes.update({name: shape for name, _, _, shape in self.light_specs})
        return shapes

    def _lights(self, tensors: Sequence[Tensor]) -> Lights:
        if not self.dynamic_lights:
            return self.shading.lights
        fields: dict[str, dict[str, Tensor]] = {}
        for (_, kind, field, _), tensor in zip(self.light_specs, tensors):
            fields.setdefault(kind, {})[field] = tensor
        return Lights(**{kind: LIGHT_KINDS[kind][0](**values) for kind, values in fields.items()})

    def forward(self, *inputs: Tensor) -> Tensor:
        count = len(self.gbuffer_names)
        gbuffer = GBuffer(**dict(zip(self.gbuffer_names, inputs[:count])))
        return shade_gbuffer(gbuffer, self._lights(inputs[count:]), required=self.gbuffer_names,
                             convention=self.shading.convention, two_sided=self.shading.two_sided,
                             background=None if self.black_background else self.shading.background,
                             specular_power=self.shading.specular_power)

    def example_inputs(self, gbuffer: GBuffer) -> tuple[Tensor, ...]:
        """The model's inputs for ``gbuffer`` (and the scene's own lights, batched like it)."""
        batch = gbuffer.mask.shape[0]
        tensors = [getattr(gbuffer, name) for name in self.gbuffer_names]
        for _, kind, field, _ in self.light_specs:
            value = getattr(getattr(self.shading.lights, kind), field).to(torch.float32)
            tensors.append(value.expand(batch, *value.shape[1:]).contiguous())
        return tuple(tensors)
