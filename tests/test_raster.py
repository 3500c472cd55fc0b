"""The rasterizer against ray casting (our own and trimesh's), the fill rule, clipping,
perspective-correct interpolation and gradients through interpolated attributes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

import torchphong as tp
from torchphong import compiled as policy
from torchphong import raster
from torchphong.camera import Camera
from torchphong.mesh import Mesh, MeshBatch
from torchphong.raster import interpolate, rasterize
from torchphong.renderer import Renderer, gbuffer_from_fragments, rasterize_meshes

from . import reference


def _batch(vertices, faces, material=None) -> MeshBatch:
    v = torch.as_tensor(np.asarray(vertices, np.float64))
    f = torch.as_tensor(np.asarray(faces, np.int64))
    mesh = Mesh(v, f, tp.mesh.average_vertex_normals(v, f))
    return MeshBatch.pack([[(mesh, material or {"kd": 1.0})]])


@pytest.fixture(params=["rows", "tiles"])
def drawn_by(request, monkeypatch):
    """Every triangle drawn on the centres of its rows, or (compiled) tile by tile."""
    if request.param == "tiles":
        monkeypatch.setenv("TORCHPHONG_COMPILE", "1")
        monkeypatch.setattr(raster, "TILED_MIN_PIXELS", 1)
    yield request.param
    assert policy._compile_failure is None  # else the tiles fell back to rows


def _random_soup(rng, count=40):
    centers = rng.uniform(-1, 1, (count, 1, 3))
    vertices = (centers + rng.normal(scale=0.4, size=(count, 3, 3))).reshape(-1, 3)
    return vertices, np.arange(3 * count).reshape(count, 3)


CAMERAS = [
    dict(eye=[0.3, 0.4, 4.0], target=[0, 0, 0], up=[0, 1, 0], fov_y=50.0),
    dict(eye=[-3.0, 2.0, 1.5], target=[0.2, -0.1, 0.1], up=[0, 0, 1], fov_y=35.0),
    dict(eye=[0.0, 0.0, 4.0], target=[0, 0, 0], up=[1, 1, 0], fov_y=60.0, ortho_height=3.0),
]


def _camera(spec, height, width, near=0.5, far=20.0) -> Camera:
    spec = dict(spec)
    ortho = spec.pop("ortho_height", None)
    return Camera.look_at(spec["eye"], spec["target"], spec["up"], aspect=width / height, fov_y=spec["fov_y"],
                          near=near, far=far, projection="orthographic" if ortho else "perspective",
                          ortho_height=ortho or 2.0)


def _reference(vertices, faces, spec, height, width, near=0.5):
    options = dict(near=near, fov_y=spec["fov_y"], ortho_height=spec.get("ortho_height"))
    hit = reference.raycast(vertices, faces, spec["eye"], spec["target"], spec["up"], height, width, far=20.0,
                            **options)
    distance = reference.edge_distance(vertices, faces, spec["eye"], spec["target"], spec["up"], height, width,
                                       **options)
    return hit, distance


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("spec", CAMERAS, ids=["front", "oblique", "orthographic"])
def test_matches_ray_casting(spec, seed, drawn_by):
    """Face ids, depth and barycentrics agree with ray casting wherever the pixel centre is
    more than 0.01 pixel from every edge (closer, the 1/256-pixel snap may decide)."""
    vertices, faces = _random_soup(np.random.default_rng(seed))
    height, width = 30, 41
    fragments = rasterize_meshes(_batch(vertices, faces), _camera(spec, height, width), height, width)
    (face, depth, bary, _), distance = _reference(vertices, faces, spec, height, width)
    got_face = fragments.face_id[0, 0].numpy()
    clear = distance > 0.01
    assert (got_face == face)[clear].all()
    # Every disagreement is within 0.01 px of an edge (above); soups of 40 slivers have many
    # such centres: across 180 seeds and cameras at most 0.33 % of pixels disagreed.
    assert (got_face != face).mean() < 0.005
    same = (got_face == face) & (face >= 0)
    np.testing.assert_allclose(fragments.depth[0, 0].numpy()[same], depth[same], rtol=1e-6)
    np.testing.assert_allclose(fragments.bary[0].permute(1, 2, 0).numpy()[same], bary[same], atol=1e-5)


@pytest.mark.parametrize("spec", [dict(eye=[0.0, 0.0, 3.0], target=[0.0, -0.02, 0.0], up=[0, 1, 0], fov_y=20.0),
                                  dict(eye=[30.0, 0.5, 3.0], target=[30.5, 0.45, 0.0], up=[0, 1, 0], fov_y=8.0)],
                         ids=["floor", "off-centre"])
def test_depth_and_barycentrics_keep_float32_precision_at_grazing_angles(spec, drawn_by):
    """A floor seen almost edge-on, two triangles from depth 1 to depth 1000 (1/w varies 1000x
    across each): the per-pixel float32 depth agrees with ray casting to 1e-6 relative and the
    barycentrics to 1e-6, at every pixel the floor covers (measured: 2e-7 and 1.3e-7). One
    float32 plane over the screen, offset from a tile's corner, would be about 6e-5 off at the
    far end."""
    vertices = np.array([[-60.0, -1.0, 2.0], [60.0, -1.0, 2.0], [60.0, -1.0, -997.0], [-60.0, -1.0, -997.0]])
    faces = [[0, 1, 2], [0, 2, 3]]
    height, width = 64, 48
    fragments = rasterize_meshes(_batch(vertices, faces), _camera(spec, height, width, near=0.5, far=2000.0),
                                 height, width)
    face, depth, bary, _ = reference.raycast(vertices, faces, spec["eye"], spec["target"], spec["up"], height, width,
                                             near=0.5, far=2000.0, fov_y=spec["fov_y"])
    same = (fragments.face_id[0, 0].numpy() == face) & (face >= 0)
    assert same.sum() > 0.9 * (face >= 0).sum() and depth[same].max() > 10 * depth[same].min()
    np.testing.assert_allclose(fragments.depth[0, 0].numpy()[same], depth[same], rtol=1e-6)
    np.testing.assert_allclose(fragments.bary[0].permute(1, 2, 0).numpy()[same], bary[same], atol=1e-6)


def test_matches_trimesh_ray_casting():
    """Coverage and face ids of a displaced sphere agree with trimesh's ray caster."""
    pytest.importorskip("rtree")
    rng = np.random.default_rng(11)
    sphere = trimesh.creation.icosphere(subdivisions=2)
    sphere.vertices *= rng.uniform(0.8, 1.2, (len(sphere.vertices), 1))
    height, width = 48, 64
    spec = dict(eye=[0.5, 1.0, 3.5], target=[0, 0, 0], up=[0, 1, 0], fov_y=45.0)
    fragments = rasterize_meshes(_batch(sphere.vertices, sphere.faces), _camera(spec, height, width), height, width)
    origins, directions, _ = reference.pixel_rays(spec["eye"], spec["target"], spec["up"], height, width)
    caster = trimesh.ray.ray_triangle.RayMeshIntersector(sphere)
    first = caster.intersects_first(origins.reshape(-1, 3), directions.reshape(-1, 3)).reshape(height, width)
    got = fragments.face_id[0, 0].numpy()
    assert ((got >= 0) == (first >= 0)).mean() > 0.999
    assert (got == first).mean() > 0.995


