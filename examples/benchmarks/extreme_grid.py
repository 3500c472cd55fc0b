"""The measured worst error of the shading maths over the grid of extreme inputs, per dtype.

    python examples/benchmarks/extreme_grid.py [--coarse]

The grid is the one ``tests/test_extremes.py`` samples at random, here taken whole on a
fixed lattice: every light kind and convention, light distance 1e-6 to 1e6, incidence from
head-on through grazing to behind the surface, normals of length 0 and 1e-3 to 1e3,
shininess 0 to 1e6. Each case is measured by ``tests/extreme_cases.py`` (torchphong with
and without gradients against the float64 reference of docs/lighting.md on the same
inputs). ``--coarse`` takes a small lattice (the CI smoke test).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository, for tests.extreme_cases
from tests.extreme_cases import BOUNDS, CONVENTIONS, DTYPES, KINDS, Case, measure  # noqa: E402

FULL = {
    "distance": [1e-6, 1e-3, 1.0, 1e3, 1e6],
    "incidence": [0.0, 45.0, 89.0, 89.99, 90.0, 135.0],
    "normal_scale": [0.0, 1e-3, 1.0, 1e3],
    "eye_angle": [0.0, 60.0],
    "shininess": [0.0, 0.5, 1.0, 8.0, 64.0, 512.0, 1e4, 1e6],
}
COARSE = {"distance": [1e-6, 1e6], "incidence": [45.0, 89.99], "normal_scale": [0.0, 1.0], "eye_angle": [30.0],
          "shininess": [0.0, 1e6]}


def cases(lattice: dict) -> list[Case]:
    out = []
    for dtype, kind, convention in itertools.product(DTYPES, KINDS, CONVENTIONS):
        distances = [1.0] if kind == "directional" else lattice["distance"]
        for values in itertools.product(distances, *(lattice[k] for k in list(lattice)[1:])):
            out.append(Case(dtype, kind, convention, *values))
    return out


def main(argv: list[str] | None = None) -> dict:
    """Print the table; return ``(case, measured)`` pairs by dtype."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--coarse", action="store_true")
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/extreme_grid.py" + (" --coarse" if args.coarse else ""))
    lattice = COARSE if args.coarse else FULL
    print(" x ".join(f"{name} {values}" for name, values in lattice.items()) + ", every kind and convention\n")
    start = time.perf_counter()
    rows = {dtype: [] for dtype in DTYPES}
    for case in cases(lattice):
        measured = measure(case)
        if measured is not None:
            rows[case.dtype].append((case, measured))
    print("| dtype | cases | worst error / bound | worst abs. error (per unit S) | worst rel. error (> 1e-3 S) "
          "| fast vs safe / bound | finite outputs | finite gradients | worst case (kind, distance, incidence, "
          "normal length, shininess) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for dtype, pairs in rows.items():
        measured = [m for _, m in pairs]
        held = [m for m in measured if m.holds_the_answer]
        finite = sum(m.outputs_finite for m in held)
        grads = sum(m.gradients_finite and m.background_gradients_zero for m in measured)
        worst, _ = max(((c, m) for c, m in pairs if m.holds_the_answer), key=lambda pair: pair[1].bound_used)
        print(f"| {str(dtype).removeprefix('torch.')} | {len(measured)} | {max(m.bound_used for m in held):.2g} "
              f"| {max(m.absolute_error for m in held):.1e} | {max(m.relative_error for m in held):.1e} "
              f"| {max(m.fast_bound_used for m in held):.2g} | {finite} of {len(held)} | {grads} of {len(measured)} "
              f"| {worst.kind}, {worst.distance:g}, {worst.incidence:g}, {worst.normal_scale:g}, {worst.shininess:g} |")
    print("\nbounds (relative, absolute per unit S): "
          + ", ".join(f"{str(d).removeprefix('torch.')} {r:g}, {a:g}" for d, (r, a) in BOUNDS.items())
          + f"; {time.perf_counter() - start:.0f} s")
    return rows


if __name__ == "__main__":
    main()
