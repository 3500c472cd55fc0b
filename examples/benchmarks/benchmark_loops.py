"""Loops of calls that say nothing of what is coming: ``tp.render`` and ``tp.relight`` called
frame after frame, as a user's own loop calls them, by default (compiled in the background
once the calls have done enough work) against eager and ``TORCHPHONG_COMPILE=1``.

    python examples/benchmarks/benchmark_loops.py [--seconds 60] [--size 512] [--subdivisions 5]

Each loop runs in fresh processes, in this order: ``TORCHPHONG_COMPILE=1`` (its first call
compiles; then ``--baseline`` seconds of calls), the default for ``--seconds``,
``TORCHPHONG_COMPILE=0`` for ``--baseline`` seconds, and ``TORCHPHONG_COMPILE=1`` again
(the compiled time is the median of both runs' calls after their first). inductor's cache is the machine's own,
as a user's later sessions find it (the compiled process has just filled it). The render
loop draws an icosphere of ``--subdivisions`` (20,480 faces at 5) at ``--size`` squared,
Phong, one point light; the relight loop shades a sphere's G-buffer of that size under 4
point lights. "Ready" is the start of the first tenth of the default run whose median call
is within 1.3x of the compiled one's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

MEASURE = """
import json, statistics, sys, time, warnings
import torch, trimesh
import torchphong as tp
from torchphong.camera import Camera
from torchphong.mesh import Mesh, MeshBatch
from torchphong.renderer import Renderer

loop, seconds, size, subdivisions = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
after_first = sys.argv[5] == "1"  # the seconds count from the end of the first call
if loop == "render":
    mesh = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=subdivisions))
    meshes = MeshBatch.pack([[(mesh, {"kd": [0.8, 0.3, 0.2], "ks": 0.5, "shininess": 32.0})]])
    meshes = meshes.to(dtype=torch.float32)
    camera = Camera.look_at([0, 0, 3], [0, 0, 0], [0, 1, 0], aspect=1.0)
    renderer = Renderer(tp.load_lights([{"type": "point", "position": [2, 2, 3], "color": 1}]))
    call = lambda: renderer(meshes, camera, size, size)
else:
    frame = tp.sphere_gbuffer(height=size, width=size, ka=(0.1,) * 3, kd=(0.7, 0.4, 0.3), ks=(0.5,) * 3,
                              shininess=20.0, dtype=torch.float32)
    lights = tp.load_lights([{"type": "point", "position": [3 * i - 4.5, 2, 3], "color": 0.5} for i in range(4)])
    call = lambda: tp.relight(frame, lights)
calls, start = [], time.perf_counter()
with torch.inference_mode(), warnings.catch_warnings():
    warnings.simplefilter("ignore")  # the CompileNotice: what it says is this benchmark's subject
    while len(calls) < 3 or time.perf_counter() - start - (calls[0][1] if after_first else 0) < seconds:
        begin = time.perf_counter()
        call()
        calls.append((begin - start, time.perf_counter() - begin))
print(json.dumps(calls))
"""


def run(loop: str, setting: str | None, seconds: float, size: int, subdivisions: int) -> list[tuple[float, float]]:
    """``(start, duration)`` of every call of a fresh process's loop, in seconds (at least 3
    calls; with ``TORCHPHONG_COMPILE=1``, ``seconds`` after the first, which compiles)."""
    env = dict(os.environ)
    env.pop("TORCHPHONG_COMPILE", None)
    if setting is not None:
        env["TORCHPHONG_COMPILE"] = setting
    done = subprocess.run([sys.executable, "-c", MEASURE, loop, str(seconds), str(size), str(subdivisions),
                           "1" if setting == "1" else "0"],
                          capture_output=True, text=True, check=True, env=env)
    return json.loads(done.stdout.splitlines()[-1])


def median(values: list[float]) -> float:
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2


def ready_after(calls: list[tuple[float, float]], compiled: float, seconds: float) -> float | None:
    """The start of the first tenth of the run whose median call is within 1.3x of ``compiled``."""
    tenth = seconds / 10
    for k in range(10):
        durations = [d for t, d in calls if k * tenth <= t < (k + 1) * tenth]
        if durations and median(durations) <= 1.3 * compiled:
            return k * tenth
    return None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="of the default run")
    parser.add_argument("--baseline", type=float, default=10.0, help="of the compiled and eager runs")
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--subdivisions", type=int, default=5)
    parser.add_argument("--no-compile", action="store_true",
                        help="no TORCHPHONG_COMPILE=1 run: ready against the eager calls (a quick check)")
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/benchmark_loops.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    print(f"\n{args.size}x{args.size}, torch's default threads; ms per call (medians), seconds from the "
          "loop's start:\n")
    print("| loop | eager | `TORCHPHONG_COMPILE=1` (its first call) | default: ready after | default, from then on "
          "| default, its last tenth | default, longest call |")
    print("|---|---|---|---|---|---|---|")
    for loop in ("render", "relight"):
        compiled_calls = None if args.no_compile else run(loop, "1", args.baseline, args.size, args.subdivisions)
        default = run(loop, None, args.seconds, args.size, args.subdivisions)
        eager = median([d for _, d in run(loop, "0", args.baseline, args.size, args.subdivisions)])
        if compiled_calls is not None:  # again after the default run: a shared machine's speed drifts
            compiled_calls += run(loop, "1", args.baseline, args.size, args.subdivisions)[1:]
        compiled = eager if compiled_calls is None else median([d for _, d in compiled_calls[1:]])
        ready = ready_after(default, compiled, args.seconds)
        after = [d for t, d in default if ready is not None and t >= ready]
        last = [d for t, d in default if t >= 0.9 * args.seconds] or [d for _, d in default[-3:]]
        name = f"`tp.render`, {20 * 4 ** args.subdivisions} faces" if loop == "render" else "`tp.relight`, 4 lights"
        first = "-" if compiled_calls is None else f"{compiled * 1e3:.1f} ({compiled_calls[0][1]:.1f} s)"
        print(f"| {name} | {eager * 1e3:.1f} | {first} | "
              + (f"{ready:.0f} s | {median(after) * 1e3:.1f}" if after else "not within the run | -")
              + f" | {median(last) * 1e3:.1f}"
              + f" | {max(d for _, d in default):.2f} s |")


if __name__ == "__main__":
    main()
