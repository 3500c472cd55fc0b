"""Antialiased silhouette and occlusion edges: against a supersampled reference, gradients
against central finite differences in float64 (vertices and camera, at silhouettes and at
occlusion edges), untouched interiors, and the degenerate cases.

Colours are constant per mesh (ambient light only) where finite differences are taken, so
that a pixel's value changes only through coverage: the hard image's gradients to the
geometry are those of attributes attached to the surface, which is what the interior
keeps.
"""

from __future__ import annotations

import dataclasses
import json
import math
import runpy

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong.antialias import antialias
from torchphong.camera import Camera
from torchphong.cli import main
from torchphong.mesh import MeshBatch
from torchphong.renderer import Renderer, rasterize_meshes

SIZE = 24
AMBIENT = [{"type": "ambient", "color": 1}]


def rotation_z(degrees: float) -> list[list[float]]:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return [[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]


def scene(meshes: list[dict], lights=AMBIENT, size: int = SIZE, **extra) -> tp.Scene:
    return tp.load_scene({"image": {"width": size, "height": size}, "camera": {"eye": [0.2, 0.1, 3.0]},
                          "meshes": meshes, "lights": lights, **extra})


SPHERE = {"primitive": "icosphere", "subdivisions": 2, "radius": 0.7, "material": {"ka": 0.9, "kd": 0}}
BOX = {"primitive": "box", "extents": [0.8, 0.8, 0.8], "material": {"ka": [0.9, 0.3, 0.1], "kd": 0}}
#: A box half in front of the sphere: occlusion edges between two meshes.
OCCLUDED = [SPHERE, dict(BOX, transform=[[1, 0, 0, 0.45], [0, 1, 0, 0.35], [0, 0, 1, 0.9], [0, 0, 0, 1]])]


def weights(size: int = SIZE) -> torch.Tensor:
    return torch.rand(1, 3, size, size, dtype=torch.float64, generator=torch.Generator().manual_seed(3))


def image_of(loaded: tp.Scene, vertices: torch.Tensor, camera: Camera | None = None, antialiased: bool = True):
    base = MeshBatch.pack([loaded.meshes]).to(dtype=torch.float64)
    renderer = Renderer(loaded.lights, shading="phong", background=loaded.background, antialias=antialiased)
    return renderer(dataclasses.replace(base, vertices=vertices), camera or loaded.camera, loaded.height, loaded.width)


def check_gradient(loss, parameter: torch.Tensor, directions: list[list[float]], h: float = 1e-6) -> None:
    value = loss(parameter.clone().requires_grad_())
    parameter = parameter.clone().requires_grad_()
    loss(parameter).backward()
    assert torch.isfinite(value)
    for direction in directions:
        d = torch.tensor(direction, dtype=torch.float64).reshape(parameter.shape)
        numeric = (loss(parameter.detach() + h * d) - loss(parameter.detach() - h * d)) / (2 * h)
        analytic = (parameter.grad * d).sum()
        assert abs(float(analytic)) > 1e-3, "the loss does not depend on the edges"
        np.testing.assert_allclose(float(analytic), float(numeric), rtol=1e-4, err_msg=str(direction))


@pytest.mark.parametrize("meshes", [[SPHERE], [dict(BOX, transform=rotation_z(30))], OCCLUDED],
                         ids=["sphere silhouette", "rotated box", "occlusion"])
def test_vertex_gradients_match_finite_differences(meshes):
    loaded, w = scene(meshes), weights()
    vertices = MeshBatch.pack([loaded.meshes]).vertices.double()
    count = len(loaded.meshes[0][0].vertices)

    def moved(offset):  # the first mesh translated (and scaled in x) by offset's (dx, dy, sx)
        first = vertices[:count] * torch.stack([1 + offset[2], torch.ones_like(offset[2]), torch.ones_like(offset[2])])
        first = first + torch.stack([offset[0], offset[1], torch.zeros_like(offset[0])])
        return (image_of(loaded, torch.cat([first, vertices[count:]])) * w).sum()

    check_gradient(moved, torch.zeros(3, dtype=torch.float64), [[1, 0, 0], [0, 1, 0], [0.6, -0.8, 0], [0, 0, 1]])


@pytest.mark.parametrize("meshes", [[SPHERE], OCCLUDED], ids=["silhouette", "occlusion"])
def test_camera_gradients_match_finite_differences(meshes):
    loaded, w = scene(meshes), weights()
    vertices = MeshBatch.pack([loaded.meshes]).vertices.double()

    def seen(parameters):  # eye x, eye y, fov_y, target x, target y, up x
        eye = torch.cat([parameters[:2], torch.tensor([3.0], dtype=torch.float64)])
        target = torch.cat([parameters[3:5], torch.zeros(1, dtype=torch.float64)])
        up = torch.cat([parameters[5:6], torch.ones(1, dtype=torch.float64), torch.zeros(1, dtype=torch.float64)])
        camera = Camera.look_at(eye, target, up, fov_y=parameters[2])
        return (image_of(loaded, vertices, camera) * w).sum()

    check_gradient(seen, torch.tensor([0.2, 0.1, 45.0, 0.05, -0.05, 0.1], dtype=torch.float64),
                   [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0],
                    [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1], [0.5, 0.5, 0, 0.3, 0, 0.2]])


