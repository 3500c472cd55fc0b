"""The host-sync counter, and a render whose count does not grow with its mesh or image."""

from __future__ import annotations

import pytest
import torch
import trimesh

import torchphong as tp
from torchphong.antialias import WALK_CHECKS
from torchphong.host_syncs import HostSyncs


def test_what_counts_as_a_host_sync():
    x = torch.arange(6.0)
    repeats = torch.tensor([1, 1, 1, 1, 1, 2])
    with HostSyncs() as syncs:
        torch.nonzero(x)
        x.masked_select(x > 1)
        x[torch.tensor([0, 2])]                           # integer indices: no sync
        x[x > 3] = 0.0                                    # boolean index_put: a hidden nonzero
        torch.repeat_interleave(x, repeats)               # the output size depends on the repeats
        torch.repeat_interleave(x, repeats, output_size=7)  # given: no sync
        torch.repeat_interleave(x, 2)                     # an int: no sync
        float(x.sum())
        x.tolist()                                        # read on the host, no operation dispatched
        x * 2 + 1                                         # arithmetic: none
    assert dict(syncs.by_op) == {"nonzero": 1, "masked_select": 1, "index_put_": 1, "repeat_interleave": 1,
                                 "_local_scalar_dense": 1, "tolist": 1}
    assert syncs.total == 6


@pytest.mark.parametrize("backward", [False, True], ids=["forward", "backward"])
def test_a_renders_syncs_do_not_grow_with_faces_or_pixels(backward, monkeypatch):
    """Eager (compiled kernels hide their operations), two views: a hard render's count is the
    same for every mesh and size; antialiasing adds five, and one for each of the outline
    walk's checks that its longest walk reaches (a dense mesh at a small size walks longest)."""
    monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    lights = tp.load_lights([{"type": "point", "position": [1, 2, 3], "color": 1}])
    cameras = tp.Camera.look_at(torch.tensor([[0.0, 0.5, 3.0], [3.0, 0.5, 0.0]]))
    counts = {False: set(), True: set()}
    for subdivisions, size in ((1, 16), (3, 16), (3, 64), (2, 128), (6, 24)):
        meshes = tp.load_mesh(trimesh.creation.icosphere(subdivisions=subdivisions))
        for antialiased in (False, True):
            vertices = meshes.vertices.clone().requires_grad_(backward)
            with HostSyncs() as syncs:
                image = tp.Renderer(lights, antialias=antialiased)(meshes.replace(vertices=vertices).extend(2),
                                                                  cameras, size, size)
                if backward:
                    image.sum().backward()
            counts[antialiased].add(syncs.total)
    (hard,) = counts[False]
    assert hard <= 10
    assert all(hard + 5 + 1 <= count <= hard + 5 + len(WALK_CHECKS) for count in counts[True]), counts
    assert len(counts[True]) > 1  # the dense mesh walks further: the bound is reached for, not assumed