def test_closed_mesh_is_covered_exactly_once():
    """Culled to its front faces, a closed mesh covers every centre inside its silhouette once."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    for spec in CAMERAS:
        camera = _camera(spec, 96, 80)
        meshes = _batch(sphere.vertices, sphere.faces)
        culled = rasterize_meshes(meshes, camera, 96, 80, cull_backfaces=True, count_coverage=True)
        both = rasterize_meshes(meshes, camera, 96, 80, count_coverage=True)
        assert set(culled.coverage.unique().tolist()) <= {0, 1}
        torch.testing.assert_close(culled.mask, both.mask)  # no cracks
        assert (both.coverage[both.mask] == 2).all()  # front and back, nothing more


def test_top_left_rule_on_exact_ties():
    """Vertices exactly on pixel centres: each centre of a tiled square belongs to one triangle.

    An orthographic camera maps world (x, y) to pixel coordinates one to one, so every grid
    vertex and every shared edge passes exactly through pixel centres.
    """
    size = 8
    ticks = np.arange(0.5, size, 1.0) - size / 2  # pixel centres, in world units
    grid = np.stack(np.meshgrid(ticks[:5], ticks[:5], indexing="xy"), -1).reshape(-1, 2)
    vertices = np.concatenate([grid, np.zeros((len(grid), 1))], axis=1)
    faces = []
    for row in range(4):
        for col in range(4):
            a, b, c, d = row * 5 + col, row * 5 + col + 1, (row + 1) * 5 + col, (row + 1) * 5 + col + 1
            faces += [[a, b, d], [a, d, c]] if (row + col) % 2 else [[a, b, c], [b, d, c]]
    camera = Camera.look_at([0, 0, 5], [0, 0, 0], [0, 1, 0], aspect=1.0, near=1.0, far=10.0,
                            projection="orthographic", ortho_height=float(size))
    fragments = rasterize_meshes(_batch(vertices, faces), camera, size, size, count_coverage=True)
    coverage = fragments.coverage[0, 0]
    assert set(coverage.unique().tolist()) <= {0, 1}
    # The square spans centres 0..4 in x and in y; the top-left rule keeps its left and top
    # boundaries (columns 0 and rows 0..3 of the covered block) and drops the right/bottom ones.
    assert coverage.sum() == 16
    rows, cols = torch.nonzero(coverage, as_tuple=True)
    assert cols.min() == 0 and cols.max() == 3
    # World y = -3.5 .. 0.5 is rows 7 .. 3 (row 0 at the top): the top row 3 is kept, the bottom row 7 dropped.
    assert rows.min() == 3 and rows.max() == 6


@pytest.mark.parametrize("vertices", [
    [[-3.0, -2.0, 2.5], [3.0, -2.0, 2.5], [0.0, 2.5, -4.0]],  # two corners nearer than near: a triangle remains
    [[-3.0, -2.0, -4.0], [3.0, -2.0, -4.0], [0.0, 2.5, 2.5]],  # one corner nearer: a quad remains, two triangles
], ids=["two-near", "one-near"])
def test_near_plane_clips_instead_of_dropping(vertices, drawn_by):
    """A triangle crossing the near plane draws exactly its part beyond near (against ray casting)."""
    vertices = np.array(vertices)
    spec = dict(eye=[0, 0, 3.0], target=[0, 0, 0], up=[0, 1, 0], fov_y=90.0)
    height, width = 40, 40
    fragments = rasterize_meshes(_batch(vertices, [[0, 1, 2]]), _camera(spec, height, width, near=1.0), height, width)
    face, depth, bary, _ = reference.raycast(vertices, [[0, 1, 2]], spec["eye"], spec["target"], spec["up"],
                                             height, width, near=1.0, far=20.0, fov_y=90.0)
    got = fragments.face_id[0, 0].numpy()
    assert 0 < (face == 0).sum() < height * width and (got == face).mean() > 0.99
    same = (got == 0) & (face == 0)
    assert fragments.depth[0, 0].numpy()[same].min() >= 1.0 - 1e-6
    np.testing.assert_allclose(fragments.bary[0].permute(1, 2, 0).numpy()[same], bary[same], atol=1e-3)


def test_interpolation_is_perspective_correct(drawn_by):
    """Interpolated positions of a steep plane lie on their pixels' rays; affine ones would not."""
    vertices = np.array([[-2.0, -1.0, 1.0], [2.0, -1.0, 1.0], [2.0, 1.0, -6.0], [-2.0, 1.0, -6.0]])
    faces = [[0, 1, 2], [0, 2, 3]]
    spec = dict(eye=[0, 0, 3.0], target=[0, 0, 0], up=[0, 1, 0], fov_y=60.0)
    meshes = _batch(vertices, faces)
    camera = _camera(spec, 32, 32)
    fragments = rasterize_meshes(meshes, camera, 32, 32)
    position = interpolate(meshes.vertices, meshes.faces, fragments)[0].permute(1, 2, 0).numpy()
    origins, directions, _ = reference.pixel_rays(spec["eye"], spec["target"], spec["up"], 32, 32, fov_y=60.0)
    hit = fragments.mask[0, 0].numpy()
    off_ray = np.linalg.norm(np.cross(position - origins, directions), axis=-1)[hit]
    assert off_ray.max() < 1e-5
    # The same corners with screen-space (affine) weights miss the rays by far more.
    clip, _ = camera.project(meshes.vertices, meshes.vertex_batch)
    w = clip[:, 3][meshes.faces[fragments.face_id[0, 0].clamp(min=0)]].numpy()
    bary = fragments.bary[0].permute(1, 2, 0).numpy().astype(np.float64)
    affine = bary / w
    affine /= np.where(hit[..., None], affine.sum(-1, keepdims=True), 1.0)
    corners = vertices[np.asarray(faces)][fragments.face_id[0, 0].clamp(min=0).numpy()]
    affine_position = (affine[..., None] * corners).sum(-2)
    assert np.linalg.norm(np.cross(affine_position - origins, directions), axis=-1)[hit].max() > 1e-2