def test_view_matrix_gradients_match_finite_differences():
    """A camera of the user's own ``view_from_world`` ``(1, 4, 4)``: gradients reach its entries."""
    loaded, w = scene(OCCLUDED), weights()
    vertices = MeshBatch.pack([loaded.meshes]).vertices.double()
    base = loaded.camera

    def seen(matrix):
        camera = dataclasses.replace(base, view_from_world=matrix.reshape(1, 4, 4))
        return (image_of(loaded, vertices, camera) * w).sum()

    directions = []
    for row, column in ((0, 3), (1, 3), (0, 1), (1, 0), (2, 2)):  # shifts, a shear and a z scale
        direction = torch.zeros(4, 4)
        direction[row, column] = 1
        directions.append(direction.reshape(-1).tolist())
    check_gradient(seen, base.view_from_world.reshape(-1).clone(), directions)


def renders(loaded: tp.Scene) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(reference, hard, smooth)``: 16 x 16 samples per pixel, the hard image, antialiased."""
    return (tp.render(loaded, dtype=torch.float64, samples_per_pixel=256), tp.render(loaded, dtype=torch.float64),
            tp.render(loaded, dtype=torch.float64, antialias=True))


def test_edge_error_falls_well_below_the_hard_images():
    """Coverage against 16 x 16 samples per pixel of the same scene: mean error over the
    pixels the outlines cross. The dense sphere puts dozens of foreshortened slivers
    between two pixel centres at its outline, all of which the walk must cross."""
    errors = {}
    for name, meshes in {"sphere": [SPHERE], "dense sphere": [dict(SPHERE, subdivisions=6)],
                         "rotated box": [dict(BOX, transform=rotation_z(20))], "occlusion": OCCLUDED}.items():
        reference, hard, smooth = renders(scene(meshes, size=32))
        edge = ((reference - hard).abs().sum(1) > 1e-9)[0]
        errors[name] = [float((image - reference).abs()[0][:, edge].mean()) for image in (hard, smooth)]
        assert errors[name][1] < 0.35 * errors[name][0], (name, errors[name])


def test_occlusion_edges_on_their_own_fall_well_below_the_hard_images():
    """The pixels of one mesh's outline before another, which the background has no share of
    (their reference is the same over another background): bounded apart from the
    silhouettes, in whose error theirs would drown. Walked from the farther triangle, they
    stay hard (1.0x)."""
    reference, hard, smooth = renders(scene(OCCLUDED, size=32))
    over_white = tp.render(scene(OCCLUDED, size=32, image={"width": 32, "height": 32, "background": 5}),
                           dtype=torch.float64, samples_per_pixel=256)
    occlusion = (((reference - hard).abs().sum(1) > 1e-9) & ((over_white - reference).abs().sum(1) < 1e-9))[0]
    assert occlusion.sum() >= 10
    hard_error, smooth_error = (float((image - reference).abs()[0][:, occlusion].mean()) for image in (hard, smooth))
    assert smooth_error < 0.25 * hard_error, (hard_error, smooth_error)  # 0.1x


@pytest.mark.parametrize("degrees", [0, 7, 20, 33])
def test_an_edge_crossing_pixel_centres_moves_the_image_continuously(degrees):
    """A box's edge swept across a column of pixel centres in steps of 1/5000 pixel: where
    the rasterizer's coverage flips (on the centre, or within its snapping of it) no value
    jumps; each step changes a pixel by about the step, as a straight edge's coverage does."""
    loaded = tp.load_scene({"image": {"width": 16, "height": 16},
                            "camera": {"eye": [0, 0, 3], "projection": "orthographic", "ortho_height": 2},
                            "meshes": [dict(BOX, extents=[1.0, 1.0, 0.5], transform=rotation_z(degrees))],
                            "lights": AMBIENT})
    vertices = MeshBatch.pack([loaded.meshes]).vertices.double()
    pixel, step = 2 / 16, 2e-4
    images = [image_of(loaded, vertices + torch.tensor([pixel * (0.5 + k * step), 0, 0], dtype=torch.float64))
              for k in range(-25, 26)]
    changes = torch.stack([(b - a).abs().amax() for a, b in zip(images, images[1:])])
    assert changes.max() < 2 * 0.9 * step / math.cos(math.radians(degrees)), changes.max()


