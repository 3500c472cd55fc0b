"""Pose estimation through antialiased edges: recover a known mesh's rotation from one image.

    python examples/fit_pose.py [--start-degrees 25] [--steps 150] [--size 64] [--plot docs/fit_pose.png] [--quick]

The mesh is a lumpy, asymmetric gem (every orientation looks different); the target is it
rendered (Phong, ambient and a point light, antialiased) at a rotation ``--start-degrees``
away from where the fit starts. The fit optimises an axis-angle rotation by Adam on the
mean squared difference of the antialiased images: the gradient reaches the rotation
through the shading and, across the outline, through the antialiased silhouette. It prints
the angle left between fitted and true rotations.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch
import trimesh

import torchphong as tp
from torchphong.mesh import Mesh, MeshBatch
from torchphong.renderer import Renderer

LIGHTS = [{"type": "ambient", "color": 0.25}, {"type": "point", "position": [2, 3, 4], "color": 1,
                                               "attenuation": [1, 0, 0]}]


def gem() -> Mesh:
    """An icosphere with its vertices pushed in and out: no symmetry to confuse the pose."""
    solid = trimesh.creation.icosphere(subdivisions=1)
    solid.vertices *= 0.8 + 0.3 * torch.rand(len(solid.vertices), 1, generator=torch.Generator().manual_seed(2)).numpy()
    solid.vertices[:, 0] *= 1.3
    return Mesh.from_trimesh(solid)


def rotation(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula: the 3 x 3 rotation of an axis-angle vector (differentiable, also at 0)."""
    angle = torch.sqrt((axis_angle * axis_angle).sum() + 1e-24)
    k = axis_angle / angle
    cross = torch.stack([torch.stack([0 * k[0], -k[2], k[1]]), torch.stack([k[2], 0 * k[0], -k[0]]),
                         torch.stack([-k[1], k[0], 0 * k[0]])])
    return torch.eye(3, dtype=axis_angle.dtype) + torch.sin(angle) * cross + (1 - torch.cos(angle)) * cross @ cross


def angle_between(a: torch.Tensor, b: torch.Tensor) -> float:
    """Degrees of the rotation taking ``a`` to ``b``."""
    cosine = ((torch.trace(a.T @ b) - 1) / 2).clamp(-1, 1)
    return math.degrees(math.acos(float(cosine)))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--start-degrees", type=float, default=25.0)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--plot", type=Path, help="the loss curve and before/target/after images (matplotlib)")
    parser.add_argument("--quick", action="store_true", help="a 32x32 fit of 80 steps from 20 degrees (a smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.start_degrees, args.steps, args.size = 20.0, 80, 32
    mesh = gem()
    base = MeshBatch.pack([[(mesh, {"ka": 1.0, "kd": [0.8, 0.6, 0.3], "ks": 0.3, "shininess": 20})]]).to(
        dtype=torch.float64)
    camera = tp.camera.Camera.look_at([0.0, 0.0, 3.5], fov_y=40.0)
    renderer = Renderer(tp.load_lights(LIGHTS), shading="phong", antialias=True)

    def image(axis_angle: torch.Tensor) -> torch.Tensor:
        turn = rotation(axis_angle)
        return renderer(base.replace(vertices=base.vertices @ turn.T), camera, args.size, args.size)  # normals turn too

    axis = torch.tensor([1.0, 1.0, 0.3], dtype=torch.float64)
    truth = axis / axis.norm() * math.radians(args.start_degrees)
    with torch.no_grad():
        target = image(truth)
    estimate = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.Adam([estimate], lr=0.03)
    losses, start = [], time.perf_counter()
    first = image(estimate).detach()
    for _ in range(args.steps):
        loss = torch.nn.functional.mse_loss(image(estimate), target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    seconds = time.perf_counter() - start
    error = angle_between(rotation(estimate.detach()), rotation(truth))
    print(f"pose from {args.start_degrees:g} degrees off, {args.steps} steps at {args.size}x{args.size}: "
          f"{error:.3f} degrees left, loss {losses[0]:.2e} -> {losses[-1]:.2e}, {seconds:.1f} s")
    if args.plot:
        _plot(args.plot, losses, [first, target, image(estimate).detach()])
    return {"degrees": error, "losses": losses, "seconds": seconds}


def _plot(path: Path, losses: list[float], images: list[torch.Tensor]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 4, figsize=(11, 2.8))
    axes[0].semilogy(losses)
    axes[0].set(xlabel="step", ylabel="image loss (MSE)", title="pose fit")
    for ax, picture, title in zip(axes[1:], images, ("start", "target", "fitted")):
        ax.imshow(picture[0].permute(1, 2, 0).clamp(0, 1).pow(1 / 2.2).numpy())
        ax.set(title=title, xticks=[], yticks=[])
    figure.tight_layout()
    figure.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
