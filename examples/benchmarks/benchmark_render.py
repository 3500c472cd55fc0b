"""Benchmark of ``render`` (rasterizer + Phong shading) on icospheres: time and peak memory.

    python examples/benchmarks/benchmark_render.py [--sizes 256 1024] [--batches 1 8] [--repeats 3]

Icospheres of 1,280, 20,480 and 81,920 faces fill about half of the frame, lit by one
point light, Phong shading, no culling. Each configuration runs in a fresh process, so
the peak resident memory it reports is its own (with the process's size before the first
render, which holds torch itself, beside it).
With ``moderngl`` and Mesa's EGL installed, the same scene is drawn by Mesa llvmpipe (a
native software OpenGL rasterizer) in the same run, for the ratios: warm (set up once)
and with its set-up per frame (see :func:`mesa_seconds`); and a brute-force pixels x
faces rasterizer gives the other bound.

Compiled, as a loop over frames asks for it: run as a script, it sets
``TORCHPHONG_COMPILE=1`` (unless the environment sets it); each measurement's warm-up call
compiles.
"""

from __future__ import annotations

import argparse
import os
import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _timing
from _timing import median_seconds  # noqa: E402

if TYPE_CHECKING:
    import moderngl

SUBDIVISIONS = {1280: 3, 20480: 5, 81920: 6}


def run_one(faces: int, size: int, batch: int, repeats: int) -> dict:
    """Median seconds per frame and peak extra memory of one configuration (in this process)."""
    import resource

    import torch
    import trimesh

    import torchphong as tp
    from torchphong.camera import Camera
    from torchphong.mesh import Mesh, MeshBatch
    from torchphong.renderer import Renderer

    mesh = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=SUBDIVISIONS[faces]))
    material = {"kd": [0.8, 0.3, 0.2], "ks": 0.5, "shininess": 32.0}
    meshes = MeshBatch.pack([[(mesh, material)]] * batch).to(dtype=torch.float32)
    camera = Camera.cat([Camera.look_at([0, 0, 3], [0, 0, 0], [0, 1, 0], aspect=1.0)] * batch)
    renderer = Renderer(tp.load_lights([{"type": "point", "position": [2, 2, 3], "color": 1}]))
    setup = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with torch.inference_mode():
        seconds = median_seconds(lambda: renderer(meshes, camera, size, size), repeats)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"seconds_per_frame": seconds / batch, "setup_mb": setup / 1024, "peak_mb": peak / 1024}


def mesa_seconds(faces: int, size: int, repeats: int) -> tuple[float, float] | None:
    """Median seconds per frame of Mesa llvmpipe drawing the same Phong scene, or None.

    Two figures: *warm* (the shader program, buffers and framebuffer made once, then each
    frame cleared, drawn and read back) and *set-up per frame* (each frame also compiles
    the program and makes the buffers and framebuffer, in a context made beforehand).
    """
    try:
        import moderngl
    except ImportError:
        return None
    try:
        context = moderngl.create_standalone_context(backend="egl")
    except Exception:
        return None
    draw = _mesa_scene(context, faces, size)
    warm = median_seconds(draw, repeats)
    cold = median_seconds(lambda: _mesa_scene(context, faces, size)(), repeats)
    context.release()
    return warm, cold


def _mesa_scene(context: moderngl.Context, faces: int, size: int) -> Callable[[], None]:
    """The scene set up in ``context``: a function that clears, draws and reads back one frame."""
    import moderngl
    import numpy as np
    import trimesh

    from torchphong.camera import Camera

    sphere = trimesh.creation.icosphere(subdivisions=SUBDIVISIONS[faces])
    program = context.program(
        vertex_shader="""#version 330
        uniform mat4 clip_from_world; in vec3 position; in vec3 normal; out vec3 p; out vec3 n;
        void main() { p = position; n = normal; gl_Position = clip_from_world * vec4(position, 1.0); }""",
        fragment_shader="""#version 330
        in vec3 p; in vec3 n; out vec4 color;
        void main() {
            vec3 N = normalize(n), L = normalize(vec3(2, 2, 3) - p), V = normalize(vec3(0, 0, 3) - p);
            float d = max(dot(N, L), 0.0);
            float s = d > 0.0 ? pow(max(dot(reflect(-L, N), V), 0.0), 32.0) : 0.0;
            color = vec4(vec3(0.8, 0.3, 0.2) * d + 0.5 * s, 1.0);
        }""")
    camera = Camera.look_at([0, 0, 3], [0, 0, 0], [0, 1, 0], aspect=1.0)
    program["clip_from_world"].write((camera.clip_from_view[0] @ camera.view_from_world[0]).T.float().numpy().tobytes())
    normals = np.asarray(sphere.vertex_normals, dtype="f4")
    data = np.hstack([np.asarray(sphere.vertices, dtype="f4"), normals])
    vbo = context.buffer(data.tobytes())
    ibo = context.buffer(np.asarray(sphere.faces, dtype="i4").tobytes())
    vao = context.vertex_array(program, [(vbo, "3f 3f", "position", "normal")], ibo)
    target = context.simple_framebuffer((size, size))
    target.use()
    context.enable(moderngl.DEPTH_TEST)

    def frame() -> None:
        target.clear()
        vao.render()
        target.read(components=3, dtype="f4")  # include the read-back, as render returns an image

    return frame


