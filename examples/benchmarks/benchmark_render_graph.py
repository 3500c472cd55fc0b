"""A compiled render: a multi-view fitting step under ``torch.compile(fullgraph=True)`` against
the same step eagerly.

    python examples/benchmarks/benchmark_render_graph.py [--sizes 128 256] [--views 6] [--steps 9]

The step, as a fitting loop writes it: the textured barrel of examples/gallery (a real
OBJ with its MTL and textures) seen from ``--views`` cameras around it, antialiased Phong
under a point light, per-welded-vertex offsets and the light's position as parameters,
the mean squared error to a target, its backward and an Adam step. Each size runs in two
fresh processes sharing one new inductor cache folder (``TORCHINDUCTOR_CACHE_DIR``): the
first finds it empty (cold, as on a fresh machine), the second finds what the first wrote
(warm). Measured in each:

- the first compiled step, which compiles (``fullgraph=True``);
- the graph breaks (``torch._dynamo.explain``);
- recompilations over ``--steps`` more steps of equal shapes, and over steps at a second
  size (the size + 32) with ``dynamic=True``;
- eager and compiled steps in alternating blocks (medians), both running the rasterizer's
  kernels compiled (``TORCHPHONG_COMPILE=1`` for one eager step before anything is timed),
  as a long loop comes to.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

MEASURE = """
import json, os, sys, time, warnings
import torch, torch._dynamo
from torch import nn
import torchphong as tp
from torchphong.compiled import CompileNotice
sys.path.insert(0, sys.argv[4])
from _timing import interleaved_medians

size, views, steps = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
warnings.simplefilter("ignore", CompileNotice)
barrel = tp.load_mesh(sys.argv[5]).extend(views)
turns = torch.arange(views, dtype=torch.float64) * (2 * torch.pi / views)
cameras = tp.Camera.look_at(torch.stack([2.6 * torch.sin(turns), torch.full_like(turns, 0.95),
                                         2.6 * torch.cos(turns)], dim=1), fov_y=40.0)

class Fit(nn.Module):
    def __init__(self):
        super().__init__()
        self.offsets = nn.Parameter(torch.zeros_like(barrel.vertices))
        self.light = nn.Parameter(torch.tensor([1.5, 3.5, 3.0]))

    def forward(self, target):
        lights = tp.Lights(ambient=tp.AmbientLights(torch.full((1, 1, 3), 0.1)),
                           point=tp.PointLights(self.light.view(1, 1, 3), diffuse=torch.ones(1, 1, 3)))
        moved = barrel.replace(vertices=barrel.vertices * 0.95 + self.offsets[barrel.welded])
        image = tp.Renderer(lights, antialias=True)(moved, cameras, *target.shape[2:])
        return torch.nn.functional.mse_loss(image, target)

def target_of(size):
    lights = tp.load_lights([{"type": "point", "position": [2.5, 3.0, 2.5], "color": 1},
                             {"type": "ambient", "color": 0.1}])
    with torch.no_grad():
        return tp.Renderer(lights, antialias=True)(barrel, cameras, size, size)

def stepper(model, loss_of, target):
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    def step():
        loss = loss_of(target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return step

def seconds(call):
    start = time.perf_counter()
    call()
    return time.perf_counter() - start

target = target_of(size)
compiles = set()
def counting_backend(graph, inputs):  # a compilation may restart its analysis: count its id once
    compiles.add(str(torch._guards.CompileContext.current_compile_id()))
    from torch._inductor.compile_fx import compile_fx
    return compile_fx(graph, inputs)

eager_model, compiled_model = Fit(), Fit()
eager_step = stepper(eager_model, eager_model, target)
os.environ["TORCHPHONG_COMPILE"] = "1"  # the rasterizer's kernels compiled, for a step's state, before any timing
eager_step()
os.environ["TORCHPHONG_COMPILE"] = ""
breaks = torch._dynamo.explain(compiled_model)(target).graph_break_count
torch._dynamo.reset()
compiled_step = stepper(compiled_model, torch.compile(compiled_model, fullgraph=True, backend=counting_backend),
                        target)
first = seconds(compiled_step)
for _ in range(steps):
    compiled_step()
same_shapes = len(compiles) - 1
times = interleaved_medians({"eager": eager_step, "compiled": compiled_step}, steps)
torch._dynamo.reset()
compiles.clear()
dynamic = torch.compile(compiled_model, fullgraph=True, backend=counting_backend, dynamic=True)
for each in (size, size + 32):
    for _ in range(2):
        stepper(compiled_model, dynamic, target_of(each))()
print(json.dumps({"first": first, "breaks": breaks, "same_shapes": same_shapes,
                  "across_sizes": len(compiles) - 1, "eager": times["eager"], "compiled": times["compiled"],
                  "faces": len(barrel.faces) // views}))
"""


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--steps", type=int, default=9)
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/benchmark_render_graph.py " + " ".join(argv if argv is not None
                                                                                else sys.argv[1:]))
    here = os.path.dirname(os.path.abspath(__file__))
    barrel = os.path.join(here, "..", "gallery", "barrel.obj")
    rows = []
    for size in args.sizes:
        with tempfile.TemporaryDirectory() as cache:
            environment = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=cache, TORCHPHONG_COMPILE="")
            for run in ("cold", "warm"):
                done = subprocess.run([sys.executable, "-c", MEASURE, str(size), str(args.views), str(args.steps),
                                       here, barrel], env=environment, capture_output=True, text=True)
                if done.returncode:
                    raise SystemExit(f"size {size}, {run} cache: failed\n{done.stderr[-3000:]}")
                rows.append((size, run, json.loads(done.stdout.strip().splitlines()[-1])))
    faces = rows[0][2]["faces"]
    print(f"\nThe barrel ({faces} faces) in {args.views} antialiased views; a step: render, loss, backward, Adam. "
          f"Medians of {args.steps} steps a block, eager and compiled in alternating blocks, both with the "
          "rasterizer's kernels compiled.\n")
    print("| size | inductor cache | first compiled step s | graph breaks | recompilations: equal shapes | "
          "another size, dynamic | eager step ms | compiled ms | compiled / eager |")
    print("|---|---|---|---|---|---|---|---|---|")
    for size, run, r in rows:
        print(f"| {size}x{size} | {run} | {r['first']:.1f} | {r['breaks']} | {r['same_shapes']} | "
              f"{r['across_sizes']} | {1e3 * r['eager']:.1f} | {1e3 * r['compiled']:.1f} | "
              f"{r['compiled'] / r['eager']:.2f} |")


if __name__ == "__main__":
    main()
