"""The speed/accuracy trade of rendering, measured against a ground truth that is not the renderer.

    python examples/benchmarks/speed_accuracy.py [--size 128] [--repeats 3] [--csv out/speed_accuracy.csv]
                                      [--plot docs/speed_accuracy.png]

Ground truth: the exact sphere (ray-sphere intersection, :func:`torchphong.sphere_gbuffer`)
shaded in float64 at 8 x 8 samples per pixel and box-filtered, so silhouette pixels carry
their true coverage. Interior pixels are those that both the sphere and the tessellated
mesh cover wholly (where the error is the shading's); silhouette pixels are the rest that
either touches (where the tessellation's outline shows). The sweep: shading mode x icosphere subdivisions 1-6 x dtype x samples per
pixel (1, 4, 16) x shininess (8, 64, 512), one point light. For each point: max and mean
absolute error over the interior and the silhouette, PSNR (kornia) over the image, and the
median time per frame. Prints a summary, the Pareto front (interior max error vs time, at
shininess 64) and a guide; writes every row to ``--csv``, and the plot when matplotlib is
installed.

Eager, as interactive calls run by default: run as a script, it sets
``TORCHPHONG_COMPILE=0`` (unless the environment sets it), so the sweep's hundreds of
configurations are not each compiled.
"""

from __future__ import annotations

import argparse
import os
import csv
import sys
from pathlib import Path

import kornia
import torch

import torchphong as tp

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _timing
from _timing import median_seconds  # noqa: E402

MODES = ("flat", "gouraud", "phong")
DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32, "float64": torch.float64}
LIGHTS = [{"type": "point", "position": [2, 2, 3], "color": 1, "attenuation": [1, 0, 0]}]
TRUTH_SAMPLES = 8  # per side: 64 samples per pixel


def material(shininess: float) -> dict:
    return {"kd": [0.8, 0.3, 0.2], "ks": 0.5, "shininess": shininess}


