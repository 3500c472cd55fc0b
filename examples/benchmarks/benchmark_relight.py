"""Benchmark of the shading stage (``tp.relight``): frames per second and op counts.

    python examples/benchmarks/benchmark_relight.py [--size 512] [--repeats 7] [--no-compile]

Prints medians of ``--repeats`` timed runs after a warm-up (the C loop and the paths
beside it timed in alternation), with ratios taken within
this one run (the machine is shared and noisy). Scenes shade the analytic sphere's
G-buffer (every pixel-material map present; about 60 % of pixels covered).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

import torchphong as tp
from torchphong.relight_job import run_relight
from torchphong.shading import count_compute_ops

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _timing
from _c_loop import CFLAGS, CLoop, build  # noqa: E402
from _timing import ROUNDS, interleaved_medians, median_seconds, point_lights  # noqa: E402


FULL = [{"type": "ambient", "color": 0.05},
        {"type": "point", "position": [2, 2, 3], "color": 1, "ambient": 0.1, "attenuation": [1, 0, 0.05]},
        {"type": "spot", "position": [-2, 3, 1], "direction": [2, -3, -1], "cutoff": 25, "exponent": 8, "color": 1},
        {"type": "directional", "direction": [1, 0.2, -1], "color": 0.3}]
DIFFUSE_DIRECTIONAL = [{"type": "directional", "direction": [1, 0.2, -1], "diffuse": 1}]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile rows")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    print(f"$ python examples/benchmarks/benchmark_relight.py {' '.join(argv if argv is not None else sys.argv[1:])}".rstrip())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.size}x{args.size}, batch 1, "
          f"medians of {args.repeats} (of {ROUNDS} alternating rounds of {args.repeats} for the C-loop ratios)")
    gbuffer = tp.sphere_gbuffer(height=args.size, width=args.size, ka=(0.2,) * 3, kd=(0.8, 0.3, 0.2),
                                ks=(0.6,) * 3, shininess=32.0, dtype=torch.float32)

    library = build()
    print("\n`tp.relight` compiled (`compile=True`), eager (`compile=False`, the default at these sizes) and the "
          "hand-written C loop "
          "(`examples/benchmarks/c_loop/phong_loop.c`, gcc " + " ".join(CFLAGS[:4]) + ", 2 threads) on the same G-buffer; "
          "ms per frame, ratios to the C loop from this run:\n")
    print("| lights | C loop | compiled | compiled / C | eager | eager / C | compiled's first two calls (s) |")
    print("|---|---|---|---|---|---|---|")
    with torch.inference_mode():
        for count in (1, 4, 16):
            lights = tp.load_lights(point_lights(count))
            c_loop = CLoop(gbuffer, lights, library)
            error = (c_loop() - tp.relight(gbuffer, lights, compile=False)).abs().max().item()
            assert error < 1e-4, f"the C loop disagrees with torchphong by {error}"
            runs = {"c": c_loop, "eager": lambda: tp.relight(gbuffer, lights, compile=False)}
            if args.no_compile:
                ms = {name: s * 1e3 for name, s in interleaved_medians(runs, args.repeats).items()}
                print(f"| {count} point | {ms['c']:.1f} | - | - | {ms['eager']:.1f} | "
                      f"{ms['eager'] / ms['c']:.1f}x | - |")
                continue
            first = []
            for _ in range(2):  # the first compiles
                begin = time.perf_counter()
                tp.relight(gbuffer, lights, compile=True)
                first.append(time.perf_counter() - begin)
            runs["compiled"] = lambda: tp.relight(gbuffer, lights, compile=True)
            ms = {name: s * 1e3 for name, s in interleaved_medians(runs, args.repeats).items()}
            print(f"| {count} point | {ms['c']:.1f} | {ms['compiled']:.1f} | {ms['compiled'] / ms['c']:.1f}x | "
                  f"{ms['eager']:.1f} | {ms['eager'] / ms['c']:.1f}x | {first[0]:.2f}, {first[1]:.2f} |")

    print("\nOnly what the scene requires (eager, same G-buffer):")
    print("\n| scene | reads | compute ops (torch.export) | eager ms |")
    print("|---|---|---|---|")
    timings = {}
    small = tp.sphere_gbuffer(height=8, width=8, ka=(0.2,) * 3, kd=(0.8,) * 3, ks=(0.6,) * 3, dtype=torch.float32)
    for name, lights_json in (("diffuse-only directional", DIFFUSE_DIRECTIONAL),
                              ("full (ambient + point + spot + directional, specular)", FULL)):
        lights = tp.load_lights(lights_json)
        shading = tp.PhongShading(lights)
        inputs = small.replace(**{f: None for f in ("position", "ka", "ks", "shininess", "eye")
                                  if f not in shading.requires})
        ops = count_compute_ops(torch.export.export(shading, (inputs,)))
        with torch.inference_mode():
            timings[name] = median_seconds(lambda: tp.relight(gbuffer, lights, compile=False), args.repeats)
        print(f"| {name} | {', '.join(shading.requires)} | {ops} | {timings[name] * 1e3:.1f} |")
    fast, full = timings.values()
    print(f"\nfull / diffuse-only directional time ratio: {full / fast:.1f}x")

    frames = 8
    with tempfile.TemporaryDirectory() as folder:
        inputs = [Path(folder) / f"frame{i}.npz" for i in range(frames)]
        for path in inputs:
            gbuffer.save(path)
        variants = [tp.load_lights(point_lights(4))]
        print(f"\n`torchphong relight` end to end ({frames} frames, 4 point lights, batch size 1, "
              "load + shade + write):\n")
        print("| output | frames/s (default path) |")
        print("|---|---|")
        for fmt in ("npy", "png"):
            start = time.perf_counter()
            run_relight(inputs, variants, Path(folder) / fmt, fmt=fmt, progress=False,
                        compile=False if args.no_compile else None)
            print(f"| {fmt} | {frames / (time.perf_counter() - start):.1f} |")


if __name__ == "__main__":
    main()
