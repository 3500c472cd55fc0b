"""The gallery's pictures: each asset's scene in the three shading modes, and the
hard-edged gem with each source of vertex normals.

    python examples/gallery/figures.py [--out docs]

Writes one picture per column of the gallery's two tables, which label them:
``gallery-{flat,gouraud,phong}.png`` (a row per scene, in that shading mode) and
``gallery-normals-{auto,average,file}.png`` (the gem, Phong, with that source of normals).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import kornia
import torch

import torchphong as tp
from torchphong.image_io import srgb8

HERE = Path(__file__).resolve().parent
SCENES = ("barrel", "truck", "scan", "gem")
MODES = ("flat", "gouraud", "phong")
NORMALS = ("auto", "average", "file")


def with_normals(source: str) -> tp.Scene:
    """The gem's scene with ``vertex_normals`` set to ``source``."""
    document = json.loads((HERE / "gem.json").read_text())
    document["meshes"][0]["vertex_normals"] = source
    return tp.scene.parse_scene(document, base=HERE)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs"))
    args = parser.parse_args(argv)
    os.environ.setdefault("TORCHPHONG_COMPILE", "0")  # fifteen small frames: compiling would cost more
    args.out.mkdir(parents=True, exist_ok=True)
    scenes = [tp.load_scene(HERE / f"{name}.json") for name in SCENES]
    for mode in MODES:
        column = [srgb8(tp.render(scene, shading=mode)[0]) for scene in scenes]
        kornia.io.write_image(args.out / f"gallery-{mode}.png", torch.cat(column, dim=1))
    for source in NORMALS:
        kornia.io.write_image(args.out / f"gallery-normals-{source}.png", srgb8(tp.render(with_normals(source))[0]))


if __name__ == "__main__":
    main()
