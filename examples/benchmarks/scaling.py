"""How time scales with pixels, lights and faces (eager, 2 cores), printed and plotted.

    python examples/benchmarks/scaling.py [--repeats 3] [--plot docs/scaling.png]

Eager throughout: the script sets ``TORCHPHONG_COMPILE=0`` (unless the environment sets
it), so that a series measures one path, not a compilation midway.

Shading (``tp.relight`` of the analytic sphere, specular material): time against pixels
at 4 point lights, and against point lights at 512x512. Rendering (rasterizer + Phong):
time against pixels for a 20k-face icosphere, and against faces at 512x512. The plot
draws each series log-log beside a line of slope 1 (linear scaling).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

import torchphong as tp

os.environ.setdefault("TORCHPHONG_COMPILE", "0")
sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _timing
from _timing import median_seconds, point_lights  # noqa: E402


def relight_seconds(size: int, lights: int, repeats: int) -> float:
    gbuffer = tp.sphere_gbuffer(height=size, width=size, kd=(0.8, 0.3, 0.2), ks=(0.6,) * 3, shininess=32.0,
                                dtype=torch.float32)
    parsed = tp.load_lights(point_lights(lights))
    with torch.inference_mode():
        return median_seconds(lambda: tp.relight(gbuffer, parsed, compile=False), repeats)


def render_seconds(size: int, subdivisions: int, repeats: int) -> float:
    scene = tp.load_scene({"image": {"width": size, "height": size}, "lights": point_lights(1),
                           "meshes": [{"primitive": "icosphere", "subdivisions": subdivisions,
                                       "material": {"kd": 0.8, "ks": 0.5, "shininess": 32}}]})
    with torch.inference_mode():
        return median_seconds(lambda: tp.render(scene), repeats)


def main(argv: list[str] | None = None) -> dict[str, list[tuple[float, float]]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 256, 512, 1024])
    parser.add_argument("--lights", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--subdivisions", type=int, nargs="+", default=[2, 3, 4, 5, 6])
    parser.add_argument("--plot", default=None)
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/scaling.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    middle = sorted(args.sizes)[len(args.sizes) // 2]
    series = {
        "shading vs pixels (4 lights)": [(s * s, relight_seconds(s, 4, args.repeats)) for s in args.sizes],
        f"shading vs lights ({middle}x{middle})": [(n, relight_seconds(middle, n, args.repeats)) for n in args.lights],
        "render vs pixels (20k faces)": [(s * s, render_seconds(s, 5, args.repeats)) for s in args.sizes],
        f"render vs faces ({middle}x{middle})": [(20 * 4 ** d, render_seconds(middle, d, args.repeats))
                                                 for d in args.subdivisions],
    }
    for name, points in series.items():
        print(f"\n{name}:\n\n| x | ms | ms per unit of x, relative to the first |\n|---|---|---|")
        x0, t0 = points[0]
        for x, t in points:
            print(f"| {x:g} | {t * 1e3:.1f} | {(t / x) / (t0 / x0):.2f} |")
    if args.plot:
        plot(series, args.plot)
    return series


def plot(series: dict[str, list[tuple[float, float]]], path: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(matplotlib is not installed: no plot)")
        return
    figure, axes = plt.subplots(1, len(series), figsize=(4 * len(series), 3.6))
    for axis, (name, points) in zip(axes, series.items()):
        xs, ts = [p[0] for p in points], [p[1] * 1e3 for p in points]
        axis.loglog(xs, ts, "o-", label="measured")
        axis.loglog(xs, [ts[0] * x / xs[0] for x in xs], "k:", label="linear")
        axis.set(title=name, ylabel="ms")
        axis.legend()
    figure.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
