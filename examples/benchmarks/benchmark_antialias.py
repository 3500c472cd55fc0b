"""What antialiasing buys and costs: edge error against a supersampled reference, and the
antialiasing pass's time, forward and backward, against a Phong frame; its memory.

    python examples/benchmarks/benchmark_antialias.py [--size 256] [--repeats 7] [--memory-sizes 256 512 1024]

Edge error: scenes of constant colours (ambient light only, so a pixel's value is its
coverage) at 64x64, against 16 x 16 samples per pixel of the same scene by the same
rasterizer; the mean absolute error over the pixels the outlines cross, hard and
antialiased. Cost: an icosphere of 5,120 faces and a box in front of it, Phong shading,
one point light, float32, at ``--size`` squared, eager; medians of ``--repeats``, the mesh's
connectivity worked out once (as in a fitting loop, which keeps its ``faces``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import torch

import torchphong as tp
from torchphong.antialias import antialias
from torchphong.mesh import MeshBatch
from torchphong.renderer import Renderer

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _timing
from _timing import median_seconds  # noqa: E402

SPHERE = {"primitive": "icosphere", "subdivisions": 4, "radius": 0.7, "material": {"ka": 0.9, "kd": 0.8, "ks": 0.3}}
BOX = {"primitive": "box", "extents": [0.8, 0.8, 0.8], "transform": [[0.87, -0.5, 0, 0.45], [0.5, 0.87, 0, 0.35],
                                                                     [0, 0, 1, 0.9], [0, 0, 0, 1]],
       "material": {"ka": [0.9, 0.3, 0.1], "kd": [0.6, 0.2, 0.1]}}


def scene(size: int, meshes: list[dict], lights: list[dict]) -> tp.Scene:
    return tp.load_scene({"image": {"width": size, "height": size}, "camera": {"eye": [0.2, 0.1, 3.0]},
                          "meshes": meshes, "lights": lights})


def edge_errors() -> None:
    print("Edge error against 16 x 16 samples per pixel (64x64, constant colours):\n")
    print("| scene | edge pixels | hard | antialiased | antialiased / hard |")
    print("|---|---|---|---|---|")
    ambient = [{"type": "ambient", "color": 1}]
    for name, meshes in (("sphere (silhouette)", [SPHERE]), ("rotated box", [BOX]), ("box before sphere (occlusion)",
                                                                                  [SPHERE, BOX])):
        loaded = scene(64, meshes, ambient)
        reference = tp.render(loaded, dtype=torch.float64, samples_per_pixel=256)
        hard, smooth = (tp.render(loaded, dtype=torch.float64, antialias=a) for a in (False, True))
        edge = ((reference - hard).abs().sum(1) > 1e-9)[0]
        errors = [float((image - reference).abs()[0][:, edge].mean()) for image in (hard, smooth)]
        print(f"| {name} | {int(edge.sum())} | {errors[0]:.4f} | {errors[1]:.4f} | {errors[1] / errors[0]:.2f} |")


def costs(size: int, repeats: int) -> None:
    loaded = scene(size, [SPHERE, BOX], [{"type": "ambient", "color": 0.2},
                                         {"type": "point", "position": [2, 2, 3], "color": 1}])
    meshes = MeshBatch.pack([loaded.meshes])
    renderer = Renderer(loaded.lights, shading="phong", background=loaded.background)
    camera = loaded.camera
    fragments = renderer.fragments(meshes, camera, size, size)
    image = renderer.shade(fragments, meshes, camera)

    def antialiased(vertices):
        clip, _ = camera.project(vertices, meshes.vertex_batch)
        return antialias(image.detach(), fragments, clip, meshes.faces)

    def frame_with_backward():
        vertices = meshes.vertices.clone().requires_grad_()
        out = renderer(dataclasses.replace(meshes, vertices=vertices), camera, size, size)
        out.sum().backward()

    def antialias_with_backward():
        vertices = meshes.vertices.clone().requires_grad_()
        antialiased(vertices).sum().backward()

    with torch.no_grad():
        frame = median_seconds(lambda: renderer(meshes, camera, size, size), repeats)
        forward = median_seconds(lambda: antialiased(meshes.vertices), repeats)
    backward = median_seconds(antialias_with_backward, repeats) - forward
    frame_backward = median_seconds(frame_with_backward, repeats) - frame
    print(f"\nCost at {size}x{size} ({len(meshes.faces)} faces, Phong, float32, eager), medians of {repeats}:\n")
    print("| | ms | of a Phong frame |")
    print("|---|---|---|")
    print(f"| Phong frame (rasterize + shade) | {1e3 * frame:.1f} | 1.00 |")
    print(f"| antialiasing, forward | {1e3 * forward:.1f} | {forward / frame:.2f} |")
    print(f"| antialiasing, backward (to the vertices) | {1e3 * backward:.1f} | {backward / frame:.2f} |")
    print(f"| the frame's own backward (to the vertices) | {1e3 * frame_backward:.1f} | {frame_backward / frame:.2f} |")


#: Peak resident memory of one render with backward, hard or antialiased, in a fresh process.
PEAK = """
import dataclasses, json, sys, torch, torchphong as tp
from torchphong.mesh import MeshBatch
from torchphong.renderer import Renderer
size, antialiased = int(sys.argv[1]), sys.argv[2] == "1"
scene = tp.load_scene(json.loads(sys.argv[3]))
meshes = MeshBatch.pack([scene.meshes])
vertices = meshes.vertices.clone().requires_grad_()
renderer = Renderer(scene.lights, antialias=antialiased)
renderer(dataclasses.replace(meshes, vertices=vertices), scene.camera, size, size).sum().backward()
with open("/proc/self/status") as status:
    print(next(int(line.split()[1]) for line in status if line.startswith("VmHWM")) / 1024)
"""


def memory(sizes: list[int]) -> None:
    document = {"camera": {"eye": [0.2, 0.1, 3.0]}, "meshes": [SPHERE, BOX],
                "lights": [{"type": "point", "position": [2, 2, 3], "color": 1}]}
    print("\nPeak RSS of one frame with its backward to the vertices (fresh processes):\n")
    print("| size | hard MB | antialiased MB | difference MB | difference per pixel (bytes) |")
    print("|---|---|---|---|---|")
    for size in sizes:
        document["image"] = {"width": size, "height": size}
        hard, smooth = (float(subprocess.run([sys.executable, "-c", PEAK, str(size), flag, json.dumps(document)],
                                             capture_output=True, text=True, check=True).stdout) for flag in "01")
        print(f"| {size} | {hard:.0f} | {smooth:.0f} | {smooth - hard:.0f} | {(smooth - hard) * 2**20 / size**2:.0f} |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--memory-sizes", type=int, nargs="*", default=[256, 512, 1024])
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/benchmark_antialias.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    edge_errors()
    costs(args.size, args.repeats)
    memory(args.memory_sizes)


if __name__ == "__main__":
    main()
