"""The multi-view fit in torchphong and in PyTorch3D: lines of code, time per step, convergence.

    python examples/benchmarks/benchmark_multiview.py [--views 6] [--size 96] [--steps 10]
        [--fit-views 3] [--fit-size 48] [--fit-steps 60]

Runs ``examples/fit_multiview.py`` and ``examples/fit_multiview_pytorch3d.py`` (where
PyTorch3D is installed), each in a fresh process: ``--steps`` steps at ``--views`` views
of ``--size`` squared for the time per step and the peak memory, then a fit of
``--fit-steps`` steps at the smaller ``--fit-views`` / ``--fit-size`` for the convergence
(PyTorch3D's soft rasterizer is too slow on a CPU for the full fit). Lines of code are
the script's lines that are neither blank, comments nor docstrings; the task both scripts
share (examples/_multiview.py: views, truth, start, optimiser, report) counts for neither.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = {"torchphong": ROOT / "examples" / "fit_multiview.py",
           "PyTorch3D": ROOT / "examples" / "fit_multiview_pytorch3d.py"}
RUN = """
import json, runpy, sys
result = runpy.run_path(sys.argv[1])["main"](sys.argv[2:])
print(json.dumps({key: result[key] for key in ("mse", "iou", "seconds_per_step", "peak_mb")}))
"""


def code_lines(path: Path) -> int:
    """Lines of ``path`` that are code: not blank, not a comment, not in a docstring."""
    tree = ast.parse(path.read_text())
    docstrings = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) \
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
            docstrings.update(range(body[0].lineno, body[0].end_lineno + 1))
    return sum(1 for number, line in enumerate(path.read_text().splitlines(), 1)
               if line.strip() and not line.strip().startswith("#") and number not in docstrings)


def run(script: Path, views: int, size: int, steps: int) -> dict:
    """The fit's result in a fresh process (its own peak memory)."""
    done = subprocess.run([sys.executable, "-c", RUN, str(script), "--views", str(views), "--size", str(size),
                           "--steps", str(steps)], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--fit-views", type=int, default=3)
    parser.add_argument("--fit-size", type=int, default=48)
    parser.add_argument("--fit-steps", type=int, default=60)
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/benchmark_multiview.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    print(f"\nTime per step (forward and backward, {args.views} views of {args.size}x{args.size}, mean of "
          f"{args.steps} steps) and silhouette IoU after {args.fit_steps} steps at {args.fit_views} views of "
          f"{args.fit_size}x{args.fit_size}, each in a fresh process:\n")
    print("| library | lines of code | ms a step | peak memory MB | image MSE | silhouette IoU |")
    print("|---|---|---|---|---|---|")
    for name, script in SCRIPTS.items():
        if name == "PyTorch3D" and importlib.util.find_spec("pytorch3d") is None:
            print(f"| {name} | {code_lines(script)} | not installed | | | |")
            continue
        timed = run(script, args.views, args.size, args.steps)
        fitted = run(script, args.fit_views, args.fit_size, args.fit_steps)
        (mse_before, mse_after), (iou_before, iou_after) = fitted["mse"], fitted["iou"]
        print(f"| {name} | {code_lines(script)} | {timed['seconds_per_step'] * 1e3:.0f} | {timed['peak_mb']:.0f} | "
              f"{mse_before:.4f} -> {mse_after:.5f} | {iou_before:.3f} -> {iou_after:.3f} |")


if __name__ == "__main__":
    main()
