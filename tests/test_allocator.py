"""The rasterizer settles glibc's malloc thresholds, so frames reuse their memory (``torchphong._allocator``)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from torchphong import _allocator

# Renders the same small frame in a fresh process (one that has freed no large block yet)
# and prints the minor page faults per frame after a warm-up.
FAULTS_PER_FRAME = """
import resource
import torch, trimesh
import torchphong as tp
from torchphong.camera import Camera
from torchphong.mesh import Mesh, MeshBatch
from torchphong.renderer import Renderer

mesh = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=3))
meshes = MeshBatch.pack([[(mesh, {"kd": [0.8, 0.3, 0.2], "ks": 0.5, "shininess": 32.0})]])
camera = Camera.look_at([0, 0, 3], [0, 0, 0], [0, 1, 0], aspect=1.0)
renderer = Renderer(tp.load_lights([{"type": "point", "position": [2, 2, 3], "color": 1}]))
with torch.inference_mode():
    for _ in range(3):
        renderer(meshes, camera, 128, 128)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(10):
        renderer(meshes, camera, 128, 128)
    print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10)
"""


@pytest.mark.skipif(not _allocator._is_glibc(), reason="glibc's malloc thresholds only")
def test_small_frames_reuse_their_memory():
    """Without the settled thresholds this frame takes ~1,100 page faults (its temporaries
    handed back to the kernel after each frame); with them, a handful."""
    environment = {**os.environ, "TORCHPHONG_COMPILE": "0"}
    done = subprocess.run([sys.executable, "-c", FAULTS_PER_FRAME], capture_output=True, text=True,
                          env=environment, check=True)
    assert float(done.stdout.split()[-1]) < 100


def test_other_c_libraries_are_left_alone(monkeypatch):
    def no_such_name(name):
        raise ValueError(f"unrecognized configuration name {name!r}")

    monkeypatch.setattr(os, "confstr", no_such_name)
    assert not _allocator._is_glibc()
    monkeypatch.delattr(os, "confstr")  # Windows has no confstr at all
    assert not _allocator._is_glibc()
