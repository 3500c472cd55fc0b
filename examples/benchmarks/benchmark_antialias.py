"""What antialiasing buys and costs: edge error against a supersampled reference, and the
antialiasing pass's time, forward and backward, against a Phong frame; its memory.

    python examples/benchmarks/benchmark_antialias.py [--size 256] [--repeats 7] [--memory-sizes 256 512 1024]
        [--step-sizes 128 256]

Edge error: scenes of constant colours (ambient light only, so a pixel's value is its
coverage) at 64x64, against 16 x 16 samples per pixel of the same scene by the same
rasterizer; the mean absolute error over the pixels the outlines cross, hard and
antialiased. Cost: an icosphere of 5,120 faces and a box in front of it, Phong shading,
one point light, float32, at ``--size`` squared, eager; medians of ``--repeats``, the mesh's
connectivity worked out once (as in a fitting loop, which keeps its ``faces``).

Fitting step: one step of ``examples/fit_shape.py`` (an icosphere of 1,280 faces towards
an ellipsoid's silhouettes from four views, mean squared error and the Laplacian, forward
and backward) at each of ``--step-sizes``, torchphong's antialiased silhouettes against
PyTorch3D's soft rasterizer (``SoftSilhouetteShader``, sigma 1e-4, 50 faces a pixel, as in
its mesh-fitting tutorial) in the same run, where PyTorch3D is installed; each fits
silhouettes it rendered itself.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import torch

import torchphong as tp
from torchphong.antialias import antialias
from torchphong.mesh import Mesh, MeshBatch
from torchphong.renderer import Renderer

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the benchmarks folder, for _timing
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the examples folder, for fit_shape
from _timing import median_seconds  # noqa: E402
from fit_shape import cameras, laplacian, silhouettes  # noqa: E402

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


#: PyTorch3D's soft silhouettes as its mesh-fitting tutorial sets them.
SOFT_SIGMA, SOFT_FACES_PER_PIXEL = 1e-4, 50


def soft_silhouettes(size: int, views: int):
    """PyTorch3D's soft silhouette renderer for the cameras of :func:`fit_shape.cameras`, as a
    function of the vertices ``(V, 3)`` and faces ``(F, 3)`` to ``(views, H, W)``; None
    where PyTorch3D is not installed."""
    try:
        from pytorch3d import renderer as p3d
        from pytorch3d.structures import Meshes
    except ImportError:
        return None
    eyes = cameras(views).eye  # the same eyes, looking at the origin with +y up
    rotation, translation = p3d.look_at_view_transform(eye=eyes.float(), at=((0.0, 0.0, 0.0),), up=((0.0, 1.0, 0.0),))
    settings = p3d.RasterizationSettings(image_size=size, blur_radius=math.log(1 / 1e-4 - 1) * SOFT_SIGMA,
                                         faces_per_pixel=SOFT_FACES_PER_PIXEL, bin_size=0)
    soft = p3d.MeshRenderer(
        rasterizer=p3d.MeshRasterizer(cameras=p3d.FoVPerspectiveCameras(R=rotation, T=translation, fov=40.0),
                                      raster_settings=settings),
        shader=p3d.SoftSilhouetteShader(blend_params=p3d.BlendParams(sigma=SOFT_SIGMA, gamma=1e-4)))
    return lambda vertices, faces: soft(Meshes(verts=vertices.float().repeat(views, 1, 1),
                                               faces=faces.repeat(views, 1, 1)))[..., 3]


def fitting_steps(sizes: list[int], repeats: int, views: int = 4) -> None:
    """The time of one silhouette-fitting step (module docstring), torchphong and PyTorch3D."""
    import trimesh

    camera = cameras(views)
    renderer = Renderer(tp.load_lights([{"type": "ambient", "color": 1}]), antialias=True)
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=3, radius=0.6))
    target_vertices = sphere.vertices * torch.tensor([1.3, 0.8, 1.0])

    def step(render) -> float:
        with torch.no_grad():
            target = render(target_vertices)
        offsets = torch.zeros_like(sphere.vertices, requires_grad=True)

        def once():
            vertices = sphere.vertices + offsets
            loss = torch.nn.functional.mse_loss(render(vertices), target)
            loss = loss + 0.02 * laplacian(vertices, sphere.faces).square().sum(dim=1).mean()
            loss.backward()
        return median_seconds(once, repeats)

    print(f"\nOne silhouette-fitting step ({len(sphere.faces)} faces, {views} views, forward and backward), "
          f"medians of {repeats}:\n")
    print("| size | torchphong antialiased ms | PyTorch3D soft rasterizer ms | PyTorch3D / torchphong |")
    print("|---|---|---|---|")
    absent = False
    for size in sizes:
        mine = step(lambda vertices: silhouettes(renderer, sphere, vertices, camera, size))
        soft = soft_silhouettes(size, views)
        if soft is None:
            absent = True
            print(f"| {size} | {1e3 * mine:.1f} | not installed | |")
            continue
        theirs = step(lambda vertices: soft(vertices, sphere.faces))
        print(f"| {size} | {1e3 * mine:.1f} | {1e3 * theirs:.1f} | {theirs / mine:.2f} |")
    if absent:
        print("\nPyTorch3D was not installed where this ran; install it and rerun for its column.")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--memory-sizes", type=int, nargs="*", default=[256, 512, 1024])
    parser.add_argument("--step-sizes", type=int, nargs="*", default=[128, 256])
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/benchmark_antialias.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    edge_errors()
    costs(args.size, args.repeats)
    memory(args.memory_sizes)
    fitting_steps(args.step_sizes, args.repeats)


if __name__ == "__main__":
    main()
