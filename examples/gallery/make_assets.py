"""The gallery's assets, one of each kind real files come as, written the way their tools write them.

    python examples/gallery/make_assets.py [--out examples/gallery]

- ``barrel.obj`` + ``barrel.mtl``: OBJ and MTL with a diffuse and a specular texture whose
  file names hold a space, smooth sides and hard rims (``vn`` per corner, split at the rims).
- ``truck.glb``: a glTF scene of several nodes (body, cabin, two wheel nodes showing one
  wheel mesh), three textures.
- ``scan.ply``: a scanned-looking surface: bumpy, dense, open where the scanner saw
  nothing, no normals in the file.
- ``gem.glb``: a hard-edged low-poly model: split vertices, each carrying its face's normal.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image


def stripes(size: int, seed: int) -> Image.Image:
    """A ``size`` squared sRGB image with structure at every scale (bands, rings, noise)."""
    y, x = np.mgrid[0:size, 0:size] / size
    noise = np.random.default_rng(seed).integers(0, 24, (size, size, 1))
    rgb = np.stack([np.sin(12 * x + seed) ** 2, np.cos(9 * y * x + seed) ** 2, (x + y) / 2], axis=-1)
    return Image.fromarray(np.clip(rgb * 220 + noise, 0, 255).astype(np.uint8))


def write_barrel(folder: Path, sections: int = 32) -> None:
    """A textured barrel: planks (diffuse), iron hoops (specular), hard rims."""
    size = 256
    y, x = np.mgrid[0:size, 0:size] / size
    plank = 0.75 + 0.25 * np.sin(2 * np.pi * 12 * x) ** 8
    hoop = (np.abs(y - 0.2) < 0.04) | (np.abs(y - 0.8) < 0.04)
    wood = np.stack([0.55 * plank, 0.33 * plank, 0.16 * plank], axis=-1)
    wood[hoop] = [0.25, 0.25, 0.27]
    Image.fromarray((wood * 255).astype(np.uint8)).save(folder / "barrel wood.png")
    Image.fromarray(np.where(hoop, 230, 25).astype(np.uint8)).save(folder / "barrel shine.png")
    (folder / "barrel.mtl").write_text(
        "newmtl barrel\nKa 1 1 1\nKd 1 1 1\nKs 0.6 0.6 0.6\nNs 40\nillum 2\n"
        "map_Kd -s 1 1 1 barrel wood.png\nmap_Ks barrel shine.png\n")
    angle = np.linspace(0, 2 * np.pi, sections + 1)
    bulge = lambda h: 0.5 + 0.08 * np.cos(h * np.pi / 1.2)  # noqa: E731  radius at height h in [-0.6, 0.6]
    heights = np.linspace(-0.6, 0.6, 9)
    lines = ["# a barrel: planks, hoops, hard rims", "mtllib barrel.mtl"]
    side = [(bulge(h) * np.cos(a), h, bulge(h) * np.sin(a)) for h in heights for a in angle]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in side]
    lines += [f"vt {a / (2 * np.pi):.6f} {(h + 0.6) / 1.2:.6f}" for h in heights for a in angle]
    lines.append("vt 0.5 0.5")  # the lids: plain wood
    lid = len(side) + 1
    slope = 0.08 * np.pi / 1.2 * np.sin(heights * np.pi / 1.2)  # -d(radius)/dh
    for h, s in zip(heights, slope):
        for a in angle:
            n = np.array([np.cos(a), s, np.sin(a)])
            lines.append("vn {:.6f} {:.6f} {:.6f}".format(*(n / np.linalg.norm(n))))
    lines += ["vn 0 1 0", "vn 0 -1 0", "usemtl barrel"]
    ring = sections + 1
    for i in range(len(heights) - 1):
        for j in range(sections):
            a, b, c, d = (1 + i * ring + j, 1 + i * ring + j + 1, 1 + (i + 1) * ring + j + 1, 1 + (i + 1) * ring + j)
            lines.append(f"f {a}/{a}/{a} {d}/{d}/{d} {c}/{c}/{c} {b}/{b}/{b}")
    for cap, (h, normal) in enumerate(((heights[-1], -2), (heights[0], -1))):
        centre = len(side) + 1 + cap
        lines.insert(2 + len(side) + cap, f"v 0 {h:.6f} 0")
        first = 1 + (len(heights) - 1) * ring if cap == 0 else 1
        for j in range(sections):
            a, b = first + j, first + j + 1
            corners = (centre, b, a) if cap == 0 else (centre, a, b)
            lines.append("f " + " ".join(f"{v}/{lid}/{normal}" for v in corners))
    (folder / "barrel.obj").write_text("\n".join(lines) + "\n")


def write_truck(path: Path, texture_size: int) -> None:
    """A delivery truck: body, cabin and two nodes of one wheel mesh, one texture each."""
    def textured(mesh: trimesh.Trimesh, seed: int) -> trimesh.Trimesh:
        uv = (mesh.vertices[:, :2] - mesh.vertices[:, :2].min(0)) / np.ptp(mesh.vertices[:, :2], axis=0)
        material = trimesh.visual.material.PBRMaterial(baseColorTexture=stripes(texture_size, seed))
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
        return mesh

    truck = trimesh.Scene()
    truck.add_geometry(textured(trimesh.creation.box([2.4, 0.8, 1.0]), 1), node_name="body",
                       transform=trimesh.transformations.translation_matrix([0, 0.6, 0]))
    truck.add_geometry(textured(trimesh.creation.box([0.8, 0.7, 1.0]), 2), node_name="cabin",
                       transform=trimesh.transformations.translation_matrix([0.8, 1.35, 0]))
    wheel = textured(trimesh.creation.cylinder(radius=0.3, height=1.1, sections=48), 3)
    for name, x in (("front wheels", 0.8), ("rear wheels", -0.8)):
        truck.add_geometry(wheel, geom_name="wheel", node_name=name,
                           transform=trimesh.transformations.translation_matrix([x, 0.3, 0]))
    truck.export(path)


def write_scan(path: Path) -> None:
    """A bumpy, dense, open surface with no normals: what a scanner gives."""
    sphere = trimesh.creation.icosphere(subdivisions=5)
    v = sphere.vertices
    bumps = 1 + 0.06 * np.sin(7 * v[:, 0]) * np.sin(5 * v[:, 1]) + 0.03 * np.sin(19 * v[:, 2])
    centres = sphere.triangles_center
    seen = (centres[:, 1] > -0.6) & (np.linalg.norm(centres - [0.5, 0.3, 0.7], axis=1) > 0.35)
    scan = trimesh.Trimesh(v * bumps[:, None], sphere.faces[seen], process=False)
    scan.remove_unreferenced_vertices()
    path.write_bytes(trimesh.exchange.ply.export_ply(scan, encoding="binary", vertex_normal=False))


def write_gem(path: Path) -> None:
    """A low-poly gem: split vertices, each with its face's normal."""
    solid = trimesh.creation.icosphere(subdivisions=1)
    solid.vertices *= 1 + 0.15 * np.random.default_rng(4).standard_normal((len(solid.vertices), 1))
    corners = solid.vertices[solid.faces].reshape(-1, 3)
    gem = trimesh.Trimesh(corners, np.arange(len(corners)).reshape(-1, 3),
                          vertex_normals=np.repeat(solid.face_normals, 3, axis=0), process=False)
    gem.visual = trimesh.visual.ColorVisuals(gem, vertex_colors=np.tile([70, 160, 220, 255], (len(corners), 1)))
    gem.export(path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    write_barrel(args.out)
    write_truck(args.out / "truck.glb", 256)
    write_scan(args.out / "scan.ply")
    write_gem(args.out / "gem.glb")


if __name__ == "__main__":
    main()