def test_no_pixel_flickers_as_an_outline_moves():
    """A sphere moved in small steps (1/170 pixel): no pixel jumps and comes back at the next
    step, as one did when its centre lay on an edge within the rasterizer's snapping."""
    loaded = scene([SPHERE])
    vertices = MeshBatch.pack([loaded.meshes]).vertices.double()
    images = [image_of(loaded, vertices + torch.tensor([1.0, 0.37, 0.0], dtype=torch.float64) * (0.1 * k / 170))
              for k in range(170)]
    for before, now, after in zip(images, images[1:], images[2:]):
        flicker = ((now - before).abs() > 0.05) & ((after - before).abs() < 0.02)
        assert not flicker.any()


def test_a_float16_image_is_antialiased_on_float32_geometry():
    """Pixel positions in float16 would be off by up to 1/8 pixel at 256 wide; the edges'
    geometry is worked in float32, so a float16 render antialiases as float64 does (to the
    rounding of float16 vertices and colours)."""
    loaded = scene([SPHERE], size=256)
    exact, hard = tp.render(loaded, dtype=torch.float64, antialias=True), tp.render(loaded, dtype=torch.float64)
    half = tp.render(loaded, dtype=torch.float16, antialias=True)
    assert half.dtype == torch.float16
    assert (half.double() - exact).abs().max() < 0.1 < (hard - exact).abs().max()


def test_a_compiled_loss_equals_the_eager_one():
    """Under ``torch.compile`` (its data-dependent steps operators of the graph): values and
    gradients equal eager's."""
    loaded = scene(OCCLUDED, size=16)
    base = MeshBatch.pack([loaded.meshes])
    renderer = Renderer(loaded.lights, antialias=True)

    def loss(vertices):
        return (renderer(dataclasses.replace(base, vertices=vertices), loaded.camera, 16, 16) * weights(16)).sum()

    results = []
    for run in (loss, torch.compile(loss, backend="aot_eager")):
        vertices = base.vertices.clone().requires_grad_()
        value = run(vertices)
        value.backward()
        results.append((value.detach(), vertices.grad))
    torch.testing.assert_close(results[1], results[0])


