"""The host-sync counter, and a render whose count does not grow with its mesh or image."""

from __future__ import annotations

import pytest
import torch
import trimesh

import torchphong as tp
from torchphong import _host_facts, compiled, raster
from torchphong.antialias import WALK_CHECKS, edge_neighbours
from torchphong._host_facts import known
from torchphong.host_syncs import HostSyncs
from torchphong.raster import _COVERED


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


def _as_a_gpu_runs(monkeypatch) -> None:
    """The renderer's kernels as where they are compiled (``TORCHPHONG_COMPILE=1``), each
    run as the function it compiles, eagerly: the same operations outside the kernels, and
    inside them, none that syncs; and on a device whose host reads wait (no triangle drawn
    tile by tile, the antialiasing pass's pairs listed at once), as on a GPU."""
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    as_compiled = lambda name, eager, kernel, *args: kernel.__wrapped__(*args)  # noqa: E731
    for module in (compiled, raster):
        monkeypatch.setattr(module, "run_compiled", as_compiled)
    monkeypatch.setattr(_host_facts, "FREE_READ_DEVICES", frozenset())


@pytest.mark.parametrize(("kernels", "backward"), [("eager", False), ("eager", True), ("as a GPU runs", True)],
                         ids=["forward", "backward", "as a GPU runs"])
def test_a_renders_syncs_do_not_grow_with_faces_or_pixels(kernels, backward, monkeypatch):
    """Two views, each configuration's second frame (the first reads the lights'
    attenuation, works out the mesh's edge neighbours and learns how long its outline walk
    is, which later frames reuse), eager and as a GPU runs, its kernels compiled (with a
    backward: the shading stage compiles where no gradient is wanted). A hard render's count
    is the same 3 for every mesh and size, a box of large triangles too. Antialiasing adds,
    on a GPU, the same 1: one look at its outline walk, which lists as many pixel pairs and
    walks them as far as the frame before. On the CPU, where reads are free, it lists those
    pairs in two steps and looks after each of the walk's checks that its longest walk
    reaches but the last (a dense mesh at a small size walks longest)."""
    if kernels == "eager":
        monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    else:
        _as_a_gpu_runs(monkeypatch)
    lights = tp.load_lights([{"type": "point", "position": [1, 2, 3], "color": 1}])
    cameras = tp.Camera.look_at(torch.tensor([[0.0, 0.5, 3.0], [3.0, 0.5, 0.0]]))
    counts = {False: set(), True: set()}
    scenes = [(trimesh.creation.icosphere(subdivisions=subdivisions), size)
              for subdivisions, size in ((1, 16), (3, 16), (3, 64), (2, 128), (6, 24))]
    for mesh, size in [*scenes, (trimesh.creation.box(), 128)]:
        meshes = tp.load_mesh(mesh)
        for antialiased in (False, True):
            renderer = tp.Renderer(lights, antialias=antialiased)

            def frame():
                vertices = meshes.vertices.clone().requires_grad_(backward)
                image = renderer(meshes.replace(vertices=vertices).extend(2), cameras, size, size)
                if backward:
                    image.sum().backward()

            frame()
            with HostSyncs() as syncs:
                frame()
            counts[antialiased].add(syncs.total)
    assert counts[False] == {3}
    if kernels == "eager":
        assert all(3 + 2 + 1 <= count <= 3 + 2 + len(WALK_CHECKS) - 1 for count in counts[True]), counts
        assert len(counts[True]) > 1  # the dense mesh walks further: the bound is reached for, not assumed
    else:
        assert counts[True] == {3 + 1}


def test_a_scene_that_needs_clipping_reads_the_pieces_sides_and_sizes(monkeypatch):
    """A long box that reaches behind the eye, eagerly: the frame's first read finds that it
    needs clipping; the pieces that the near plane cuts, their sides of the guard band and
    their sizes are read, three more."""
    monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    renderer = tp.Renderer(tp.load_lights([{"type": "ambient", "color": 1}]))
    meshes = tp.load_mesh(trimesh.creation.box(extents=(1.0, 1.0, 10.0)))
    camera = tp.Camera.look_at([0.0, 1.0, 4.0])  # above the top face, which runs on behind the eye
    renderer(meshes, camera, 32, 32)
    with HostSyncs() as clipped:
        fragments = tp.renderer.rasterize_meshes(meshes, camera, 32, 32)
    assert clipped.total == 3 + 3 and bool(fragments.mask[0, 0, -1].all())  # the top face fills the bottom row