def test_heterogeneous_batch_matches_separate_renders(drawn_by):
    """Two images with different meshes and cameras in one call equal two separate calls."""
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=2))
    box = Mesh.from_trimesh(trimesh.creation.box(extents=[1, 2, 0.5]))
    cameras = [_camera(CAMERAS[0], 24, 32), _camera(CAMERAS[1], 24, 32)]
    together = rasterize_meshes(MeshBatch.pack([[(sphere, {})], [(box, {}), (sphere, {})]]), Camera.cat(cameras),
                                24, 32)
    first = rasterize_meshes(MeshBatch.pack([[(sphere, {})]]), cameras[0], 24, 32)
    second = rasterize_meshes(MeshBatch.pack([[(box, {}), (sphere, {})]]), cameras[1], 24, 32)
    offset = len(sphere.faces)  # the packed face ids of image 1 start after image 0's faces
    assert torch.equal(together.face_id[0], first.face_id[0])
    assert torch.equal(together.face_id[1], torch.where(second.face_id[0] >= 0, second.face_id[0] + offset, -1))
    torch.testing.assert_close(together.bary[1], second.bary[0])


def test_one_camera_sees_every_image_of_a_batch():
    """A single camera serves a whole batch (as PyTorch3D broadcasts it): the same image as
    that camera repeated; a camera count that is neither 1 nor the batch is a clear error."""
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=2))
    meshes = MeshBatch.pack([[(sphere, {"kd": 0.5})], [(sphere, {"kd": 0.8})]])
    camera = _camera(CAMERAS[0], 20, 24)
    renderer = Renderer(tp.load_lights([{"type": "point", "position": [2, 2, 3], "color": 1}]))
    torch.testing.assert_close(renderer(meshes, camera, 20, 24), renderer(meshes, Camera.cat([camera, camera]), 20, 24),
                               rtol=0, atol=0)
    with pytest.raises(tp.InputError, match="3 cameras for 2 images"):
        renderer(meshes, Camera.cat([camera] * 3), 20, 24)


