"""Train a small network to see through lighting, with torchphong as the differentiable renderer.

    python examples/train_relighting.py [--steps 300] [--frames 64] [--size 64] [--batch 8]
        [--workers 2] [--backend inductor] [--plot docs/training.png] [--quick]

The data: G-buffers of spheres with a different albedo (``kd``) pattern each, written to a
folder as ``.npz`` frames, read by ``tp.GBufferDataset`` with a random point light per item
(``tp.RandomLights``), batched by a ``DataLoader`` with worker processes and the default
collate. The target of an item is its frame relit under its light plus an ambient light
the model does not know.

The model: a small CNN predicts the albedo from the lit image and the frame rendered in
white under the item's light (``tp.relight`` again), and a learnable ambient intensity (an ``nn.Parameter``) joins the item's lights, built inside
``forward``. The loss renders the prediction under the same lights (``tp.relight``) and
compares it with the target, so gradients reach the network and the light through the
shading. The training step is run eagerly and under ``torch.compile(fullgraph=True)`` for
the same number of steps from the same start, and both speeds are printed (the compiled
one after its first step, which compiles).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader

import torchphong as tp

#: The ambient light that the model has to find.
TRUE_AMBIENT = (0.15, 0.12, 0.1)
RANDOM_LIGHT = [{"type": "point", "position": [{"uniform": [-3, 3]}, {"uniform": [1, 3]}, 3.0],
                 "color": {"uniform": [0.6, 1.0]}, "attenuation": [1, 0, 0]}]


def write_frames(folder: Path, count: int, size: int) -> None:
    """``count`` sphere G-buffers, each with its own stripes of albedo."""
    generator = torch.Generator().manual_seed(0)
    for i in range(count):
        frame = tp.sphere_gbuffer(height=size, width=size, ka=(1.0, 1.0, 1.0), ks=(0.0,) * 3)
        x, y = frame.position[:, :1], frame.position[:, 1:2]
        phase, base = torch.rand(2, generator=generator), torch.rand(3, 1, 1, generator=generator) * 0.6 + 0.2
        kd = (base + 0.2 * torch.sin(8 * x + 5 * y * phase[0] + 6 * phase[1])).clamp(0, 1) * frame.mask
        frame.replace(kd=kd.float()).save(folder / f"frame{i:03d}.npz")


class AlbedoNet(nn.Module):
    """The lit image and the same frame in white under the item's light ``(B, 6, H, W)`` ->
    albedo ``(B, 3, H, W)``; and a learned ambient light."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(6, 24, 3, padding=1), nn.LeakyReLU(0.1), nn.Conv2d(24, 24, 3, padding=1),
                                 nn.LeakyReLU(0.1), nn.Conv2d(24, 3, 3, padding=1), nn.Sigmoid())
        self.ambient = nn.Parameter(torch.full((1, 1, 3), 0.02))

    def forward(self, image: torch.Tensor, gbuffer: tp.GBuffer, lights: tp.Lights) -> torch.Tensor:
        """The image rendered from the predicted albedo under ``lights`` and the learned ambient."""
        white = tp.relight(gbuffer.replace(ka=None, kd=torch.ones_like(image)), lights)  # what the light alone does
        albedo = self.net(torch.cat([image, white], dim=1)) * gbuffer.mask
        scene_lights = tp.Lights(ambient=tp.AmbientLights(self.ambient), point=lights.point)
        return tp.relight(gbuffer.replace(kd=albedo), scene_lights)


def targets(gbuffer: tp.GBuffer, lights: tp.Lights) -> torch.Tensor:
    """What the camera saw: the true albedo under the item's light and the true ambient."""
    ambient = tp.AmbientLights(torch.tensor([[TRUE_AMBIENT]], dtype=gbuffer.mask.dtype))
    return tp.relight(gbuffer, tp.Lights(ambient=ambient, point=lights.point))


def train(loader: DataLoader, steps: int, step_function) -> tuple[list[float], float]:
    """Run ``steps`` steps over ``loader`` (round and round); the losses and the median
    seconds per step after the first."""
    losses, times = [], []
    while len(losses) < steps:
        for gbuffer, lights in loader:
            start = time.perf_counter()
            losses.append(step_function(gbuffer, lights))
            times.append(time.perf_counter() - start)
            if len(losses) == steps:
                break
    return losses, sorted(times[1:])[len(times[1:]) // 2] if len(times) > 1 else times[0]


def make_step(model: AlbedoNet, optimizer: torch.optim.Optimizer, forward):
    def step(gbuffer: tp.GBuffer, lights: tp.Lights) -> float:
        with torch.no_grad():
            target = targets(gbuffer, lights)
        loss = torch.nn.functional.mse_loss(forward(target, gbuffer, lights), target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        return loss.item()
    return step


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", default="inductor", help="torch.compile's backend (aot_eager: no code generation)")
    parser.add_argument("--plot", type=Path, help="write the loss curves here (needs matplotlib)")
    parser.add_argument("--quick", action="store_true", help="4 steps of 4 frames of 16x16 (a smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.steps, args.frames, args.size, args.batch = 4, 4, 16, 2
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        write_frames(Path(folder), args.frames, args.size)
        dataset = tp.GBufferDataset(folder, lights=tp.RandomLights(RANDOM_LIGHT, count=4, seed=1))
        for mode in ("eager", "compiled"):
            torch.manual_seed(0)
            model = AlbedoNet()
            optimizer = torch.optim.Adam([{"params": model.net.parameters(), "lr": 3e-3},
                                          {"params": [model.ambient], "lr": 3e-2}])
            forward = model if mode == "eager" else torch.compile(model, fullgraph=True, backend=args.backend)
            loader = DataLoader(dataset, batch_size=args.batch, shuffle=True, num_workers=args.workers,
                                generator=torch.Generator().manual_seed(0), drop_last=True)
            start = time.perf_counter()
            losses, seconds = train(loader, args.steps, make_step(model, optimizer, forward))
            results[mode] = {"losses": losses, "step_seconds": seconds, "total_seconds": time.perf_counter() - start,
                             "ambient": model.ambient.detach().flatten().tolist()}
    print(f"{args.steps} steps of {args.batch} frames of {args.size}x{args.size}, {args.workers} loader workers, "
          f"backend {args.backend}\n")
    print("| | median step ms | steps/s | total s (compiled: with its compilation) | final loss | learned ambient |")
    print("|---|---|---|---|---|---|")
    for mode, r in results.items():
        print(f"| {mode} | {1e3 * r['step_seconds']:.1f} | {1 / r['step_seconds']:.1f} | {r['total_seconds']:.1f} | "
              f"{r['losses'][-1]:.2e} | {', '.join(f'{a:.3f}' for a in r['ambient'])} |")
    print(f"\ncompiled / eager step time: {results['compiled']['step_seconds'] / results['eager']['step_seconds']:.2f}; "
          f"true ambient {', '.join(map(str, TRUE_AMBIENT))}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        figure, axes = plt.subplots(figsize=(6, 3.2))
        for mode, r in results.items():
            axes.semilogy(r["losses"], label=mode)
        axes.set(xlabel="step", ylabel="rendering loss (MSE)", title="Albedo and ambient light from lit images")
        axes.legend()
        figure.tight_layout()
        figure.savefig(args.plot, dpi=110)
    return results


if __name__ == "__main__":
    main()