def test_what_the_host_read_is_kept_until_the_tensor_changes():
    """Facts read once per tensor (`torchphong._host_facts`): a second read asks the device
    nothing; an in-place change (a new version) is read anew, as are new tensors."""
    point = tp.lights.PointLights(torch.zeros(2, 1, 3), diffuse=torch.ones(1, 1, 3),
                                  attenuation=torch.tensor([[[1.0, 0.0, 0.5]]]).expand(2, 1, 3).clone())
    with HostSyncs() as first:
        assert point.fixed().known_attenuation == ((1.0, 0.0, 0.5),)
    with HostSyncs() as again:
        assert point.fixed().known_attenuation == ((1.0, 0.0, 0.5),)
    assert (first.total, again.total) == (1, 0)
    point.attenuation[1, 0, 2] = 0.25  # the two batch elements differ now
    assert point.fixed().known_attenuation is None

    meshes = tp.load_mesh(trimesh.creation.icosphere(subdivisions=1), material={"kd": 0.5})
    camera = tp.Camera.look_at([0.0, 0.0, 3.0])
    fragments = tp.renderer.rasterize_meshes(meshes, camera, 16, 16)
    kd = lambda: tp.renderer.gbuffer_from_fragments(fragments, meshes, camera, ["kd"]).kd[0, 0]  # noqa: E731
    assert set(kd()[fragments.mask[0, 0]].tolist()) == {0.5}  # one value, every covered pixel
    meshes.materials["kd"][:6] = 0.9  # in place: no longer one value
    assert kd().max() > 0.5

    hit, _ = tp.raster.covered(fragments)
    fragments.mask[0, 0, 8] = False  # a row fewer
    fewer, _ = tp.raster.covered(fragments)
    assert len(fewer) == len(hit) - int(fragments.face_id[0, 0, 8].ge(0).sum())

    clip = torch.rand(len(meshes.vertices), 4, dtype=torch.float64)
    faces = meshes.faces.clone()
    before = edge_neighbours(clip, faces, meshes.welded)
    with HostSyncs() as unchanged:
        again = edge_neighbours(clip, faces, meshes.welded)
    assert unchanged.total == 0 and again is before
    faces[0] = faces[0, [1, 2, 0]]  # in place: face 0's edges renumbered
    torch.testing.assert_close(edge_neighbours(clip, faces, meshes.welded)[0], before[0, [1, 2, 0]])


def test_a_fact_is_kept_with_the_memory_that_views_share():
    """Kept with a tensor's storage and where it lies there: another view of the same memory
    lying alike (a compiled graph hands each operator its own view of one buffer) knows it;
    a view of other elements, or the memory changed in place, does not."""
    face = torch.tensor([3, -1, 0, 2, -1, 1])
    bary = torch.rand(1, 3, 2, 3)
    tp.raster.fragments_of(face.view(1, 1, 2, 3), bary)
    with HostSyncs() as shared:
        fragments = tp.raster.fragments_of(face.view(1, 1, 2, 3), bary)
        hit, _ = tp.raster.covered(fragments)
    assert shared.total == 0 and hit.tolist() == [0, 2, 3, 5]
    assert known(face, _COVERED)[0]  # the flat face ids, as the rasterizer's operator returns them
    assert not known(face[1:], _COVERED)[0] and not known(face.view(2, 3), _COVERED)[0]
    face[1] = 4  # in place
    assert tp.raster.covered(tp.raster.fragments_of(face.view(1, 1, 2, 3), bary))[0].tolist() == [0, 1, 2, 3, 5]


def test_extending_the_same_batch_again_asks_the_device_nothing():
    """`MeshBatch.extend`'s copies of a batch's topology are kept with its tensors: the next
    frame's ``extend`` of the same batch (new vertices, the same faces) hands out the same
    faces, so their edge neighbours are known too; a change to the batch's faces, or to
    the faces handed out, is seen."""
    two = tp.MeshBatch.pack([[(tp.Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=1)), {"kd": 0.5})],
                             [(tp.Mesh.from_trimesh(trimesh.creation.box()), {"kd": 0.5})]])
    first = two.extend(3)
    moved = two.replace(vertices=two.vertices + 1.0)
    with HostSyncs() as again:
        second = moved.extend(3)
    assert again.total == 0  # each image's members were found with a nonzero the first time
    assert second.faces is first.faces and second.welded is first.welded
    torch.testing.assert_close(second.vertices, first.vertices + 1.0)
    first.faces[0] = first.faces[0, [1, 2, 0]]  # the faces handed out, changed in place
    assert torch.equal(moved.extend(3).faces[0], second.faces[0, [2, 0, 1]])
    changed = two.faces.clone()
    changed[0] = changed[0, [1, 2, 0]]
    assert torch.equal(two.replace(faces=changed).extend(3).faces[0], changed[0])
    views = moved.extend(3)
    twice = views.extend(3)  # the faces handed out, extended in turn
    worked_out = views.replace(faces=views.faces.clone()).extend(3)  # new tensors: nothing kept
    assert twice.batch_size == 18 and torch.equal(twice.faces, worked_out.faces)
