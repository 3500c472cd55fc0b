"""Benchmark of the specular power's paths: time per frame and error, per backend.

    python examples/benchmarks/benchmark_specular.py [--size 512] [--lights 4 16] [--repeats 7] [--no-onnx]

Every path shades the same analytic-sphere G-buffer (4 point lights by default) eagerly,
compiled and (for the paths an ONNX model can take: a per-pixel shininess map) in
onnxruntime; the hand-written C loop (``pow``) is the reference of speed, and the float64
exact shading that of accuracy (max abs error over the image, whose peak is about 1).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

import torchphong as tp
from torchphong.export import export_shading

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _timing
from _c_loop import CLoop, build  # noqa: E402
from _timing import median_seconds, point_lights  # noqa: E402

#: ``name: (specular_power, shininess, per-pixel map?)``; a shared value takes the exact fast paths.
PATHS = {
    "exact, per-pixel map (general)": ("exact", 32.0, True),
    "exact, shared 33.3 (general)": ("exact", 33.3, False),
    "exact, shared 32 (squaring)": ("exact", 32.0, False),
    "exact, shared 1 (no power)": ("exact", 1.0, False),
    "schlick, map": ("schlick", 32.0, True),
    "lyon16, map": ("lyon16", 32.0, True),
}


def gbuffer_for(size: int, shininess: float, per_pixel: bool) -> tp.GBuffer:
    gbuffer = tp.sphere_gbuffer(height=size, width=size, ka=(0.2,) * 3, kd=(0.8, 0.3, 0.2), ks=(0.6,) * 3,
                                shininess=shininess, dtype=torch.float32)
    if per_pixel:  # values that differ (by 1e-3 at most): the map is read per pixel
        ramp = torch.linspace(0, 1e-3, size).view(1, 1, 1, size)
        gbuffer = gbuffer.replace(shininess=gbuffer.shininess + ramp * gbuffer.mask)
    return gbuffer


def onnx_session(scene_lights: list[dict], specular_power: str, path: Path):
    import onnxruntime as ort

    scene = tp.load_scene({"meshes": [{"primitive": "icosahedron", "material": {"ka": 0.2, "ks": 0.6,
                                                                                "shininess": 32}}],
                           "lights": scene_lights, "specular_power": specular_power})
    model = export_shading(scene, path)
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    return model, ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--lights", type=int, nargs="+", default=[4])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-onnx", action="store_true")
    parser.add_argument("--no-compile", action="store_true")
    args = parser.parse_args(argv)
    print(f"$ python examples/benchmarks/benchmark_specular.py {' '.join(argv if argv is not None else sys.argv[1:])}".rstrip())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.size}x{args.size}; ms per frame, "
          f"median of {args.repeats}; error: max abs against float64 exact shading")
    library = build()
    with tempfile.TemporaryDirectory() as folder, torch.inference_mode():
        for count in args.lights:
            lights_json = point_lights(count)
            lights = tp.load_lights(lights_json)
            c_ms = median_seconds(CLoop(gbuffer_for(args.size, 32.0, False), lights, library), args.repeats) * 1e3
            print(f"\n{count} point lights; the C loop (powf): {c_ms:.1f} ms\n")
            print("| path | error | eager | compiled | onnxruntime | compiled / C |")
            print("|---|---|---|---|---|---|")
            for name, (method, shininess, per_pixel) in PATHS.items():
                gbuffer = gbuffer_for(args.size, shininess, per_pixel)
                truth = tp.relight(gbuffer.to("cpu", torch.float64), lights, compile=False)  # same inputs
                image = tp.relight(gbuffer, lights, specular_power=method, compile=False)
                error = (image.double() - truth).abs().max().item()
                eager = median_seconds(lambda: tp.relight(gbuffer, lights, specular_power=method, compile=False),
                                       args.repeats) * 1e3
                cells = [f"{error:.1e}", f"{eager:.1f}"]
                if args.no_compile:
                    cells += ["-"]
                else:
                    compiled = median_seconds(lambda: tp.relight(gbuffer, lights, specular_power=method,
                                                                 compile=True), args.repeats) * 1e3
                    cells += [f"{compiled:.1f}"]
                if per_pixel and not args.no_onnx:
                    model, session = onnx_session(lights_json, method, Path(folder) / "model.onnx")
                    feeds = {n: t.numpy() for n, t in zip(model.input_names, model.example_inputs(gbuffer))}
                    cells.append(f"{median_seconds(lambda: session.run(['rgb'], feeds), args.repeats) * 1e3:.1f}")
                else:
                    cells.append("-")
                ratio = "-" if args.no_compile else f"{float(cells[2]) / c_ms:.2f}x"
                print(f"| {name} | {' | '.join(cells)} | {ratio} |")


if __name__ == "__main__":
    main()
