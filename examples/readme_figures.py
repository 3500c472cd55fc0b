"""The README's and the docs' pictures: the default scene in the three shading modes, and its G-buffer.

    python examples/readme_figures.py [--scene examples/scene.json] [--out docs]

Writes ``modes.png`` (flat | Gouraud | Phong) and ``gbuffer.png`` (normals | depth | face id).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import kornia
import torch

import torchphong as tp
from torchphong.image_io import srgb8


def gbuffer_views(gbuffer: tp.GBuffer) -> torch.Tensor:
    """Normals (kornia's normals-to-RGB), depth (near bright) and face ids (hashed colours), ``(3, H, 3W)``."""
    hit = gbuffer.mask[0] > 0
    normals = kornia.color.normals_to_rgb255(gbuffer.normal[:1]).squeeze(0).to(torch.uint8)
    depth = gbuffer.depth[0]
    near, far = depth[hit].min(), depth[hit].max()
    shade = torch.where(hit, 1.0 - 0.8 * (depth - near) / (far - near), 0.0)
    depth_rgb = (shade.expand(3, -1, -1) * 255).round().to(torch.uint8)
    face = gbuffer.face_id[0].clamp(min=0)
    hashed = torch.stack([(face * 2654435761 >> s) % 256 for s in (0, 8, 16)]).squeeze(1).to(torch.uint8)
    face_rgb = torch.where(hit, hashed, torch.zeros_like(hashed))
    normals = torch.where(hit, normals, torch.zeros_like(normals))
    return torch.cat([normals, depth_rgb, face_rgb], dim=2)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="examples/scene.json")
    parser.add_argument("--out", default="docs")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = tp.load_scene(args.scene)
    modes = [srgb8(tp.render(scene, shading=mode)[0]) for mode in ("flat", "gouraud", "phong")]
    kornia.io.write_image(out / "modes.png", torch.cat(modes, dim=2))
    _, gbuffer = tp.render_with_gbuffer(scene)
    kornia.io.write_image(out / "gbuffer.png", gbuffer_views(gbuffer))


if __name__ == "__main__":
    main()