def test_chunk_size_changes_nothing_and_bounds_work(drawn_by):
    """A triangle larger than the image, with tiny chunks, gives the same fragments."""
    vertices = np.array([[-50.0, -50.0, 0.0], [50.0, -50.0, 0.0], [0.0, 60.0, 0.0], [-0.5, -0.5, 0.5],
                         [0.5, -0.4, 0.5], [0.0, 0.6, 0.5]])
    meshes = _batch(vertices, [[0, 1, 2], [3, 4, 5]])
    camera = _camera(CAMERAS[0], 33, 47)
    big = rasterize_meshes(meshes, camera, 33, 47)
    small = rasterize_meshes(meshes, camera, 33, 47, chunk_pixels=47)
    assert torch.equal(big.face_id, small.face_id) and torch.equal(big.bary, small.bary)
    assert big.mask.all() and (big.face_id == 1).any()


def test_depth_ties_go_to_the_lower_face(drawn_by):
    vertices = np.array([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]])
    meshes = _batch(np.concatenate([vertices, vertices]), [[3, 4, 5], [0, 1, 2]])
    fragments = rasterize_meshes(meshes, _camera(CAMERAS[0], 16, 16), 16, 16)
    assert set(fragments.face_id[fragments.mask].tolist()) == {0}


def test_backface_culling_and_far_plane():
    vertices = np.array([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]])
    camera = _camera(CAMERAS[0], 16, 16)
    front = rasterize_meshes(_batch(vertices, [[0, 1, 2]]), camera, 16, 16, cull_backfaces=True)
    back = rasterize_meshes(_batch(vertices, [[0, 2, 1]]), camera, 16, 16, cull_backfaces=True)
    assert front.mask.any() and not back.mask.any()
    far = rasterize_meshes(_batch(vertices, [[0, 1, 2]]), _camera(CAMERAS[0], 16, 16, near=0.5, far=3.0), 16, 16)
    assert not far.mask.any()  # the triangle is 4 units away


def test_gradients_through_interpolated_attributes():
    """float64 gradcheck of the Phong image w.r.t. vertex positions, normals and kd (coverage fixed)."""
    sphere = trimesh.creation.icosphere(subdivisions=1)
    meshes = _batch(sphere.vertices, sphere.faces, {"kd": [0.7, 0.5, 0.3], "ks": 0.5, "shininess": 8.0})
    camera = _camera(CAMERAS[0], 6, 7)
    fragments = rasterize_meshes(meshes, camera, 6, 7)
    lights = tp.load_lights([{"type": "point", "position": [1, 2, 3], "color": 1}])
    shading = tp.PhongShading(lights).double()

    def image(vertices, normals, kd):
        batch = MeshBatch(vertices, meshes.faces, meshes.vertex_batch, meshes.face_batch,
                          dict(meshes.materials, kd=kd), 1, rest_normals=normals)
        return shading(gbuffer_from_fragments(fragments, batch, camera, shading.requires))

    inputs = [meshes.vertices.clone().requires_grad_(), meshes.vertex_normals.clone().requires_grad_(),
              meshes.materials["kd"].clone().requires_grad_()]
    assert torch.autograd.gradcheck(image, inputs)


