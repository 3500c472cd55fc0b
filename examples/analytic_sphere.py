"""Write the exact G-buffer of a shiny sphere (ray-sphere intersection at pixel centres).

    python examples/analytic_sphere.py -o out/demo.npz [--size 256]

`make demo` relights it with examples/demo_lights.json into out/demo.png.
"""

from __future__ import annotations

import argparse

import torchphong as tp


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", required=True, help="G-buffer .npz to write")
    parser.add_argument("--size", type=int, default=256, help="image height and width (default 256)")
    args = parser.parse_args(argv)
    gbuffer = tp.sphere_gbuffer(
        height=args.size, width=args.size, ka=(0.2, 0.2, 0.2), kd=(0.8, 0.3, 0.2), ks=(0.6, 0.6, 0.6),
        shininess=48.0,
    )
    gbuffer.save(args.output)


if __name__ == "__main__":
    main()