def test_interior_pixels_keep_their_values_and_gradients():
    """Where no neighbour shows another triangle, the image and its gradients (to a
    material and to the vertices) are the hard image's, bit for bit."""
    loaded = scene([dict(SPHERE, material={"kd": 0.8, "ks": 0.4, "shininess": 10})],
                   lights=[{"type": "point", "position": [2, 2, 3], "color": 1}])
    base = MeshBatch.pack([loaded.meshes]).to(dtype=torch.float64)
    fragments = rasterize_meshes(base, loaded.camera, SIZE, SIZE)
    face = fragments.face_id[0, 0]
    padded = torch.nn.functional.pad(face[None, None].double(), (1, 1, 1, 1), mode="replicate")[0, 0]
    interior = torch.stack([padded[1:-1, 1:-1] == padded[1 + dy:SIZE + 1 + dy, 1 + dx:SIZE + 1 + dx]
                            for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1))]).all(0)
    results = []
    for antialiased in (False, True):
        vertices = base.vertices.clone().requires_grad_()
        image = image_of(loaded, vertices, antialiased=antialiased)
        (image[0][:, interior] * 1.7).sum().backward()
        results.append((image.detach(), vertices.grad))
    assert torch.equal(results[0][0][..., interior], results[1][0][..., interior])
    assert torch.equal(results[0][1], results[1][1])
    assert not torch.equal(results[0][0], results[1][0])  # the outline did change


@pytest.mark.parametrize("case", ["rows", "centre", "sub-pixel", "near plane"])
def test_degenerate_cases_stay_finite(case):
    if case == "rows":  # edges parallel to pixel rows and columns, through pixel centres
        loaded = tp.load_scene({"image": {"width": 16, "height": 16},
                                "camera": {"eye": [0, 0, 3], "projection": "orthographic", "ortho_height": 2},
                                "meshes": [dict(BOX, extents=[1.0, 1.0, 0.5])], "lights": AMBIENT})
    elif case == "centre":  # a vertex exactly on a pixel centre
        loaded = tp.load_scene({"image": {"width": 16, "height": 16},
                                "camera": {"eye": [0, 0, 3], "projection": "orthographic", "ortho_height": 2},
                                "meshes": [dict(BOX, extents=[1.125, 1.125, 0.5], transform=rotation_z(45))],
                                "lights": AMBIENT})
    elif case == "sub-pixel":
        loaded = scene([dict(SPHERE, radius=0.01), dict(BOX, extents=[0.02, 0.05, 0.02], transform=rotation_z(10)),
                        dict(SPHERE, radius=0.3, transform=[[1, 0, 0, 0.6], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])],
                       size=16)
    else:  # the camera inside a box's corner region: triangles cross the near plane
        loaded = tp.load_scene({"image": {"width": 16, "height": 16}, "camera": {"eye": [0.9, 0.9, 0.9], "near": 0.01},
                                "meshes": [dict(BOX, extents=[2, 2, 2]), SPHERE], "lights": AMBIENT,
                                "two_sided": True})
    vertices = MeshBatch.pack([loaded.meshes]).vertices.double().requires_grad_()
    image = image_of(loaded, vertices)
    (image * weights(16)).sum().backward()
    assert torch.isfinite(image).all() and torch.isfinite(vertices.grad).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_a_batch_antialiases_each_image_as_alone(dtype):
    """Two images of different meshes and cameras in one batch: each is the image rendered
    alone (float32: to the rounding of a batched projection), and gradients reach each
    image's own vertices."""
    first, second = scene(OCCLUDED), scene([dict(BOX, transform=rotation_z(25))])
    second_camera = Camera.look_at([0.6, -0.4, 2.5], fov_y=40.0)
    renderer = Renderer(first.lights, shading="phong", background=first.background, antialias=True)
    both = MeshBatch.pack([first.meshes, second.meshes]).to(dtype=dtype)
    vertices = both.vertices.clone().requires_grad_()
    images = renderer(dataclasses.replace(both, vertices=vertices), Camera.cat([first.camera, second_camera]),
                      SIZE, SIZE)
    for b, (loaded, camera) in enumerate(((first, first.camera), (second, second_camera))):
        alone = renderer(MeshBatch.pack([loaded.meshes]).to(dtype=dtype), camera, SIZE, SIZE)
        torch.testing.assert_close(images[b:b + 1], alone, rtol=0, atol=1e-5 if dtype == torch.float32 else 1e-12)
    images[1].sum().backward()
    assert images.dtype == dtype and vertices.grad[both.vertex_batch == 0].abs().max() == 0
    assert vertices.grad[both.vertex_batch == 1].abs().max() > 0


