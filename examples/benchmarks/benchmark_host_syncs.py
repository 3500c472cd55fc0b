"""Host syncs per frame: the operations of a render that would make a GPU wait for the host.

    python examples/benchmarks/benchmark_host_syncs.py [--subdivisions 2 4 5] [--sizes 64 256]

Counts them with :class:`torchphong.host_syncs.HostSyncs` (on the CPU: the count is what a
GPU run would wait for) in a render of 2 views of an icosphere, and of a box of large
triangles, hard and antialiased,
forward alone and forward with the backward of a loss to the vertices, over mesh sizes
and image sizes; each configuration rendered once before it is counted (its first render
reads the lights' attenuation and works out the mesh's edge neighbours, which later renders
reuse; see torchphong._host_facts). Eager (``TORCHPHONG_COMPILE=0``: a GPU's compiled
kernels hide no operation that syncs), with the CPU counted as a device whose host reads
wait (``torchphong._host_facts.FREE_READ_DEVICES`` empty), as a GPU runs: every triangle
drawn on rows, the antialiasing pass's pixel pairs listed at once.
"""

from __future__ import annotations

import argparse
import os
import sys

import torch
import trimesh

import torchphong as tp
from torchphong import _host_facts
from torchphong.host_syncs import HostSyncs

LIGHTS = [{"type": "point", "position": [1, 2, 3], "color": 1}]


def count(meshes: tp.MeshBatch, antialias: bool, size: int, backward: bool) -> HostSyncs:
    """The host syncs of one render of ``meshes`` (2 views), with the backward where asked."""
    renderer = tp.Renderer(tp.load_lights(LIGHTS), antialias=antialias)
    cameras = tp.Camera.look_at(torch.tensor([[0.0, 0.5, 3.0], [3.0, 0.5, 0.0]]))

    def frame() -> None:
        vertices = meshes.vertices.clone().requires_grad_(backward)
        image = renderer(meshes.replace(vertices=vertices).extend(2), cameras, size, size)
        if backward:
            image.sum().backward()

    frame()
    with HostSyncs() as syncs:
        frame()
    return syncs


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subdivisions", type=int, nargs="+", default=[2, 4, 5])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256])
    args = parser.parse_args(argv)
    os.environ["TORCHPHONG_COMPILE"] = "0"  # read per call: every render below runs eagerly
    _host_facts.FREE_READ_DEVICES = frozenset()  # read per call: the paths a GPU takes
    print("$ python examples/benchmarks/benchmark_host_syncs.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    print("\nHost syncs per frame of 2 views (the operations counted, summed over the kinds):\n")
    print("| mesh | faces | size | hard | hard, with backward | antialiased | antialiased, with backward | "
          "what syncs (antialiased, with backward) |")
    print("|---|---|---|---|---|---|---|---|")
    shapes = [("icosphere", trimesh.creation.icosphere(subdivisions=n)) for n in args.subdivisions]
    for name, shape in [*shapes, ("box", trimesh.creation.box())]:
        meshes = tp.load_mesh(shape, material={"kd": 0.8})
        for size in args.sizes:
            counts = {(a, b): count(meshes, a, size, b) for a in (False, True) for b in (False, True)}
            kinds = ", ".join(f"{op} {n}" for op, n in counts[True, True].by_op.most_common())
            totals = " | ".join(str(counts[key].total) for key in ((False, False), (False, True), (True, False),
                                                                    (True, True)))
            print(f"| {name} | {len(meshes.faces)} | {size} | {totals} | {kinds} |")


if __name__ == "__main__":
    main()
