"""Write sample G-buffers as multi-channel EXR files named as Blender names its passes,
to try `torchphong relight` on files from another renderer.

    python examples/sample_exr.py OUT_FOLDER [--frames 3] [--size 96] [--mapping MAPPING.json]

Each frame is a sphere seen from its own point on a circle around it (the analytic
sphere's G-buffer: position and normal in world space, a diffuse and a specular colour),
written to ``OUT_FOLDER/frame_NNNN.exr`` with the channels

    ViewLayer.Position.X/Y/Z   ViewLayer.Normal.X/Y/Z   ViewLayer.DiffCol.R/G/B
    ViewLayer.GlossCol.R/G/B   ViewLayer.Combined.R/G/B/A (A: the coverage)

and the camera as Imath's row-vector ``worldToCamera`` in the header, from which the
reader takes the eye. Off the sphere every channel is 0. ``--mapping`` also writes the
mapping file that names these channels, and the eye, explicitly.

Needs the OpenEXR bindings (``pip install 'torchphong[exr]'``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import OpenEXR
import torch

import torchphong as tp
from torchphong.camera import look_at

#: Each G-buffer field's channels in the files, as Blender's view layer names them.
CHANNELS = {
    "position": ["ViewLayer.Position.X", "ViewLayer.Position.Y", "ViewLayer.Position.Z"],
    "normal": ["ViewLayer.Normal.X", "ViewLayer.Normal.Y", "ViewLayer.Normal.Z"],
    "kd": ["ViewLayer.DiffCol.R", "ViewLayer.DiffCol.G", "ViewLayer.DiffCol.B"],
    "ks": ["ViewLayer.GlossCol.R", "ViewLayer.GlossCol.G", "ViewLayer.GlossCol.B"],
    "mask": ["ViewLayer.Combined.A"],
}


def eye_of(frame: int, frames: int) -> list[float]:
    """The camera of frame ``frame`` of ``frames``: on a circle of radius 3 around the sphere."""
    angle = 2 * math.pi * frame / frames
    return [3 * math.sin(angle), 0.8, 3 * math.cos(angle)]


def write_frame(path: Path, eye: list[float], size: int) -> None:
    """One frame's G-buffer as an EXR of `CHANNELS`, with its camera in the header."""
    gbuffer = tp.sphere_gbuffer(eye=eye, height=size, width=size, kd=(0.8, 0.3, 0.2), ks=(0.5, 0.5, 0.5),
                                dtype=torch.float32)
    channels = {}
    for field, names in CHANNELS.items():
        planes = getattr(gbuffer, field)[0].numpy()  # C x H x W, 0 off the sphere
        channels.update({name: np.ascontiguousarray(plane) for name, plane in zip(names, planes)})
    colour = np.zeros((size, size), np.float32)
    channels.update({f"ViewLayer.Combined.{c}": colour for c in "RGB"})
    view_from_world = look_at(torch.tensor(eye, dtype=torch.float64), torch.zeros(3, dtype=torch.float64),
                              torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "worldToCamera": np.ascontiguousarray(view_from_world.numpy().T, dtype=np.float32)}  # row vectors
    OpenEXR.File(header, channels).write(str(path))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--mapping", type=Path, help="also write the mapping file that names the channels")
    args = parser.parse_args(argv)
    args.folder.mkdir(parents=True, exist_ok=True)
    for frame in range(args.frames):
        write_frame(args.folder / f"frame_{frame:04d}.exr", eye_of(frame, args.frames), args.size)
    print(f"wrote {args.frames} frames of {args.size}x{args.size} to {args.folder}")
    if args.mapping is not None:
        mapping = {"channels": {field: names if len(names) > 1 else names[0] for field, names in CHANNELS.items()},
                   "normal_space": "world", "position_space": "world"}
        args.mapping.write_text(json.dumps(mapping, indent=2) + "\n")
        print(f"wrote {args.mapping}")


if __name__ == "__main__":
    main()