def _args_of(monkeypatch, name: str, mesh) -> tuple:
    """The arguments of the one call of ``torchphong.antialias.<name>`` in an eager,
    antialiased render of the trimesh ``mesh``: two views at 20x20."""
    from torchphong import antialias as module

    calls = []
    function = getattr(module, name)
    monkeypatch.setattr(module, name, lambda *args: calls.append(args) or function(*args))
    monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    cameras = Camera.look_at(torch.tensor([[0.0, 0.4, 3.0], [2.5, 0.3, 1.0]]))
    Renderer(tp.load_lights(AMBIENT), antialias=True)(tp.load_mesh(mesh).extend(2), cameras, 20, 20)
    monkeypatch.setattr(module, name, function)
    (args,) = calls
    return args


def test_the_compiled_walk_meets_the_eager_walks_edges(monkeypatch):
    """The outline walk's steps compiled (``TORCHPHONG_COMPILE=1``) meet the same edges as
    eagerly, bit for bit, on a dense sphere at a small size (walks of up to dozens of
    steps)."""
    import trimesh

    from torchphong import antialias as module
    from torchphong import compiled as policy

    args = _args_of(monkeypatch, "_walk", trimesh.creation.icosphere(subdivisions=5))
    eager = module._walk(*args)
    monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
    compiled = module._walk(*args)
    assert torch.equal(eager, compiled) and (eager >= 0).sum() > 100
    assert ("kernel", "antialias.walk") in {key[:2] for key in policy._compiled_configurations}


def test_the_held_walk_meets_the_same_edges_from_any_first_look(monkeypatch):
    """Where host reads wait (a GPU), the walk holds every segment and looks first after as
    many steps as the frame before needed: from too few (it doubles), as many and
    `MAX_STEPS`, it meets the edges that the CPU's listed walk meets, bit for bit, with
    one look where the first is far enough, and says how far it went."""
    import trimesh

    from torchphong import antialias as module
    from torchphong.host_syncs import HostSyncs

    args = _args_of(monkeypatch, "_walk", trimesh.creation.icosphere(subdivisions=5))
    planes, onward, triangle, ends = args
    listed = module._walk(*args)
    held = lambda first: module._walk_held(planes, onward, triangle, ends,  # noqa: E731
                                           torch.ones_like(triangle, dtype=torch.bool), first, triangle[:1])
    crossed, needed, also = held(module.WALK_STEP_GROUP)
    assert torch.equal(crossed, listed) and also == triangle[:1].tolist()
    assert 2 * module.WALK_STEP_GROUP < needed < module.MAX_STEPS and (listed >= 0).sum() > 100
    for first in (needed, module.MAX_STEPS):
        with HostSyncs() as looks:
            crossed, again, _ = held(first)
        assert torch.equal(crossed, listed) and looks.total == 1 and again == needed


