"""What compiling costs and what it buys: first compilations cold and warm, and a training
step eager against compiled.

    python examples/benchmarks/benchmark_compile.py [--size 256] [--steps 20]

Each measurement runs twice in fresh processes that share one new inductor cache folder
(``TORCHINDUCTOR_CACHE_DIR``): the first finds it empty (cold, as on a fresh machine), the
second finds what the first wrote (warm, as in a user's later sessions). Measured there:

- the shading stage: the first ``tp.relight(..., compile=True)`` of a ``--size`` squared
  frame with 4 point lights, less an eager call;
- a training step: ``torch.compile(loss, fullgraph=True)`` of a module that builds its
  lights from ``nn.Parameter`` s in ``forward`` and relights a frame with a per-pixel
  ``kd`` parameter; the first step (which compiles), then the median of ``--steps``
  steps, against the same step eagerly, in the same process.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

MEASURE = """
import json, statistics, sys, time, torch
from torch import nn
import torchphong as tp

size, steps = int(sys.argv[1]), int(sys.argv[2])
frame = tp.sphere_gbuffer(height=size, width=size, ka=(0.2,) * 3, kd=(0.7, 0.4, 0.3), ks=(0.5,) * 3, shininess=20.0)
lights = tp.load_lights([{"type": "point", "position": [3 * i - 4.5, 2, 3], "color": 0.5} for i in range(4)])

def seconds(call):
    start = time.perf_counter()
    call()
    return time.perf_counter() - start

with torch.no_grad():
    eager = seconds(lambda: tp.relight(frame, lights, compile=False))
    first = seconds(lambda: tp.relight(frame, lights, compile=True))

class Fit(nn.Module):
    def __init__(self):
        super().__init__()
        self.position = nn.Parameter(torch.tensor([[[2.0, 2.0, 3.0], [-2.0, 1.0, 2.0]]]))
        self.color = nn.Parameter(torch.full((1, 2, 3), 0.6))
        self.kd = nn.Parameter(torch.full((1, 3, size, size), 0.5))

    def forward(self, gbuffer):
        point = tp.PointLights(self.position, diffuse=self.color, specular=self.color)
        return tp.relight(gbuffer.replace(kd=self.kd), tp.Lights(point=point))

with torch.no_grad():
    target = tp.relight(frame, lights)

def step_times(loss_of):
    model = Fit()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    def step():
        loss = loss_of(model)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    first = seconds(step)
    return first, statistics.median(seconds(step) for _ in range(steps))

_, eager_step = step_times(lambda m: torch.nn.functional.mse_loss(m(frame), target))
compiled_loss = None
def compiled_step(model):
    global compiled_loss
    if compiled_loss is None:
        compiled_loss = torch.compile(lambda g: torch.nn.functional.mse_loss(model(g), target), fullgraph=True)
    return compiled_loss(frame)
first_step, compiled_step_time = step_times(compiled_step)
print(json.dumps({"stage_compile": first - eager, "eager_step": eager_step, "first_step": first_step,
                  "compiled_step": compiled_step_time}))
"""


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/benchmark_compile.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    runs = {}
    with tempfile.TemporaryDirectory() as cache:
        environment = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=cache, TORCHPHONG_COMPILE="")
        for run in ("cold", "warm"):
            done = subprocess.run([sys.executable, "-c", MEASURE, str(args.size), str(args.steps)], env=environment,
                                  capture_output=True, text=True, check=True)
            runs[run] = json.loads(done.stdout.strip().splitlines()[-1])
    print(f"\nA {args.size}x{args.size} frame; the training step fits 2 point lights and a per-pixel kd "
          f"(median of {args.steps} steps).\n")
    print("| inductor cache | shading stage: first compilation s | training step: first (compiling) s | "
          "training step eager ms | compiled ms | compiled / eager |")
    print("|---|---|---|---|---|---|")
    for run, r in runs.items():
        print(f"| {run} | {r['stage_compile']:.1f} | {r['first_step']:.1f} | {1e3 * r['eager_step']:.1f} | "
              f"{1e3 * r['compiled_step']:.1f} | {r['compiled_step'] / r['eager_step']:.2f} |")


if __name__ == "__main__":
    main()
