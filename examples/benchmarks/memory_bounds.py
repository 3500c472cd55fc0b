"""Peak memory of the two big jobs, each in a fresh process, and the settings that bound it.

    python examples/benchmarks/memory_bounds.py [--render-size 4096] [--frames 64] [--frame-size 1024]

1. ``render`` of an icosphere (20k faces) at ``--render-size`` squared, Phong shading.
   Bounded by the rasterizer's ``chunk_pixels`` (candidates in flight) and the eager
   shading's ``tile_pixels``; what remains is the G-buffer and image of the frame.
2. ``torchphong relight`` of ``--frames`` G-buffers of ``--frame-size`` squared (links to
   one file), 4 point lights, PNG output. Bounded by ``--batch-size`` frames in memory at
   once and ``--tile-pixels``, whatever the number of frames; with ``--workers`` reading,
   by ``2 * workers + 1`` batches (the largest worker's peak is given beside the main one).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

#: Peak resident memory of this process in MB: the kernel's high-water mark (VmHWM), which
#: starts afresh at exec; ru_maxrss would carry over the spawning process's peak.
PEAK = """
def peak_mb():
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmHWM")) / 1024
"""

RENDER = PEAK + """
import json, resource, sys, time, torch, torchphong as tp
size = int(sys.argv[1])
scene = tp.load_scene({"image": {"width": size, "height": size},
                       "meshes": [{"primitive": "icosphere", "subdivisions": 5, "material": {"kd": 0.8, "ks": 0.5}}],
                       "lights": [{"type": "point", "position": [2, 2, 3], "color": 1}]})
before = peak_mb()
start = time.perf_counter()
with torch.inference_mode():
    image = tp.render(scene)
print(json.dumps({"seconds": time.perf_counter() - start, "before_mb": before, "peak_mb": peak_mb()}))
"""

RELIGHT = PEAK + """
import json, resource, sys, time, torch, torchphong as tp
from torchphong.relight_job import run_relight
folder, frames, batch, workers = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
from pathlib import Path
inputs = [Path(folder) / f"frame{i:03d}.npz" for i in range(frames)]
lights = [{"type": "point", "position": [3 * (i % 4) - 4.5, 2.0, 3.0], "color": 0.5} for i in range(4)]
before = peak_mb()
start = time.perf_counter()
run_relight(inputs, [tp.load_lights(lights)], Path(folder) / "out", fmt="png", batch_size=batch, progress=False,
            workers=workers)
# The readers are forked: their peak counts the pages they share with this process.
print(json.dumps({"seconds": time.perf_counter() - start, "before_mb": before, "peak_mb": peak_mb(),
                  "worker_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def run(code: str, *args: object) -> dict:
    done = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--render-size", type=int, default=4096)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--frame-size", type=int, default=1024)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    args = parser.parse_args(argv)
    import torchphong as tp

    print("$ python examples/benchmarks/memory_bounds.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    print("\n| job | seconds | peak RSS MB | of which before the job | largest reader process MB (shared pages too) |")
    print("|---|---|---|---|---|")
    r = run(RENDER, args.render_size)
    print(f"| render {args.render_size}x{args.render_size}, 20k faces | {r['seconds']:.1f} | {r['peak_mb']:.0f} | "
          f"{r['before_mb']:.0f} | - |")
    with tempfile.TemporaryDirectory() as folder:
        first = Path(folder) / "frame000.npz"
        tp.sphere_gbuffer(height=args.frame_size, width=args.frame_size, ka=(0.2,) * 3, kd=(0.8, 0.3, 0.2),
                          ks=(0.6,) * 3, shininess=32.0).save(first)
        for i in range(1, args.frames):
            (Path(folder) / f"frame{i:03d}.npz").symlink_to(first)
        for batch in args.batch_sizes:
            for workers in args.workers:
                r = run(RELIGHT, folder, args.frames, batch, workers)
                reader = f"{r['worker_mb']:.0f}" if workers else "-"
                print(f"| relight {args.frames} x {args.frame_size}x{args.frame_size}, batch {batch}, workers "
                      f"{workers} | {r['seconds']:.1f} | {r['peak_mb']:.0f} | {r['before_mb']:.0f} | {reader} |")
                for png in (Path(folder) / "out").glob("*.png"):
                    png.unlink()


if __name__ == "__main__":
    main()
