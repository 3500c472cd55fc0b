"""The multi-view fit that examples/fit_multiview.py (torchphong) and
examples/fit_multiview_pytorch3d.py (PyTorch3D) both run: the views, the truth, the start,
the optimiser, the loop and the report, so that the two differ in their renderer only."""

from __future__ import annotations

import argparse
import math
import resource
import time
from collections.abc import Callable
from pathlib import Path

import torch

BARREL = Path(__file__).resolve().parent / "gallery" / "barrel.obj"
#: The point light of the target images, and where the fit starts it.
LIGHT, START_LIGHT = (2.5, 3.0, 2.5), (1.5, 3.5, 3.0)
#: The start's shape: the barrel's radius and height scaled by these (x, y, z).
SQUASH = (0.9, 0.96, 0.9)
#: The start's albedo: a grey factor over the texture (torchphong), or the texture dimmed (PyTorch3D).
START_ALBEDO = 0.6
#: The weight of the uniform-Laplacian regulariser in the loss.
SMOOTHNESS = 0.5
FOV_Y = 40.0


def arguments(argv: list[str] | None, description: str) -> argparse.Namespace:
    """``--views``, ``--steps`` and ``--size``; ``--quick`` for 3 views of 48x48, 60 steps."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--quick", action="store_true", help="3 views of 48x48, 60 steps (a smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.views, args.steps, args.size = 3, 60, 48
    return args


def eyes(views: int) -> torch.Tensor:
    """``(views, 3)`` float64: cameras around the barrel, 20 degrees above it, looking at its centre."""
    turns = torch.arange(views, dtype=torch.float64) * (2 * math.pi / views)
    return torch.stack([2.6 * torch.sin(turns), torch.full_like(turns, 0.95), 2.6 * torch.cos(turns)], dim=1)


def adam(offsets: torch.Tensor, albedo: torch.Tensor, light: torch.Tensor) -> torch.optim.Adam:
    return torch.optim.Adam([{"params": [offsets], "lr": 0.005}, {"params": [albedo], "lr": 0.02},
                             {"params": [light], "lr": 0.05}])


def fit(losses: Callable[[], tuple[torch.Tensor, torch.Tensor]], optimizer: torch.optim.Optimizer,
        steps: int) -> tuple[list[float], float]:
    """``steps`` steps on the first of ``losses()`` (the loss, then the image error); the
    losses and the seconds a step."""
    history, started = [], time.perf_counter()
    for _ in range(steps):
        loss, _ = losses()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        history.append(loss.item())
    return history, (time.perf_counter() - started) / steps


def iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum() / (a | b).sum())


def report(library: str, args: argparse.Namespace, mse: tuple[float, float], ious: tuple[float, float],
           seconds: float, light: torch.Tensor) -> dict:
    """Print one line of the fit's numbers (image error and hard silhouettes' IoU before ->
    after, time a step, the process's peak memory, the light found) and return them."""
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    found = light.detach().tolist()
    print(f"{library}, {args.views} views of {args.size}x{args.size}, {args.steps} steps: image MSE {mse[0]:.4f} -> "
          f"{mse[1]:.5f}, silhouette IoU {ious[0]:.3f} -> {ious[1]:.3f}, {seconds * 1e3:.0f} ms a step, "
          f"peak memory {peak_mb:.0f} MB; light at {', '.join(f'{x:.2f}' for x in found)} "
          f"(truth {', '.join(f'{x:.2f}' for x in LIGHT)})")
    return {"mse": mse, "iou": ious, "seconds_per_step": seconds, "peak_mb": peak_mb, "light": found}
