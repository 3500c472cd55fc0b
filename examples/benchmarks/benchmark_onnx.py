"""Benchmark of the ONNX shading stage in onnxruntime against the PyTorch stage.

    python examples/benchmarks/benchmark_onnx.py [--sizes 512 1024] [--lights 1 4 16] [--repeats 5] [--no-compile] [--no-graphs]

The same G-buffer (the analytic sphere, specular material) and point lights for every
row: the C loop, onnxruntime on the CPU with 2 threads, eager ``tp.relight`` and the
``torch.compile``d stage, timed in alternation. Medians, ratios from this one run. Then
the exported graphs' node counts for a few scenes, and the float16 model's error against
the float32 one.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import onnx
import torch

import torchphong as tp
from torchphong.export.export_shading import export_shading, run_onnxruntime, synthetic_gbuffer

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _timing
from _c_loop import CLoop, build  # noqa: E402
from _timing import ROUNDS, interleaved_medians, point_lights  # noqa: E402


def scene(lights: list[dict], material: dict | None = None) -> tp.Scene:
    material = material or {"ka": 0.2, "kd": [0.8, 0.3, 0.2], "ks": 0.6, "shininess": 32}
    return tp.load_scene({"meshes": [{"primitive": "icosahedron", "material": material}], "lights": lights})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    parser.add_argument("--lights", type=int, nargs="+", default=[1, 4, 16])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-compile", action="store_true")
    parser.add_argument("--no-graphs", action="store_true", help="skip the node counts and the float16 model")
    args = parser.parse_args(argv)
    import onnxruntime

    print("$ python examples/benchmarks/benchmark_onnx.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    print(f"onnxruntime {onnxruntime.__version__} (CPU, 2 threads), torch {torch.__version__}; ms per frame, "
          f"medians of {ROUNDS} alternating rounds of {args.repeats}\n")
    library = build()
    print("| size | lights | C loop | onnxruntime | onnxruntime / C | eager | compiled |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as folder:
        for count in args.lights:
            lights_scene = scene(point_lights(count))
            path = Path(folder) / f"shade{count}.onnx"
            model = export_shading(lights_scene, path)
            import onnxruntime as ort

            options = ort.SessionOptions()
            options.intra_op_num_threads = 2
            session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            for size in args.sizes:
                gbuffer = tp.sphere_gbuffer(height=size, width=size, ka=(0.2,) * 3, kd=(0.8, 0.3, 0.2),
                                            ks=(0.6,) * 3, shininess=32.0, dtype=torch.float32)
                feeds = {n: t.numpy() for n, t in zip(model.input_names, model.example_inputs(gbuffer))}
                runs = {"c": CLoop(gbuffer, lights_scene.lights, library),
                        "onnx": lambda: session.run(["rgb"], feeds),
                        "eager": lambda: tp.relight(gbuffer, lights_scene.lights, compile=False)}
                if not args.no_compile:
                    runs["compiled"] = lambda: tp.relight(gbuffer, lights_scene.lights, compile=True)
                with torch.inference_mode():
                    ms = {name: s * 1e3 for name, s in interleaved_medians(runs, args.repeats).items()}
                compiled_cell = f"{ms['compiled']:.1f}" if "compiled" in ms else "-"
                print(f"| {size} | {count} | {ms['c']:.1f} | {ms['onnx']:.1f} | {ms['onnx'] / ms['c']:.1f}x | "
                      f"{ms['eager']:.1f} | {compiled_cell} |")

        if args.no_graphs:
            return
        print("\nExported graphs (static lights):\n")
        print("| scene | inputs | ONNX nodes |")
        print("|---|---|---|")
        cases = {
            "diffuse directional": scene([{"type": "directional", "direction": [0, -1, -1], "diffuse": 1}],
                                         {"kd": 0.8}),
            "diffuse point": scene([{"type": "point", "position": [1, 2, 3], "diffuse": 1}], {"kd": 0.8}),
            "1 point, specular": scene(point_lights(1)),
            "every kind, specular": scene([{"type": "ambient", "color": 0.1}] + point_lights(1) + [
                {"type": "spot", "position": [0, 3, 0], "direction": [0, -1, 0], "cutoff": 30, "color": 1},
                {"type": "directional", "direction": [1, -1, -1], "color": 0.5}]),
            "16 points, specular": scene(point_lights(16)),
        }
        for name, case in cases.items():
            path = Path(folder) / "case.onnx"
            model = export_shading(case, path)
            print(f"| {name} | {', '.join(model.input_names)} | {len(onnx.load(str(path)).graph.node)} |")

        full = cases["every kind, specular"]
        path32, path16 = Path(folder) / "f32.onnx", Path(folder) / "f16.onnx"
        model = export_shading(full, path32)
        export_shading(full, path16, dtype=torch.float16)
        gbuffer = synthetic_gbuffer(4, 64, 64, seed=7)
        feeds = {n: t.numpy() for n, t in zip(model.input_names, model.example_inputs(gbuffer))}
        out32 = run_onnxruntime(path32, feeds)
        out16 = run_onnxruntime(path16, {n: v.astype(np.float16) for n, v in feeds.items()}).astype(np.float32)
        error = np.abs(out16 - out32)
        relative = error / np.maximum(np.abs(out32), 1e-3)
        print(f"\nfloat16 model vs float32 model (every kind, 4 x 64 x 64 synthetic): max abs error {error.max():.2e}, "
              f"max relative {relative.max():.2e}, 99.9th percentile relative {np.quantile(relative, 0.999):.2e}")


if __name__ == "__main__":
    main()
