"""Every measurement of the speed/accuracy study, one script after another.

    python examples/benchmark.py [--quick] [--only NAME ...] [--list]

Runs each script below in a fresh process (so that no run inherits another's compiled
code, threads or memory high-water mark), with the arguments that made the output pasted
in the README; each prints the command that produced it first. ``--quick`` runs them all
at a tiny size instead (what the CI smoke tests run; no number of it means anything), and
``--list`` prints the commands without running them. The accuracy sweep and the render
table (fresh processes, compilation and Mesa) take most of a full run.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent

#: ``script: (the README's arguments, a tiny run's)``, in the README's order.
RUNS: dict[str, tuple[list[str], list[str]]] = {
    # The shading stage: default path, eager fallback and the C loop; what the scene requires.
    "benchmark_relight": (["--repeats", "7"], ["--size", "16", "--repeats", "1", "--no-compile"]),
    # The specular power's exact fast paths and approximations.
    "benchmark_specular": (["--lights", "4", "16", "--repeats", "9"],
                           ["--size", "16", "--repeats", "1", "--no-onnx", "--no-compile"]),
    # The render against Mesa llvmpipe (warm and with its set-up) and a brute-force bound.
    "benchmark_render": (["--sizes", "128", "256", "1024", "--batches", "1", "8", "--repeats", "9"],
                         ["--sizes", "16", "--batches", "1", "--faces", "1280", "--repeats", "1"]),
    # The exported stage in onnxruntime against the C loop.
    "benchmark_onnx": (["--sizes", "512", "--lights", "1", "4", "16", "--repeats", "7"],
                       ["--sizes", "16", "--lights", "1", "--repeats", "1", "--no-compile", "--no-graphs"]),
    # Error against the analytic sphere vs time: modes, tessellation, dtypes, samples, shininess.
    "speed_accuracy": (["--csv", "out/speed_accuracy.csv", "--plot", "docs/speed_accuracy.png"],
                       ["--size", "16", "--repeats", "1", "--subdivisions", "1", "2", "--dtypes", "float32",
                        "--samples", "1", "4", "--shininess", "8"]),
    # Time against pixels, lights and faces.
    "scaling": (["--plot", "docs/scaling.png"],
                ["--repeats", "1", "--sizes", "16", "32", "--lights", "1", "2", "--subdivisions", "1", "2"]),
    # Peak memory of a 4096x4096 render and of relighting 64 frames of 1024x1024.
    "memory_bounds": ([], ["--render-size", "32", "--frames", "3", "--frame-size", "16", "--batch-sizes", "1", "2",
                           "--workers", "0", "1"]),
    # The worst error over the lattice of extreme inputs, per dtype.
    "extreme_grid": ([], ["--coarse"]),
}


def command(name: str, *, quick: bool) -> list[str]:
    """The command line of run ``name``: ``python examples/NAME.py ARGS``."""
    full, tiny = RUNS[name]
    return [sys.executable, str(EXAMPLES / f"{name}.py"), *(tiny if quick else full)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="every run at a tiny size (a smoke test)")
    parser.add_argument("--only", nargs="+", choices=list(RUNS), default=list(RUNS), metavar="NAME",
                        help="these runs only: " + ", ".join(RUNS))
    parser.add_argument("--list", action="store_true", help="print the commands, run nothing")
    args = parser.parse_args(argv)
    for name in args.only:
        line = command(name, quick=args.quick)
        if args.list:
            print(" ".join(["python", f"examples/{name}.py", *line[2:]]))
            continue
        sys.stdout.flush()  # ours before the child's
        subprocess.run(line, check=True, cwd=EXAMPLES.parent)
        print(flush=True)


if __name__ == "__main__":
    main()
