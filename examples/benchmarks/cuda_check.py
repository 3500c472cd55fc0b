"""The check to run on a GPU: the device-parametrised tests, then render, relight and
antialiasing timings on the GPU against the CPU, in a few minutes.

    python examples/benchmarks/cuda_check.py [--device cuda] [--size 512] [--repeats 10] [--no-tests]

First ``pytest -k cuda`` over the tests (every test that takes the ``device`` fixture, on
CUDA). Then, eagerly (``TORCHPHONG_COMPILE=0``) and with each side synchronised before its
clock stops, the medians of ``--repeats`` calls on ``--device`` and on the CPU, timed in
alternating rounds, and the host syncs per frame (counted by ``HostSyncs``, and as CUDA's sync
debug mode reports them): a hard render of a 20k-face icosphere at
``--size``, a relight of the analytic sphere's G-buffer under 4 point lights at ``--size``,
and an antialiased fitting step (render, loss, backward) of 6 views of a 5k-face sphere
at 96x96. Prints a markdown table for the benchmarks page.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch
import trimesh

import torchphong as tp
from torchphong.host_syncs import HostSyncs

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the examples folder, for _timing
from _timing import interleaved_medians, point_lights  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
LIGHTS = [{"type": "point", "position": [1, 2, 3], "color": 1}]
VIEWS = [[0.0, 0.5, 3.0], [3.0, 0.5, 0.0], [0.0, 0.5, -3.0], [-3.0, 0.5, 0.0], [0.3, 3.0, 0.1], [0.1, -3.0, 0.3]]


def synchronised(run: Callable[[], object], device: str) -> Callable[[], None]:
    """``run`` that returns once the device has finished its work."""
    def call() -> None:
        run()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
    return call


def workloads(device: str, size: int) -> dict[str, Callable[[], object]]:
    """The three timed calls on ``device``."""
    lights = tp.load_lights(LIGHTS).to(device)
    renderer = tp.Renderer(lights).to(device)
    big = tp.load_mesh(trimesh.creation.icosphere(subdivisions=5), material={"kd": 0.8}).to(device)
    one_view = tp.Camera.look_at(torch.tensor([VIEWS[0]], device=device))
    gbuffer = tp.sphere_gbuffer(height=size, width=size).to(device)
    relight_lights = tp.load_lights(point_lights(4)).to(device)
    sphere = tp.load_mesh(trimesh.creation.icosphere(subdivisions=4), material={"kd": 0.8}).to(device)
    vertices = sphere.vertices.clone().requires_grad_(True)
    antialiased = tp.Renderer(lights, antialias=True).to(device)
    views = tp.Camera.look_at(torch.tensor(VIEWS, device=device))

    def step() -> None:
        image = antialiased(sphere.replace(vertices=vertices).extend(len(VIEWS)), views, 96, 96)
        image.square().mean().backward()

    return {f"render, 20480 faces, {size}x{size}": lambda: renderer(big, one_view, size, size),
            f"relight, 4 point lights, {size}x{size}": lambda: tp.relight(gbuffer, relight_lights, compile=False),
            "antialiased step, 6 views of 5120 faces, 96x96": step}


def host_syncs(run: Callable[[], object]) -> int:
    """The operations of one call of ``run`` that wait for the host."""
    with HostSyncs() as syncs:
        run()
    return syncs.total


def cuda_synchronisations(run: Callable[[], object], device: str) -> str:
    """The synchronising calls that torch's CUDA sync debug mode reports in one call of
    ``run``; "-" on another device."""
    if not device.startswith("cuda"):
        return "-"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            run()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    return str(sum("synchroniz" in str(warning.message) for warning in caught))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--no-tests", action="store_true", help="skip the device-parametrised tests")
    args = parser.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"cuda_check: no CUDA device here (torch {torch.__version__})", file=sys.stderr)
        return 2
    os.environ["TORCHPHONG_COMPILE"] = "0"  # read per call: eager on both sides
    print("$ python examples/benchmarks/cuda_check.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    device_name = torch.cuda.get_device_name(args.device) if args.device.startswith("cuda") else "CPU"
    print(f"\n{device_name}; torch {torch.__version__}, Python {platform.python_version()}\n")
    status = 0
    if not args.no_tests:
        started = time.perf_counter()
        tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-k", "cuda", "-p", "no:cacheprovider",
                                str(ROOT / "tests")], cwd=ROOT, capture_output=True, text=True)
        summary = (tests.stdout.strip().splitlines() or ["(no output)"])[-1]
        print(f"Device-parametrised tests (`pytest -k cuda`), {time.perf_counter() - started:.0f} s: {summary}\n")
        status = tests.returncode if tests.returncode != 5 else 0
        if status:
            print(tests.stdout[-4000:], tests.stderr[-2000:], sep="\n")
    here, cpu = workloads(args.device, args.size), workloads("cpu", args.size)
    print(f"Medians of {args.repeats} calls, ms, eager, the {args.device} and CPU sides alternated; host syncs per "
          "call:\n")
    print(f"| call | {args.device} | CPU | CPU / {args.device} | host syncs | synchronisations CUDA reports |")
    print("|---|---|---|---|---|---|")
    for name in here:
        times = interleaved_medians({"device": synchronised(here[name], args.device),
                                     "cpu": synchronised(cpu[name], "cpu")}, args.repeats)
        print(f"| {name} | {1000 * times['device']:.2f} | {1000 * times['cpu']:.2f} | "
              f"{times['cpu'] / times['device']:.1f}x | {host_syncs(here[name])} | "
              f"{cuda_synchronisations(here[name], args.device)} |")
    return status


if __name__ == "__main__":
    sys.exit(main())
