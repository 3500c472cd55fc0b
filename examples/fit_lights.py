"""Inverse rendering: recover lights, material and shape from target renders by gradient descent.

    python examples/fit_lights.py [--size 64] [--steps 600] [--shape-steps 300]

Both fits go through the whole pipeline: the rasterizer's interpolated attributes
(positions, normals, per-vertex material), the Phong shading stage, and Adam.

1. **Lights and material.** Three views of a shiny sphere lit by two point lights. Known:
   the sphere, the cameras, and light 0's colour (white, intensity 12: without it only the
   products ``kd * L`` would be determined, since doubling every light and halving ``kd``
   gives the same image). Recovered: both lights' positions, light 1's diffuse and
   specular colours, and ``kd``, ``ks`` and the shininess.
2. **Shape.** Per-vertex radial displacements of a unit icosphere, recovered from three
   views of a bumpy sphere under known lights. Vertex normals are recomputed from the
   displaced vertices each step (differentiably); a small Laplacian term keeps the surface
   smooth where the images say little. The rasterizer's coverage has no gradient, so the
   silhouette is fitted only through the shading of the pixels it covers.

Every gradient is checked finite at every step (background pixels, grazing light at the
terminator and a highlight of shininess 120 included). Prints the recovered values and the
error curve; ``main`` returns them.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import torch
import trimesh

import torchphong as tp
from torchphong.camera import Camera
from torchphong.mesh import Mesh, MeshBatch
from torchphong.renderer import Renderer

#: The lights' attenuation: the inverse-square law, so that a light's distance shows in
#: its falloff across the sphere (a weak one leaves distance and intensity interchangeable).
ATTENUATION = [0.0, 0.0, 1.0]
#: Light 0's intensity, white: the known reference.
REFERENCE = 12.0
TRUE = {"position": [[2.0, 2.0, 3.0], [-2.5, 0.5, 2.0]], "color1": [3.0, 5.0, 9.0],
        "kd": [0.8, 0.3, 0.2], "ks": [0.5, 0.5, 0.5], "shininess": 120.0}
START = {"position": [[1.0, 1.0, 3.5], [-1.5, -0.5, 3.0]], "color1": [6.0, 6.0, 6.0],
         "kd": [0.5, 0.5, 0.5], "ks": [0.2, 0.2, 0.2], "shininess": 30.0}
VIEWS = ([0.0, 0.0, 3.5], [2.5, 0.5, 2.5], [-2.0, 2.0, 2.0])
#: The shape fit looks from all around (a tetrahedron of eyes), so that every vertex is seen.
SHAPE_VIEWS = ([0.0, 3.5, 0.1], [3.3, -1.2, 0.0], [-1.65, -1.2, 2.86], [-1.65, -1.2, -2.86])


def cameras(views) -> Camera:
    return Camera.cat([Camera.look_at(eye, [0, 0, 0], [0, 1, 0], aspect=1.0, fov_y=40.0) for eye in views])


def point_lights(position: torch.Tensor, color1: torch.Tensor) -> tp.Lights:
    """Two point lights, light 0 white (the known reference), light 1 ``color1``; ``(1, 2, 3)``."""
    color = torch.cat([torch.full((1, 3), REFERENCE, dtype=color1.dtype), color1[None]])[None]
    return tp.Lights(point=tp.PointLights(position[None], diffuse=color, specular=color,
                                          attenuation=torch.tensor([ATTENUATION] * 2, dtype=position.dtype)[None]))


def with_material(meshes: MeshBatch, kd: torch.Tensor, ks: torch.Tensor, shininess: torch.Tensor) -> MeshBatch:
    """``meshes`` with one (differentiable) material on every vertex."""
    count = len(meshes.vertices)
    materials = {"kd": kd.expand(count, 3), "ks": ks.expand(count, 3), "shininess": shininess.reshape(1, 1).expand(count, 1)}
    return dataclasses.replace(meshes, materials=materials)


def render(meshes: MeshBatch, lights: tp.Lights, size: int, views=VIEWS) -> tuple[torch.Tensor, torch.Tensor]:
    """Image ``b`` of mesh ``b`` seen from ``views[b]``, and its coverage:
    ``(len(views), 3, size, size)`` and ``(len(views), 1, size, size)`` bool."""
    renderer, camera = Renderer(lights), cameras(views)
    fragments = renderer.fragments(meshes, camera, size, size)
    return renderer.shade(fragments, meshes, camera), fragments.mask


def finite_gradients(tensors) -> bool:
    return all(bool(torch.isfinite(t.grad).all()) for t in tensors if t.grad is not None)


def fit_lights_and_material(size: int, steps: int, subdivisions: int) -> dict:
    """Part 1; returns the recovered values, their true values and the loss curve."""
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=subdivisions))
    meshes = MeshBatch.pack([[(sphere, {})]] * len(VIEWS)).to(dtype=torch.float32)
    true = {k: torch.tensor(v, dtype=torch.float32) for k, v in TRUE.items()}
    with torch.no_grad():
        target, _ = render(with_material(meshes, true["kd"], true["ks"], true["shininess"]),
                           point_lights(true["position"], true["color1"]), size)

    # Unconstrained parameters: colours and reflectances through softplus/sigmoid, shininess by its log.
    start = {k: torch.tensor(v, dtype=torch.float32) for k, v in START.items()}
    params = {"position": start["position"].clone().requires_grad_(),
              "color1": torch.log(torch.expm1(start["color1"])).requires_grad_(),
              "kd": torch.logit(start["kd"]).requires_grad_(), "ks": torch.logit(start["ks"]).requires_grad_(),
              "log_shininess": torch.log(start["shininess"]).requires_grad_()}

    def values() -> dict[str, torch.Tensor]:
        return {"position": params["position"], "color1": torch.nn.functional.softplus(params["color1"]),
                "kd": torch.sigmoid(params["kd"]), "ks": torch.sigmoid(params["ks"]),
                "shininess": torch.exp(params["log_shininess"])}

    optimizer = torch.optim.Adam(params.values(), lr=0.1)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    losses, finite = [], True
    for _ in range(steps):
        current = values()
        image, _ = render(with_material(meshes, current["kd"], current["ks"], current["shininess"]),
                          point_lights(current["position"], current["color1"]), size)
        loss = torch.mean((image - target) ** 2)
        optimizer.zero_grad()
        loss.backward()
        finite &= finite_gradients(params.values())
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
    recovered = {k: v.detach() for k, v in values().items()}
    return {"recovered": recovered, "true": true, "losses": losses, "finite_gradients": finite}


def bumpy_radius(vertices: torch.Tensor) -> torch.Tensor:
    """The target shape: radius ``1 + 0.08 sin(3x) sin(3y) + 0.05 cos(4z)`` at unit directions ``(V, 3)``."""
    x, y, z = vertices.unbind(1)
    return 1.0 + 0.08 * torch.sin(3 * x) * torch.sin(3 * y) + 0.05 * torch.cos(4 * z)


def smoothing(faces: torch.Tensor, count: int, weight: float) -> torch.Tensor:
    """``(I + weight L)^-1`` ``(V, V)`` for the mesh's graph Laplacian ``L``: offsets are this
    times free parameters, so each gradient step moves a smooth patch rather than a vertex
    (the "large steps" reparametrisation of Nicolet et al. 2021)."""
    edges = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adjacency = torch.zeros(count, count, dtype=torch.float64)
    adjacency[edges[:, 0], edges[:, 1]] = 1.0
    adjacency = torch.maximum(adjacency, adjacency.T)
    graph_laplacian = torch.diag(adjacency.sum(dim=1)) - adjacency
    return torch.linalg.inv(torch.eye(count, dtype=torch.float64) + weight * graph_laplacian).float()


def fit_shape(size: int, steps: int, subdivisions: int, smoothness: float = 2.0) -> dict:
    """Part 2; returns the radius error before and after, and the loss curve."""
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=subdivisions))
    material = {"kd": [0.7, 0.7, 0.7], "ks": 0.3, "shininess": 20.0}
    lights = tp.load_lights([{"type": "directional", "direction": [-1, -1, -1], "diffuse": 0.7, "specular": 0.5},
                             {"type": "directional", "direction": [1, 0.5, 1], "diffuse": 0.5, "specular": 0.3},
                             {"type": "directional", "direction": [0, 1, 0], "diffuse": 0.4}])
    base = MeshBatch.pack([[(sphere, material)]]).to(dtype=torch.float32)
    count = len(sphere.vertices)
    directions = (sphere.vertices / sphere.vertices.norm(dim=1, keepdim=True)).float()
    smooth = smoothing(sphere.faces, count, smoothness)

    def shaped(radius: torch.Tensor) -> MeshBatch:
        """The sphere with these radii (its normals follow), once per view."""
        return base.replace(vertices=directions * radius[:, None]).extend(len(SHAPE_VIEWS))

    true_radius = bumpy_radius(directions)
    with torch.no_grad():
        target, target_mask = render(shaped(true_radius), lights, size, SHAPE_VIEWS)
    free = torch.zeros(count, requires_grad=True)
    optimizer = torch.optim.Adam([free], lr=0.01)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    losses, finite = [], True
    for _ in range(steps):
        image, mask = render(shaped(1.0 + smooth @ free), lights, size, SHAPE_VIEWS)
        # Only pixels both images cover: elsewhere the error is the silhouette's, which has no
        # gradient, and shading would be bent to darken pixels the target does not cover.
        both = (mask & target_mask).float()
        loss = torch.sum(both * (image - target) ** 2) / (3 * torch.sum(both))
        optimizer.zero_grad()
        loss.backward()
        finite &= finite_gradients([free])
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
    radius_error = lambda r: math.sqrt(float(torch.mean((r - true_radius) ** 2)))  # noqa: E731
    return {"radius_rmse_start": radius_error(torch.ones_like(true_radius)),
            "radius_rmse_end": radius_error(1.0 + smooth @ free.detach()), "losses": losses,
            "finite_gradients": finite}


def _curve(losses: list[float], points: int = 6) -> str:
    marks = sorted({round(i * (len(losses) - 1) / (points - 1)) for i in range(points)})
    return ", ".join(f"{i}: {losses[i]:.2e}" for i in marks)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64, help="image height and width (default 64)")
    parser.add_argument("--steps", type=int, default=600, help="Adam steps of the light/material fit")
    parser.add_argument("--shape-steps", type=int, default=300, help="Adam steps of the shape fit")
    parser.add_argument("--subdivisions", type=int, default=3, help="icosphere subdivisions (default 3)")
    args = parser.parse_args(argv)
    torch.manual_seed(0)

    lights = fit_lights_and_material(args.size, args.steps, args.subdivisions)
    print(f"1. lights and material, {len(VIEWS)} views of {args.size}x{args.size}, {args.steps} Adam steps")
    print("| value | start | recovered | true |\n|---|---|---|---|")
    for name in ("position", "color1", "kd", "ks", "shininess"):
        fmt = lambda t: str([round(v, 3) for v in torch.as_tensor(t).flatten().tolist()])  # noqa: E731
        print(f"| {name} | {fmt(START[name])} | {fmt(lights['recovered'][name])} | {fmt(lights['true'][name])} |")
    print(f"image MSE by step: {_curve(lights['losses'])}; gradients finite: {lights['finite_gradients']}\n")

    shape = fit_shape(args.size, args.shape_steps, args.subdivisions)
    print(f"2. shape, {len(SHAPE_VIEWS)} views, {args.shape_steps} Adam steps: radius RMSE "
          f"{shape['radius_rmse_start']:.4f} -> {shape['radius_rmse_end']:.4f}")
    print(f"image MSE by step: {_curve(shape['losses'])}; gradients finite: {shape['finite_gradients']}")
    return {"lights": lights, "shape": shape}


if __name__ == "__main__":
    main()
