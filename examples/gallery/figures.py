"""The gallery's pictures: each asset's scene in the three shading modes, and the
hard-edged gem with each source of vertex normals.

    python examples/gallery/figures.py [--out docs]

Writes ``gallery.png`` (a row per scene: flat | Gouraud | Phong) and
``gallery-normals.png`` (the gem, Phong: "auto" | "average" | "file").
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
    rows = []
    for name in SCENES:
        scene = tp.load_scene(HERE / f"{name}.json")
        rows.append(torch.cat([srgb8(tp.render(scene, shading=mode)[0]) for mode in ("flat", "gouraud", "phong")],
                              dim=2))
    kornia.io.write_image(args.out / "gallery.png", torch.cat(rows, dim=1))
    normals = [srgb8(tp.render(with_normals(source))[0]) for source in ("auto", "average", "file")]
    kornia.io.write_image(args.out / "gallery-normals.png", torch.cat(normals, dim=2))


if __name__ == "__main__":
    main()