def test_rasterize_raises_on_tiny_chunks():
    with pytest.raises(tp.InputError, match="chunk_pixels"):
        rasterize(torch.zeros(3, 4), torch.ones(3), torch.tensor([[0, 1, 2]]), torch.tensor([0]), batch_size=1,
                  height=4, width=16, near=torch.tensor([0.1]), far=torch.tensor([9.0]), chunk_pixels=8)


@pytest.mark.parametrize("seed", range(6))
def test_matches_the_loop_reference_exactly_on_ties(seed, drawn_by):
    """Against tests/reference.rasterize_loops, face id for face id, on tiny scenes full of
    exact ties: vertices on a half-pixel grid, shared edges, and each triangle at its own
    depth, seen by an orthographic camera that maps world (x, y) to pixels one to one;
    drawn on rows and tile by tile."""
    rng = np.random.default_rng(seed)
    height, width = 9, 11
    count = 8
    screen = rng.integers(0, 2 * width + 1, (count, 3, 2)) / 2.0
    screen[..., 1] = rng.integers(0, 2 * height + 1, (count, 3)) / 2.0
    screen[1, :2] = screen[0, 1::-1]  # face 1 shares an edge with face 0, the other way round
    layer = rng.permutation(count).astype(np.float64)  # a distinct constant depth per face
    vertices = np.concatenate([screen[..., 0:1] - width / 2, height / 2 - screen[..., 1:2],
                               -np.broadcast_to(layer[:, None, None], (count, 3, 1))], axis=2).reshape(-1, 3)
    faces = np.arange(3 * count).reshape(count, 3)
    camera = Camera.look_at([0, 0, 5], [0, 0, 0], [0, 1, 0], aspect=width / height, near=1.0, far=20.0,
                            projection="orthographic", ortho_height=float(height))
    ours = rasterize_meshes(_batch(vertices, faces), camera, height, width).face_id[0, 0].numpy()
    expected = reference.rasterize_loops(screen, np.broadcast_to(5.0 + layer[:, None], (count, 3)), height, width)
    np.testing.assert_array_equal(ours, expected)


def test_compiled_kernels_give_the_same_fragments(monkeypatch):
    """The rasterizer's compiled steps (from their second sizeable call, see
    ``torchphong.compiled.run_kernel``), large triangles drawn tile by tile, give the eager
    fragments (every triangle on its rows) bit for bit: a batch of two images, one mesh
    crossing the near plane, small chunks."""
    sphere = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=3))
    near_cut = _batch(np.array([[-3.0, -2.0, 2.5], [3.0, -2.0, 2.5], [0.0, 2.5, -4.0]]), [[0, 1, 2]])
    meshes = MeshBatch.pack([[(sphere, {})], [(Mesh(near_cut.vertices, near_cut.faces, near_cut.vertex_normals), {})]])
    spec = dict(eye=[0, 0, 3.0], target=[0, 0, 0], up=[0, 1, 0], fov_y=90.0)
    camera = Camera.cat([_camera(CAMERAS[0], 40, 52), _camera(spec, 40, 52, near=1.0)])
    results = {}
    for setting in ("0", "1"):
        monkeypatch.setenv("TORCHPHONG_COMPILE", setting)
        results[setting] = rasterize_meshes(meshes, camera, 40, 52, chunk_pixels=700)
    eager, compiled = results["0"], results["1"]
    assert ({("kernel", f"raster.{name}") for name in ("screen", "triangles", "spans", "rows", "tiles", "winners")}
            <= {key[:2] for key in policy._compiled_configurations})
    assert compiled.mask.sum() > 500 and (compiled.face_id == len(sphere.faces)).any()  # both meshes drawn
    for name in ("face_id", "bary", "depth", "mask"):
        assert torch.equal(getattr(eager, name), getattr(compiled, name)), name


