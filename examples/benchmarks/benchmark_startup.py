"""Start-up cost: ``import torchphong`` against ``import torch``, and a one-frame
``torchphong render`` of the default scene against ``python -c "import torch, trimesh"``.

    python examples/benchmarks/benchmark_startup.py [--rounds 5]

Each command runs in a fresh process, the four alternated round by round so that they
share the machine's slow and fast spells; the table gives medians of wall time and the
ratios of medians. It also checks which heavy modules ``import torchphong`` leaves out.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: Modules that ``import torchphong`` must not import (a call that needs one imports it).
DEFERRED = ("torch._dynamo", "torch._inductor", "trimesh", "kornia", "onnxruntime", "onnx", "OpenEXR", "ray", "sympy")
#: The targets: ``import torchphong`` within 1.2x of ``import torch``, the render within 1.5x
#: of importing torch and trimesh.
IMPORT_TARGET, RENDER_TARGET = 1.2, 1.5


def commands(image: Path) -> dict[str, list[str]]:
    python = sys.executable
    return {
        "import torch": [python, "-c", "import torch"],
        "import torchphong": [python, "-c", "import torchphong"],
        "import torch, trimesh": [python, "-c", "import torch, trimesh"],
        "torchphong render examples/scene.json": [python, "-m", "torchphong", "render",
                                                  str(ROOT / "examples" / "scene.json"), "-o", str(image)],
    }


def wall_seconds(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def deferred_modules_imported() -> list[str]:
    """The modules of :data:`DEFERRED` that a fresh ``import torchphong`` imports."""
    probe = f"import sys, torchphong; print(' '.join(m for m in {DEFERRED!r} if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True, cwd=ROOT)
    return result.stdout.split()


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds of the four commands")
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/benchmark_startup.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    with tempfile.TemporaryDirectory() as folder:
        runs = commands(Path(folder) / "demo.png")
        times: dict[str, list[float]] = {name: [] for name in runs}
        for _ in range(args.rounds):
            for name, command in runs.items():
                times[name].append(wall_seconds(command))
    medians = {name: statistics.median(values) for name, values in times.items()}
    import_ratio = medians["import torchphong"] / medians["import torch"]
    render_ratio = medians["torchphong render examples/scene.json"] / medians["import torch, trimesh"]
    print(f"\nwall seconds of a fresh process, medians of {args.rounds} alternating rounds\n")
    print("| command | median s | all runs s |")
    print("|---|---|---|")
    for name, values in times.items():
        print(f"| `{name}` | {medians[name]:.2f} | {', '.join(f'{v:.2f}' for v in values)} |")
    print()
    print("| ratio | measured | target |")
    print("|---|---|---|")
    print(f"| `import torchphong` / `import torch` | {import_ratio:.2f}x | at most {IMPORT_TARGET}x |")
    print(f"| `torchphong render` / `import torch, trimesh` | {render_ratio:.2f}x | at most {RENDER_TARGET}x |")
    imported = deferred_modules_imported()
    print(f"\nimported by `import torchphong` among {', '.join(DEFERRED)}: {', '.join(imported) or 'none'}")
    return {"import": import_ratio, "render": render_ratio}


if __name__ == "__main__":
    main()
