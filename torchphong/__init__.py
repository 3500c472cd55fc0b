"""torchphong: classic lighting (ambient, point, spot and distant lights, the Phong reflection
model) as batched, differentiable, exportable PyTorch modules over G-buffers.

The stable entry points are [`load_scene`][torchphong.load_scene],
[`render`][torchphong.render.render], [`load_gbuffer`][torchphong.load_gbuffer],
[`load_lights`][] and [`relight`][torchphong.relight.relight] ([docs/api.md](api.md)); meshes from Python are
[`load_mesh`][torchphong.load_mesh] (or [`MeshBatch`][torchphong.MeshBatch]),
[`Camera`][torchphong.Camera] and [`Renderer`][torchphong.Renderer]; the building blocks are the
light groups, [`PhongMaterial`][torchphong.PhongMaterial],
[`phong_illumination`][torchphong.phong_illumination] (the one lighting
formula), the rasterizer ([`torchphong.raster`][torchphong.raster]) and the three shading modes.
"""

from ._checks import InputError
from . import camera, mesh, raster, renderer
from .analytic import sphere_gbuffer
from .camera import Camera
from .data import GBufferDataset, collate
from .gbuffer import GBuffer, load_gbuffer
from .lights import (
    AmbientLights,
    DirectionalLights,
    Lights,
    PointLights,
    SpotLights,
    attenuation,
    spot_falloff,
)
from .lights_file import load_light_variants, load_lights, parse_lights
from .materials import PhongMaterial
from .mesh import Mesh, MeshBatch
from .mesh_loading import load_mesh
from .random_lights import RandomLights
from .reflection import phong_illumination
from .relight import relight
from .render import render, render_with_gbuffer
from .renderer import Renderer
from .scene import Scene, load_scene
from .shading import FlatShading, GouraudShading, PhongShading
from .vectors import Vectors

__version__ = "0.1.0"

__all__ = [
    "AmbientLights",
    "Camera",
    "DirectionalLights",
    "FlatShading",
    "GBuffer",
    "GBufferDataset",
    "GouraudShading",
    "InputError",
    "Lights",
    "Mesh",
    "MeshBatch",
    "PhongMaterial",
    "PhongShading",
    "PointLights",
    "RandomLights",
    "Renderer",
    "Scene",
    "SpotLights",
    "Vectors",
    "attenuation",
    "camera",
    "collate",
    "load_gbuffer",
    "load_light_variants",
    "load_lights",
    "load_mesh",
    "load_scene",
    "mesh",
    "parse_lights",
    "phong_illumination",
    "raster",
    "relight",
    "render",
    "render_with_gbuffer",
    "renderer",
    "sphere_gbuffer",
    "spot_falloff",
]
