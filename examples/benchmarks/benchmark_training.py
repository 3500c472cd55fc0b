"""The training example's speeds, eager against compiled, and its loss curves.

    python examples/benchmarks/benchmark_training.py [ARGS of examples/train_relighting.py]

Runs ``examples/train_relighting.py`` (its arguments pass through; by default it also
writes ``docs/training.png``) and prints its table.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    print("$ python examples/benchmarks/benchmark_training.py " + " ".join(argv))
    if "--quick" not in argv and "--plot" not in argv:
        argv += ["--plot", str(ROOT / "docs" / "training.png")]
    runpy.run_path(str(ROOT / "examples" / "train_relighting.py"))["main"](argv)


if __name__ == "__main__":
    main()