@pytest.mark.parametrize("shape", ["dense sphere", "box"])
def test_a_gpu_finds_the_same_crossings_in_one_host_read(shape, monkeypatch):
    """Where host reads make the device wait (a GPU; here the CPU taken out of
    ``FREE_READ_DEVICES``), every pixel pair is tested, and a frame like the one before
    lists as many pairs to walk as it did and walks them as far without a read, then looks
    once: the same crossings at every pixel pair (the traced operator's outputs), bit for
    bit, as the CPU's lists and walk; a frame with more pairs to walk than the last lists
    them again."""
    import trimesh

    from torchphong import _host_facts
    from torchphong import antialias as module
    from torchphong.host_syncs import HostSyncs

    mesh = trimesh.creation.icosphere(subdivisions=5) if shape == "dense sphere" else trimesh.creation.box()
    args = _args_of(monkeypatch, "outline_crossings", mesh)
    on_the_cpu = module._every_pair(*args)
    monkeypatch.setattr(_host_facts, "FREE_READ_DEVICES", frozenset())
    monkeypatch.setattr(module, "_LAST_WALKS", {})
    assert all(torch.equal(cpu, gpu) for cpu, gpu in zip(on_the_cpu, module._every_pair(*args)))  # its first frame
    with HostSyncs() as looks:
        as_on_a_gpu = module._every_pair(*args)
    assert all(torch.equal(cpu, gpu) for cpu, gpu in zip(on_the_cpu, as_on_a_gpu))
    assert looks.total == 1 and (as_on_a_gpu[2] >= 0).sum() > 10
    (key, (listed, needed)), = module._LAST_WALKS.items()
    module._LAST_WALKS[key] = listed // 4, needed  # fewer than walk: listed again, the same crossings
    assert all(torch.equal(cpu, gpu) for cpu, gpu in zip(on_the_cpu, module._every_pair(*args)))
    assert module._LAST_WALKS[key] == (listed, needed)


def test_connectivity_is_reused_while_it_holds():
    """The welded edge neighbours are worked out once for equal faces (a scene rendered
    again packs new tensors), and again when split vertices it welded move apart."""
    from torchphong import antialias as module

    square = torch.tensor([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1], [-1, -1, 0, 1]],
                          dtype=torch.float64)  # two triangles that share an edge through split vertices
    faces = torch.tensor([[0, 1, 2], [3, 4, 5]])
    joined = module.edge_neighbours(square, faces)
    assert sorted(joined[joined >= 0].tolist()) == [0, 1]
    assert module.edge_neighbours(square.clone(), faces.clone()) is joined
    split = square.clone()
    split[3, 0] += 0.1  # one copy of a shared corner moves: the diagonal is an outline on both sides
    assert (module.edge_neighbours(split, faces) == -1).all()
    # Other faces of the same shape: worked out anew (the cache compares values, not shapes).
    module.edge_neighbours(square, faces)
    other = torch.tensor([[0, 1, 4], [1, 2, 4]])  # sharing the edge 1-4, at other edge slots
    again = module.edge_neighbours(square, other)
    module._NEIGHBOURS.clear()
    assert torch.equal(again, module.edge_neighbours(square, other)) and not torch.equal(again, joined)
    loaded = scene([SPHERE], antialias=True)
    tp.render(loaded)
    cached = module._NEIGHBOURS["neighbour"]
    tp.render(loaded)
    assert module._NEIGHBOURS["neighbour"] is cached


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_points_mirrored_through_the_view_axis_weld_apart_by_their_hash(dtype):
    """Rows that differ only in signs get distinct hashes (so the full comparison, the slow
    path, is not needed), and welding finds each row's first equal."""
    from torchphong._weld import row_keys, weld

    corners = torch.tensor([[-1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1], [1, -1, 0, 1], [-0.5, -2, 0, 1],
                            [0.5, 2, 0, 1], [-1, -1, 0, -1], [1, 1, 0, -1]], dtype=dtype)
    assert len(set(row_keys(corners).tolist())) == len(corners)
    points = torch.cat([corners, corners.flip(0), torch.rand(200, 4, dtype=dtype, generator=torch.Generator().manual_seed(1))])
    assert len(set(row_keys(points).tolist())) == len(corners) + 200
    welded = weld(points)
    expected = [next(j for j in range(len(points)) if torch.equal(points[j], points[i])) for i in range(len(points))]
    assert welded.tolist() == expected