def ground_truth(size: int, shininess: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The exact sphere's image ``(1, 3, S, S)`` (float64, 64 samples per pixel) and its coverage ``(1, 1, S, S)``."""
    fine = size * TRUTH_SAMPLES
    gbuffer = tp.sphere_gbuffer(height=fine, width=fine, kd=(0.8, 0.3, 0.2), ks=(0.5,) * 3, shininess=shininess)
    image = tp.relight(gbuffer, tp.load_lights(LIGHTS))
    pool = torch.nn.functional.avg_pool2d
    return pool(image, TRUTH_SAMPLES), pool(gbuffer.mask, TRUTH_SAMPLES)


def mesh_coverage(size: int, subdivisions: int) -> torch.Tensor:
    """The icosphere's coverage of each pixel ``(1, 1, S, S)`` (64 samples per pixel)."""
    from torchphong.mesh import MeshBatch
    from torchphong.renderer import rasterize_meshes

    case = scene(size * TRUTH_SAMPLES, subdivisions, 1.0)
    fragments = rasterize_meshes(MeshBatch.pack([case.meshes]), case.camera, case.height, case.width)
    return torch.nn.functional.avg_pool2d(fragments.mask.double(), TRUTH_SAMPLES)


def scene(size: int, subdivisions: int, shininess: float) -> tp.Scene:
    return tp.load_scene({"image": {"width": size, "height": size}, "lights": LIGHTS,
                          "meshes": [{"primitive": "icosphere", "subdivisions": subdivisions,
                                      "material": material(shininess)}]})


def pareto(rows: list[dict], error: str = "interior_max") -> list[dict]:
    """The rows no other row beats on both time and ``error``, fastest first."""
    front, best = [], float("inf")
    for row in sorted(rows, key=lambda r: (r["seconds"], r[error])):
        if row[error] < best:
            front.append(row)
            best = row[error]
    return front


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--subdivisions", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    parser.add_argument("--dtypes", nargs="+", default=list(DTYPES), choices=list(DTYPES))
    parser.add_argument("--samples", type=int, nargs="+", default=[1, 4, 16])
    parser.add_argument("--shininess", type=float, nargs="+", default=[8.0, 64.0, 512.0])
    parser.add_argument("--csv", default=None)
    parser.add_argument("--plot", default=None)
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/speed_accuracy.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    truths = {s: ground_truth(args.size, s) for s in args.shininess}
    coverages = {d: mesh_coverage(args.size, d) for d in args.subdivisions}
    rows = []
    for mode in MODES:
        for subdivisions in args.subdivisions:
            for dtype_name in args.dtypes:
                for samples in args.samples:
                    seconds = None
                    for shininess in args.shininess:
                        truth, coverage = truths[shininess]
                        case = scene(args.size, subdivisions, shininess)
                        options = dict(shading=mode, dtype=DTYPES[dtype_name], samples_per_pixel=samples)
                        with torch.inference_mode():
                            image = tp.render(case, **options).double()
                            if seconds is None:  # shininess does not change the work
                                seconds = median_seconds(lambda: tp.render(case, **options), args.repeats)
                        error = (image - truth).abs().amax(dim=1, keepdim=True)
                        # Interior: covered wholly by the sphere and by the mesh (shading error);
                        # silhouette: the rest either touches (where geometry error shows).
                        mesh = coverages[subdivisions]
                        interior = (coverage == 1) & (mesh == 1)
                        silhouette = ((coverage > 0) | (mesh > 0)) & ~interior
                        psnr = kornia.metrics.psnr(image.clamp(0, 1), truth.clamp(0, 1), 1.0).item()
                        rows.append({"mode": mode, "subdivisions": subdivisions, "dtype": dtype_name,
                                     "samples": samples, "shininess": shininess, "seconds": seconds,
                                     "interior_max": error[interior].max().item(),
                                     "interior_mean": error[interior].mean().item(),
                                     "silhouette_max": error[silhouette].max().item(),
                                     "silhouette_mean": error[silhouette].mean().item(), "psnr": psnr})
    if args.csv:
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)

    def line(r: dict) -> str:
        return (f"| {r['mode']} | {r['subdivisions']} | {r['dtype']} | {r['samples']} | {r['seconds'] * 1e3:.1f} | "
                f"{r['interior_max']:.2e} | {r['interior_mean']:.2e} | {r['silhouette_mean']:.2e} | {r['psnr']:.1f} |")

    header = ("| mode | subdiv | dtype | spp | ms/frame | interior max | interior mean | silhouette mean | PSNR dB |\n"
              "|---|---|---|---|---|---|---|---|---|")
    middle = sorted(args.shininess)[len(args.shininess) // 2]
    print(f"\n{args.size}x{args.size}, shininess {middle:g}, float32, 1 sample per pixel:\n\n{header}")
    for r in rows:
        if r["shininess"] == middle and r["dtype"] == "float32" and r["samples"] == 1:
            print(line(r))
    at_middle = [r for r in rows if r["shininess"] == middle]
    print(f"\nPareto front (interior max error vs time, shininess {middle:g}, every dtype and spp):\n\n{header}")
    for r in pareto(at_middle):
        print(line(r))
    print("\nGuide (float32, 1 sample per pixel): the cheapest configuration of each mode that reaches each bound")
    print("on the interior max error, per shininess:\n")
    print("| shininess | bound | flat | gouraud | phong |")
    print("|---|---|---|---|---|")
    for shininess in args.shininess:
        for bound in (3e-2, 1e-2, 3e-3):
            cells = []
            for mode in MODES:
                ok = [r for r in rows if r["mode"] == mode and r["shininess"] == shininess and r["dtype"] == "float32"
                      and r["samples"] == 1 and r["interior_max"] <= bound]
                best = min(ok, key=lambda r: r["seconds"], default=None)
                cells.append("not reached" if best is None else f"subdiv {best['subdivisions']}, "
                                                                 f"{best['seconds'] * 1e3:.0f} ms")
            print(f"| {shininess:g} | {bound:g} | " + " | ".join(cells) + " |")
    if args.plot:
        plot(at_middle, args.plot, middle)
    return rows


def plot(rows: list[dict], path: str, shininess: float) -> None:
    """Error vs time per mode, the Pareto front drawn through it (needs matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:
        print("(matplotlib is not installed: no plot)")
        return
    figure, axes = plt.subplots(figsize=(7, 4.5))
    for mode, marker in zip(MODES, "os^"):
        chosen = [r for r in rows if r["mode"] == mode]
        axes.scatter([r["seconds"] * 1e3 for r in chosen], [r["interior_max"] for r in chosen], marker=marker,
                     label=mode, alpha=0.6)
    front = pareto(rows)
    axes.plot([r["seconds"] * 1e3 for r in front], [r["interior_max"] for r in front], "k--", label="Pareto front")
    axes.set(xscale="log", yscale="log", xlabel="ms per frame", ylabel="interior max abs error",
             title=f"Speed vs accuracy, shininess {shininess:g} (every dtype and samples per pixel)")
    # Plain numbers at 1-2-5 steps: the log axis's own labels overlap over a decade or two.
    times = [r["seconds"] * 1e3 for r in rows]
    axes.set_xticks([t for t in (1, 2, 5, 10, 20, 50, 100, 200, 500) if min(times) <= t <= max(times)])
    axes.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    axes.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    axes.legend()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110, bbox_inches="tight")
    print(f"wrote {path}")


if __name__ == "__main__":
    os.environ.setdefault("TORCHPHONG_COMPILE", "0")  # the default path of interactive calls
    main()