def brute_force_seconds(faces: int, size: int) -> float:
    """Seconds per frame of a brute-force rasterizer: every pixel against every face
    (vectorized torch, float32, 4,096 pixels at a time), coverage and depth only."""
    import torch
    import trimesh

    from torchphong.camera import Camera

    sphere = trimesh.creation.icosphere(subdivisions=SUBDIVISIONS[faces])
    camera = Camera.look_at([0, 0, 3], [0, 0, 0], [0, 1, 0], aspect=1.0)
    clip, depth = camera.project(torch.tensor(sphere.vertices), torch.zeros(len(sphere.vertices), dtype=torch.int64))
    screen = ((clip[:, :2] / clip[:, 3:]) * torch.tensor([0.5, -0.5], dtype=torch.float64) + 0.5) * size
    tri = screen[torch.tensor(sphere.faces)].float()  # (F, 3, 2)
    tri_depth = depth[torch.tensor(sphere.faces)].float()
    ys, xs = torch.meshgrid(torch.arange(size) + 0.5, torch.arange(size) + 0.5, indexing="ij")
    centres = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=1)
    start = time.perf_counter()
    nearest = []
    for chunk in centres.split(4096):
        p = chunk[:, None, :]  # (P, 1, 2)
        e = [(tri[:, b, 0] - tri[:, a, 0]) * (p[..., 1] - tri[:, a, 1])
             - (tri[:, b, 1] - tri[:, a, 1]) * (p[..., 0] - tri[:, a, 0]) for a, b in ((1, 2), (2, 0), (0, 1))]
        area = e[0] + e[1] + e[2]
        inside = ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
        z = (e[0] * tri_depth[:, 0] + e[1] * tri_depth[:, 1] + e[2] * tri_depth[:, 2]) / area
        nearest.append(torch.where(inside, z, torch.inf).min(dim=1).values)
    torch.cat(nearest)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--faces", type=int, nargs="+", default=list(SUBDIVISIONS), choices=list(SUBDIVISIONS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--one", nargs=3, type=int, help=argparse.SUPPRESS)  # internal: run one configuration
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(*args.one, args.repeats)))
        return
    print("$ python examples/benchmarks/benchmark_render.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    print(f"medians of {args.repeats}; per frame; peak RSS of the process, and before the first render\n")
    print("| faces | size | batch | torchphong s/frame | peak RSS MB (set-up) | Mesa llvmpipe s/frame | ratio "
          "| Mesa, set-up per frame | ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    for faces in args.faces:
        for size in args.sizes:
            mesa = mesa_seconds(faces, size, args.repeats)
            for batch in args.batches:
                command = [sys.executable, __file__, "--one", str(faces), str(size), str(batch),
                           "--repeats", str(args.repeats)]
                result = json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)
                ours = result["seconds_per_frame"]
                mesa_cells = " | ".join(f"{m:.4f} | {ours / m:.1f}x" for m in mesa) if mesa and batch == 1 else \
                    "- | - | - | -"
                memory = f"{result['peak_mb']:.0f} ({result['setup_mb']:.0f})"
                print(f"| {faces} | {size} | {batch} | {ours:.4f} | {memory} | {mesa_cells} |")
    if 1280 in args.faces:
        size = min(args.sizes)
        brute = brute_force_seconds(1280, size)
        ours = json.loads(subprocess.run([sys.executable, __file__, "--one", "1280", str(size), "1", "--repeats",
                                          str(args.repeats)], capture_output=True, text=True, check=True).stdout)
        print(f"\nbrute force (every pixel x every face, vectorized torch), 1280 faces at {size}x{size}: "
              f"{brute:.3f} s/frame; torchphong is {brute / ours['seconds_per_frame']:.0f}x faster")


if __name__ == "__main__":
    os.environ.setdefault("TORCHPHONG_COMPILE", "1")  # the kernels and stages of a loop over frames
    main()
