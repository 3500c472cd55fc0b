"""What textures cost: loading a heavily textured glTF, and a frame of it, against the same
frame without its textures; peak memory. Optionally the same measured on another revision
of the library, in the same run.

    python examples/benchmarks/benchmark_textures.py [--texture-size 2048] [--size 256]
        [--repeats 5] [--compare-before SUBJECT]

The asset is the gallery's truck (examples/gallery/make_assets.py): a body and a cabin
with a texture each, and two wheel nodes that show one wheel mesh with a third texture,
here every texture ``--texture-size`` squared. Each measurement runs in a fresh process (so peak memory is
its own), eager (``TORCHPHONG_COMPILE=0``), Phong shading at ``--size`` squared, one point
light. ``--compare-before SUBJECT`` checks out the revision just before the commit whose
subject is ``SUBJECT`` into a temporary git worktree and runs the same measurement on it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "examples" / "gallery"))
from make_assets import write_truck  # noqa: E402  (the gallery's truck, with bigger textures)

MEASURE = """
import dataclasses, json, statistics, sys, time, torch, torchphong as tp

def peak_mb():
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmHWM")) / 1024

path, size, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
document = {"image": {"width": size, "height": size}, "camera": {"eye": [3.0, 2.5, 4.0], "target": [0, 0.3, 0]},
            "shading": "phong", "meshes": [{"path": path, "material": {"ks": 0.3, "shininess": 20}}],
            "lights": [{"type": "ambient", "color": 0.1}, {"type": "point", "position": [3, 4, 5], "color": 1}]}
before = peak_mb()
start = time.perf_counter()
scene = tp.load_scene(document)
load_seconds, load_mb = time.perf_counter() - start, peak_mb()
plain = dataclasses.replace(scene, meshes=[(dataclasses.replace(mesh, textures={}), material)
                                           for mesh, material in scene.meshes])
times = {"textured": [], "plain": []}
for _ in range(repeats + 1):  # alternating, the first of each untimed
    for name, which in (("textured", scene), ("plain", plain)):
        start = time.perf_counter()
        with torch.inference_mode():
            tp.render(which)
        times[name].append(time.perf_counter() - start)
held = {id(texture): texture for mesh, _ in scene.meshes for texture in mesh.textures.values()}
print(json.dumps({"module": tp.__file__, "before_mb": before, "load_seconds": load_seconds, "load_mb": load_mb,
                  "peak_mb": peak_mb(), "textures": len(held),
                  "texture_mb": sum(t.numel() * t.element_size() for t in held.values()) / 2**20,
                  **{name: statistics.median(values[1:]) for name, values in times.items()}}))
"""


def measure(tree: Path, asset: Path, size: int, repeats: int) -> dict:
    environment = dict(os.environ, TORCHPHONG_COMPILE="0", PYTHONPATH=str(tree))
    done = subprocess.run([sys.executable, "-c", MEASURE, str(asset), str(size), str(repeats)], cwd=tree,
                          env=environment, capture_output=True, text=True, check=True)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not Path(result["module"]).resolve().is_relative_to(tree.resolve()):
        raise RuntimeError(f"measured {result['module']}, not the library in {tree}")
    return result


def revision_before(subject: str) -> str:
    """The revision just before the newest commit whose subject is ``subject``."""
    found = subprocess.run(["git", "log", "-1", "--format=%H", "--fixed-strings", f"--grep={subject}"], cwd=ROOT,
                           check=True, capture_output=True, text=True).stdout.strip()
    if not found:
        raise SystemExit(f"no commit has the subject {subject!r}")
    return found + "^"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--texture-size", type=int, default=2048)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--compare-before", metavar="SUBJECT",
                        help="also measure the revision before the commit of this subject")
    args = parser.parse_args(argv)
    print("$ python examples/benchmarks/benchmark_textures.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    with tempfile.TemporaryDirectory() as folder:
        asset = Path(folder) / "truck.glb"
        write_truck(asset, args.texture_size)
        megabytes = asset.stat().st_size / 2**20
        trees = {"torchphong": ROOT}
        if args.compare_before:
            other = Path(folder) / "other"
            subprocess.run(["git", "worktree", "add", "--detach", str(other), revision_before(args.compare_before)],
                           cwd=ROOT, check=True, capture_output=True)
            trees["the revision before"] = other
        try:
            results = {label: measure(tree, asset, args.size, args.repeats) for label, tree in trees.items()}
        finally:
            if args.compare_before:
                subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT, check=True)
    print(f"\nThe truck: {megabytes:.1f} MB of glTF, three {args.texture_size}x{args.texture_size} "
          f"textures; frames {args.size}x{args.size}, Phong, median of {args.repeats}.\n")
    print("| library | load s | textures held (MB) | frame s | frame without textures s | textures' share "
          "of a frame | peak RSS MB | of which before loading |")
    print("|---|---|---|---|---|---|---|---|")
    for label, r in results.items():
        print(f"| {label} | {r['load_seconds']:.2f} | {r['textures']} ({r['texture_mb']:.0f}) | {r['textured']:.3f} | "
              f"{r['plain']:.3f} | {(r['textured'] - r['plain']) / r['textured']:.0%} | {r['peak_mb']:.0f} | "
              f"{r['before_mb']:.0f} |")


if __name__ == "__main__":
    main()