def test_the_scene_key_the_keyword_and_the_command_line(tmp_path, capsys):
    loaded = scene([SPHERE], antialias=True)
    assert loaded.antialias and not scene([SPHERE]).antialias
    hard = tp.render(loaded, antialias=False)
    smooth = tp.render(loaded)
    assert not torch.equal(hard, smooth) and torch.equal(tp.render(scene([SPHERE]), antialias=True), smooth)
    with pytest.raises(tp.InputError, match="antialias: expected true or false"):
        scene([SPHERE], antialias="yes")
    document = {"image": {"width": SIZE, "height": SIZE}, "camera": {"eye": [0.2, 0.1, 3.0]}, "meshes": [SPHERE],
                "lights": AMBIENT, "antialias": True}
    (tmp_path / "scene.json").write_text(json.dumps(document))
    assert main(["render", str(tmp_path / "scene.json"), "-o", str(tmp_path / "out.npy")]) == 0
    np.testing.assert_allclose(np.load(tmp_path / "out.npy"), smooth[0].permute(1, 2, 0).numpy(), atol=1e-6)


def test_the_standalone_function_takes_any_shading():
    """A user's own colouring (each mesh a colour channel) is antialiased as the renderer's
    shading is: against 8 x 8 samples per pixel of that colouring, its outline error falls
    well below the hard image's; given the renderer's hard image, it is the renderer's
    antialiased image."""
    loaded = scene(OCCLUDED)
    base = MeshBatch.pack([loaded.meshes]).to(dtype=torch.float64)
    sphere_faces = len(loaded.meshes[0][0].faces)

    def mine(fragments):  # channel 0: the sphere, channel 1: the box, 0 on the background
        face = fragments.face_id
        return torch.cat([(face >= 0) & (face < sphere_faces), face >= sphere_faces], dim=1).double()

    fragments = rasterize_meshes(base, loaded.camera, SIZE, SIZE)
    clip, _ = loaded.camera.project(base.vertices, base.vertex_batch)
    hard = mine(fragments)
    smooth = antialias(hard, fragments, clip, base.faces)
    fine = torch.nn.functional.avg_pool2d(mine(rasterize_meshes(base, loaded.camera, 8 * SIZE, 8 * SIZE)), 8)
    edge = ((fine - hard).abs().sum(1) > 1e-9)[0]
    assert edge.sum() > 20
    hard_error, smooth_error = (float((image - fine).abs()[0][:, edge].mean()) for image in (hard, smooth))
    assert smooth_error < 0.35 * hard_error, (hard_error, smooth_error)
    inside = ~torch.nn.functional.max_pool2d(edge[None, None].double(), 3, 1, 1)[0, 0].bool()
    assert torch.equal(smooth[0][:, inside], hard[0][:, inside])  # away from outlines: untouched
    renderer = Renderer(loaded.lights, shading="phong", background=loaded.background)
    shaded = renderer(base, loaded.camera, SIZE, SIZE)
    torch.testing.assert_close(antialias(shaded, fragments, clip, base.faces),
                               tp.render(loaded, dtype=torch.float64, antialias=True), rtol=0, atol=1e-12)
    with pytest.raises(tp.InputError, match="does not match fragments"):
        antialias(hard[..., :5], fragments, clip, base.faces)


def test_pose_example_converges_quick():
    result = runpy.run_path("examples/fit_pose.py")["main"](["--quick"])
    assert result["degrees"] < 1.0 and result["losses"][-1] < 0.1 * result["losses"][0]


def test_shape_example_converges_quick():
    result = runpy.run_path("examples/fit_shape.py")["main"](["--quick"])
    assert result["iou_before"] < 0.8 and result["iou"] > 0.95
