"""Relative error of the float32 specular term near the highlight, against float64.

    python examples/benchmarks/specular_precision.py

The inputs are raw float32 vectors (a normal, ``light - p``, ``eye - p``), as a G-buffer
holds them. torchphong normalises them in float32, takes ``1 - r.v`` as half the squared
chord ``|l - r_v|^2 / 2`` against the mirrored eye ``r_v = reflect(v, n)`` (as
``reflection.specular_one_minus_cosine`` does) and evaluates ``exp(alpha * log1p(-u))``;
the textbook evaluation normalises the same way and takes ``pow(max(r.v, 0), alpha)``.
Both are compared with
float64 arithmetic on the same float32 inputs, where the highlight is at least 1e-3 of its
peak. Each shininess gets 200k random configurations.
"""

from __future__ import annotations

import torch

from torchphong._numerics import power_of_cosine, unit, unit_field
from torchphong.reflection import reflect, specular_one_minus_cosine
from torchphong.vectors import Vectors


def highlight_cases(alpha: float, count: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Raw float32 normal, to-light and to-eye vectors (lengths 0.5 to 5), the eye near the mirror."""
    normal = unit_field(torch.randn(1, 3, count, generator=generator, dtype=torch.float64))
    to_light = unit_field(normal + 0.8 * unit_field(torch.randn(1, 3, count, generator=generator, dtype=torch.float64)))
    mirror = reflect(Vectors.of(to_light), Vectors.of(normal)).tensor()
    spread = (8.0 / max(alpha, 1.0)) ** 0.5  # keeps (r.v)^alpha mostly above 1e-3
    to_eye = unit_field(mirror + spread * torch.randn(1, 3, count, generator=generator, dtype=torch.float64))
    lengths = [0.5 + 4.5 * torch.rand(1, 1, count, generator=generator, dtype=torch.float64) for _ in range(3)]
    return tuple((v * length).float() for v, length in zip((normal, to_light, to_eye), lengths))


def main() -> None:
    generator = torch.Generator().manual_seed(0)
    print("$ python examples/benchmarks/specular_precision.py")
    print("\n| shininess | torchphong float32: max rel. error | pow(r.v, alpha) float32: max rel. error |")
    print("|---|---|---|")
    for alpha in (8.0, 64.0, 512.0, 1e4, 1e6):
        raw = highlight_cases(alpha, 200_000, generator)
        n, l, v = (unit(Vectors.of(x)) for x in raw)
        exponent = torch.tensor(alpha)
        ours = power_of_cosine(specular_one_minus_cosine(n, l, reflect(v, n), half_vector=False), exponent).double()
        naive = reflect(l, n).dot(v).clamp(0, 1).pow(exponent).double()
        n64, l64, v64 = (unit(Vectors.of(x.double())) for x in raw)
        exact = reflect(l64, n64).dot(v64).clamp(0, 1).pow(alpha)
        lit = (n64.dot(l64) > 0) & (exact > 1e-3)
        error = lambda x: ((x - exact).abs() / exact)[lit].max().item()  # noqa: E731
        print(f"| {alpha:g} | {error(ours):.1e} | {error(naive):.1e} |")


if __name__ == "__main__":
    main()