def test_compiled_interpolation_gives_the_eager_values(monkeypatch):
    """Interpolation compiled (one loop over every pixel) equals the eager gathers of the
    covered pixels bit for bit, background zeros included; values that need gradients get
    them (compiling or not)."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    meshes = _batch(sphere.vertices, sphere.faces)
    fragments = rasterize_meshes(meshes, _camera(CAMERAS[1], 30, 41), 30, 41)
    values = torch.cat([meshes.vertices, meshes.vertex_normals], dim=1).float()
    results = {}
    for setting in ("0", "1"):
        monkeypatch.setenv("TORCHPHONG_COMPILE", setting)
        results[setting] = interpolate(values, meshes.faces, fragments)
    assert fragments.mask.any() and not fragments.mask.all()
    assert torch.equal(results["0"], results["1"])
    learned = values.clone().requires_grad_()
    interpolate(learned, meshes.faces, fragments).sum().backward()  # TORCHPHONG_COMPILE=1 still
    assert learned.grad is not None and learned.grad.abs().sum() > 0


def test_uniform_materials_fill_the_covered_pixels_and_varying_ones_interpolate():
    """A material equal at every vertex is that value on the covered pixels (as interpolating
    it gives, to rounding); one that varies, or is learned, is interpolated per pixel."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    meshes = _batch(sphere.vertices, sphere.faces, {"kd": [0.8, 0.3, 0.2], "ks": 0.5})
    camera = _camera(dict(eye=[0, 0, 3.0], target=[0, 0, 0], up=[0, 1, 0], fov_y=50.0), 24, 20)
    fragments = rasterize_meshes(meshes, camera, 24, 20)
    gbuffer = gbuffer_from_fragments(fragments, meshes, camera, ["kd", "ks", "ka", "mask"])
    for name in ("kd", "ks"):
        torch.testing.assert_close(getattr(gbuffer, name), interpolate(meshes.materials[name], meshes.faces, fragments))
    assert torch.equal(gbuffer.ka, torch.zeros_like(gbuffer.kd))  # no mesh has ka
    varying = meshes.materials["kd"] * torch.linspace(0.5, 1.0, len(meshes.vertices), dtype=torch.float64)[:, None]
    learned = meshes.materials["ks"].clone().requires_grad_()
    meshes.materials.update(kd=varying, ks=learned)
    gbuffer = gbuffer_from_fragments(fragments, meshes, camera, ["kd", "ks"])
    assert torch.equal(gbuffer.kd, interpolate(varying, meshes.faces, fragments))
    gbuffer.ks.sum().backward()
    assert (learned.grad[:, 0] > 0).sum() > 1  # gradient reaches every visible vertex, not one row


def test_camera_projection_matches_kornia():
    """Clip coordinates are ``clip_from_view`` times kornia's view-space points, and depth is
    minus their view ``z``, for one camera and for a batch of cameras (each point by its own)."""
    import kornia

    cameras = [Camera.look_at([0.3, 0.2, 3.0], [0, 0, 0], [0, 1, 0], aspect=1.5, fov_y=50.0),
               Camera.look_at([-2.0, 1.0, -1.0], [0.1, 0, 0.2], [0, 0, 1], aspect=0.8, fov_y=30.0)]
    generator = torch.Generator().manual_seed(3)
    points = torch.rand(50, 3, generator=generator, dtype=torch.float64) * 4 - 2
    batch = torch.randint(0, 2, (50,), generator=generator)
    for camera, owner in ((cameras[0], torch.zeros_like(batch)), (Camera.cat(cameras), batch)):
        view = kornia.geometry.linalg.transform_points(camera.view_from_world.double()[owner], points[:, None])[:, 0]
        expected = (camera.clip_from_view.double()[owner]
                    @ kornia.geometry.conversions.convert_points_to_homogeneous(view)[:, :, None])[..., 0]
        clip, depth = camera.project(points, owner)
        torch.testing.assert_close(clip, expected, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(depth, -view[:, 2], rtol=1e-12, atol=1e-12)


def test_triangles_that_hold_no_pixel_centre_get_no_candidates():
    """A triangle whose box holds no pixel centre of the image (between centres, or off the
    image) keeps its place with an empty box, so no centre is a candidate of it, and the
    others are drawn as before."""
    def corners(points):  # screen pixels (x right, y down) of a 4 x 3 image -> clip, w = 1
        return [[2 * x / 4 - 1, 1 - 2 * y / 3, 0.0, 1.0] for x, y in points]

    between = corners([(1.6, 1.6), (1.9, 1.6), (1.6, 1.9)])  # inside the centres' 1x1 gap
    off_image = corners([(5.0, 0.0), (9.0, 0.0), (5.0, 3.0)])
    covering = corners([(0.0, 0.0), (4.0, 0.0), (0.0, 3.0)])
    clip = torch.tensor(between + off_image + covering, dtype=torch.float64)
    faces = torch.arange(9).view(3, 3)
    options = dict(height=3, width=4, near=torch.tensor([0.1], dtype=torch.float64),
                   far=torch.tensor([10.0], dtype=torch.float64), cull_backfaces=False, bary_dtype=torch.float32)
    tris, _ = raster._screen_triangles(clip, torch.ones(9, dtype=torch.float64), faces,
                                       torch.zeros(3, dtype=torch.int64), **options)
    assert sorted(zip(tris.source.tolist(), raster._box_cells(tris.box).tolist())) == [(0, 0), (1, 0), (2, 12)]
    fragments = rasterize(clip, torch.ones(9), faces, torch.zeros(3, dtype=torch.int64), batch_size=1,
                          height=3, width=4, near=options["near"], far=options["far"])
    assert set(fragments.face_id.unique().tolist()) == {-1, 2} and int(fragments.mask.sum()) == 6


def test_tiles_wholly_outside_an_edge_get_no_pair():
    """Drawn tile by tile, a thin diagonal triangle is paired only with tiles that its edges
    do not wholly exclude: far fewer than its box overlaps, and every tile that holds a
    centre inside it among them."""
    size, tile = 96, raster.TILE
    points = [(2.3, 1.7), (94.1, 90.2), (90.6, 95.4)]  # screen pixels, x right, y down
    clip = torch.tensor([[2 * x / size - 1, 1 - 2 * y / size, 0.0, 1.0] for x, y in points], dtype=torch.float64)
    one = torch.tensor([1.0], dtype=torch.float64)
    tris, _ = raster._screen_triangles(clip, torch.ones(3, dtype=torch.float64), torch.arange(3).view(1, 3),
                                       torch.zeros(1, dtype=torch.int64), height=size, width=size, near=one / 10,
                                       far=one * 10, cull_backfaces=False, bary_dtype=torch.float32)
    box = tris.box // tile
    tiles = -(-size // tile)
    paired, _, _, _ = raster._tile_pairs(tris, torch.arange(1), box, raster._box_cells(box), tiles, tiles)
    # Brute force: the tiles with a centre strictly inside all three edges (c has the fill rule).
    pixel = torch.arange(size)
    edges = tris.edges[0]  # (3, [a, b, c]) over pixel indices
    inside = ((edges[:, 0, None, None] * pixel[None, None, :] + edges[:, 1, None, None] * pixel[None, :, None]
               + edges[:, 2, None, None]) > 0).all(dim=0)  # (row, column)
    rows, columns = torch.nonzero(inside, as_tuple=True)
    covered = set(((rows // tile) * tiles + columns // tile).tolist())
    assert covered <= set(paired.tolist())
    assert len(paired) < raster._box_cells(box).item() / 3  # 30 of the 144 tiles in its box


def test_corners_far_outside_the_image_are_clipped_to_the_guard_band_without_cracks():
    """A quad whose four corners lie a billion pixels out, split along a diagonal through the
    image, under perspective: clipped to the guard band, its two halves cover every centre
    inside it exactly once (on the diagonal too), none outside, and the depth is the
    unclipped triangles' (their corners' edge functions would not be exact in float64)."""
    from fractions import Fraction

    height = width = 32
    # The diagonal (corners 0 and 2, at w = 1: their clip coordinates are exact) passes exactly
    # through the centres (16.5 + 3m, 12.5 + m).
    k = 987654321 + 37 / 256  # on the 1/256-pixel grid, with many bits
    screen = [(16.5 - 3 * k, 12.5 - k), (16 + 2e9, 12 - 3.1e9), (16.5 + 3 * k, 12.5 + k), (16 - 2.5e9, 12 + 2.9e9)]
    w = [1.0, 2.5, 1.0, 3.1]  # the view depth of each corner
    clip = torch.tensor([[(2 * x / width - 1) * d, (1 - 2 * y / height) * d, 0.0, d] for (x, y), d in zip(screen, w)],
                        dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    options = dict(batch_size=1, height=height, width=width, near=torch.tensor([0.5], dtype=torch.float64),
                   far=torch.tensor([10.0], dtype=torch.float64))
    fragments = rasterize(clip, torch.tensor(w, dtype=torch.float64), faces, torch.zeros(2, dtype=torch.int64),
                          count_coverage=True, **options)
    corners, depths = raster.face_corners(clip, faces), raster.face_corners(clip[:, 3], faces)
    near = torch.full((2,), 0.5, dtype=torch.float64)
    clips = raster._clipping_needed(corners, depths, near, height, width).tolist()
    pieces, _, source, _ = raster._clip(corners, depths, near, height, width, clips)
    x, y = raster.pixel_coordinates(pieces[..., 0], pieces[..., 1], pieces[..., 3], height, width)
    reach = raster.GUARD_BAND * (1 + 1e-9)
    assert len(source) > 2  # the faces were cut into pieces
    assert ((x >= -reach) & (x <= width + reach) & (y >= -reach) & (y <= height + reach)).all()

    # Where ray casting would put each centre (exact, in rationals), away from the quad's outline.
    exact = [(Fraction(x), Fraction(y)) for x, y in screen]

    def edge(a, b, p):
        return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])

    def side(a, b, p):  # signed distance in pixels
        return float(edge(a, b, p)) / math.hypot(float(b[0] - a[0]), float(b[1] - a[1]))

    outline = list(zip(exact, exact[1:] + exact[:1]))
    for row in range(height):
        for column in range(width):
            p = (Fraction(2 * column + 1, 2), Fraction(2 * row + 1, 2))
            distances = [side(a, b, p) for a, b in outline]
            if min(abs(d) for d in distances) < 0.01:
                continue
            inside = all(d < 0 for d in distances) or all(d > 0 for d in distances)
            assert int(fragments.coverage[0, 0, row, column]) == int(inside), (row, column)
            if inside:
                face = int(fragments.face_id[0, 0, row, column])
                a, b, c = (exact[i] for i in faces[face].tolist())
                area = edge(a, b, c)
                weights = [edge(b, c, p) / area / w[faces[face, 0]], edge(c, a, p) / area / w[faces[face, 1]],
                           edge(a, b, p) / area / w[faces[face, 2]]]
                depth = 1 / float(sum(weights))
                assert float(fragments.depth[0, 0, row, column]) == pytest.approx(depth, rel=1e-6)


def test_an_edge_between_corners_far_outside_the_image_has_no_crack():
    """Quads with corners 1e8-1e10 pixels out, split along a diagonal that passes exactly
    through pixel centres: each such centre is covered exactly once (edge functions of such
    corners, unclipped, are not exact in float64: about a third of these cases cracked)."""
    rng = np.random.default_rng(7)
    size, centre = 32, np.array([16.5, 14.5])
    for _ in range(40):
        k = int(rng.integers(10**8, 10**10)) + int(rng.integers(0, 256)) / 256  # on the 1/256-pixel grid
        step = np.array([(3, 1), (1, 2), (5, 3), (2, -1), (7, 4)][rng.integers(5)])
        across = np.array([-step[1], step[0]])
        screen = [centre - step * k, centre + step * k + across * 2 * k * rng.uniform(0.5, 1.5),
                  centre + step * k, centre - step * k - across * 2.5 * k * rng.uniform(0.5, 1.5)]
        clip = torch.tensor([[2 * x / size - 1, 1 - 2 * y / size, 0.0, 1.0] for x, y in screen], dtype=torch.float64)
        one = torch.ones(1, dtype=torch.float64)
        fragments = rasterize(clip, torch.ones(4, dtype=torch.float64), torch.tensor([[0, 1, 2], [0, 2, 3]]),
                              torch.zeros(2, dtype=torch.int64), batch_size=1, height=size, width=size, near=one / 2,
                              far=one * 10, count_coverage=True)
        on_diagonal = [centre + m * step for m in range(-size, size)]
        pixels = [(int(y), int(x)) for x, y in on_diagonal if 0 < x < size and 0 < y < size]
        assert len(pixels) >= 3
        assert [int(fragments.coverage[0, 0, row, column]) for row, column in pixels] == [1] * len(pixels), screen


def test_edge_functions_in_int64_as_on_a_gpu_give_the_same_fragments(drawn_by, monkeypatch):
    """The edge functions GPUs evaluate in int64 and CPUs in float64 are the same integers:
    a soup of triangles and a closed sphere (with its fill-rule ties), drawn with int64 edges
    on the CPU, give bitwise the fragments and coverage of the float64 ones."""
    rng = np.random.default_rng(3)
    camera = tp.Camera.look_at(torch.tensor([[0.2, 0.4, 3.0]], dtype=torch.float64), fov_y=50.0)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    scenes = [_batch(*_random_soup(rng)), _batch(sphere.vertices, sphere.faces)]
    for meshes in scenes:
        fragments = {}
        for dtype in (torch.float64, torch.int64):
            monkeypatch.setattr(raster, "edge_dtype", lambda device, dtype=dtype: dtype)
            fragments[dtype] = rasterize_meshes(meshes, camera, 61, 67, count_coverage=drawn_by == "rows")
        for name in ("face_id", "bary", "depth", "coverage"):
            a, b = (getattr(fragments[dtype], name) for dtype in fragments)
            assert (a is None and b is None) or torch.equal(a, b), name
