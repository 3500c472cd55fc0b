"""The examples run, and the analytic sphere they start from is exact."""

from __future__ import annotations

import json
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong.exr_gbuffer import load_mapping


def test_analytic_sphere_example(tmp_path, monkeypatch):
    out = tmp_path / "sphere.npz"
    monkeypatch.setattr(sys, "argv", ["analytic_sphere.py", "-o", str(out), "--size", "16"])
    runpy.run_path("examples/analytic_sphere.py", run_name="__main__")
    gbuffer = tp.load_gbuffer(out)
    assert gbuffer.position.shape == (1, 3, 16, 16) and 0 < gbuffer.mask.sum() < 256


def test_sphere_gbuffer_is_exact():
    """Hit points lie on the sphere and on their pixel's ray; normals are radial; misses are misses."""
    g = tp.sphere_gbuffer(center=(0.2, -0.1, 0.3), radius=0.8, eye=(1.0, 2.0, 4.0), target=(0.0, 0.0, 0.0),
                          fov_y=50.0, height=21, width=30)
    hit = g.mask[0, 0] > 0
    p = g.position[0].permute(1, 2, 0)[hit]
    center = torch.tensor([0.2, -0.1, 0.3], dtype=torch.float64)
    torch.testing.assert_close((p - center).norm(dim=-1), torch.full((len(p),), 0.8, dtype=torch.float64))
    torch.testing.assert_close(g.normal[0].permute(1, 2, 0)[hit], (p - center) / 0.8)
    directions, forward = tp.camera.pixel_rays_world((1.0, 2.0, 4.0), (0, 0, 0), (0, 1, 0), 50.0, 21, 30)
    eye = torch.tensor([1.0, 2.0, 4.0], dtype=torch.float64)
    along = torch.linalg.cross(p - eye, directions[hit], dim=-1)
    assert along.abs().max() < 1e-12  # on the pixel's ray
    torch.testing.assert_close(g.depth[0, 0][hit], (p - eye) @ forward)
    # A pixel misses exactly when its ray passes farther than the radius from the centre.
    offset = eye - center
    closest = (offset - (directions @ offset)[..., None] * directions).norm(dim=-1)
    np.testing.assert_array_equal(hit.numpy(), (closest <= 0.8).numpy())


def test_pixel_rays_follow_the_conventions():
    """Row 0 is the top; the centre of an odd image looks at the target; fov_y is the full angle."""
    directions, forward = tp.camera.pixel_rays_world((0, 0, 5), (0, 0, 0), (0, 1, 0), 90.0, 3, 5)
    torch.testing.assert_close(directions[1, 2], torch.tensor([0.0, 0, -1], dtype=torch.float64))
    assert directions[0, 2, 1] > 0 and directions[2, 2, 1] < 0  # top row looks up
    assert directions[1, 0, 0] < 0 and directions[1, 4, 0] > 0  # column 0 looks left
    # Row 0's centre is at y = 1 - 1/3 on the image plane at z = -1 (tan 45 = 1).
    top = directions[0, 2]
    assert abs(top[1] / -top[2] - 2 / 3) < 1e-12


def test_readme_figures(tmp_path):
    namespace = runpy.run_path("examples/readme_figures.py")
    scene = tmp_path / "scene.json"
    document = json.loads(open("examples/scene.json").read())
    document["image"].update(width=24, height=16)
    document["meshes"] = [m for m in document["meshes"] if "primitive" in m]
    scene.write_text(json.dumps(document))
    namespace["main"](["--scene", str(scene), "--out", str(tmp_path / "docs")])
    import kornia

    modes = kornia.io.load_image(tmp_path / "docs" / "modes.png", kornia.io.ImageLoadType.RGB8)
    views = kornia.io.load_image(tmp_path / "docs" / "gbuffer.png", kornia.io.ImageLoadType.RGB8)
    assert modes.shape == (3, 16, 72) and views.shape == (3, 16, 72)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A small scene's ONNX model and its rendered G-buffer and image."""
    pytest.importorskip("onnxruntime")
    from torchphong.export.export_shading import export_shading

    folder = tmp_path_factory.mktemp("onnx_examples")
    document = json.loads(open("examples/scene.json").read())
    document["image"].update(width=40, height=30)
    document["meshes"] = [m for m in document["meshes"] if "primitive" in m]
    scene = tp.load_scene(document)
    export_shading(scene, folder / "shade.onnx")
    image, gbuffer = tp.render_with_gbuffer(scene)
    gbuffer.save(folder / "g.npz")
    return folder, image


@pytest.mark.xdist_group("onnx_examples")  # one export for both (--dist loadgroup)
def test_onnx_relight_example_needs_no_torch(exported):
    folder, image = exported
    script = ("import runpy, sys; sys.argv = ['onnx_relight.py', sys.argv[1], sys.argv[2], '-o', sys.argv[3]]; "
              "runpy.run_path('examples/onnx_relight.py', run_name='__main__'); "
              "assert 'torch' not in sys.modules, 'torch was imported'")
    done = subprocess.run([sys.executable, "-c", script, str(folder / "shade.onnx"), str(folder / "g.npz"),
                           str(folder / "relit.png")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    import kornia

    png = kornia.io.load_image(folder / "relit.png", kornia.io.ImageLoadType.RGB8)
    from torchphong.image_io import srgb8

    assert (png.int() - srgb8(image[0]).int()).abs().max() <= 1


@pytest.mark.xdist_group("onnx_examples")  # one export for both (--dist loadgroup)
def test_onnx_srgb_chain_example(exported):
    folder, image = exported
    namespace = runpy.run_path("examples/onnx_srgb_chain.py")
    chained = namespace["main"]([str(folder / "shade.onnx"), str(folder / "g.npz"), "-o", str(folder / "c.npy")])
    import kornia

    expected = kornia.color.linear_rgb_to_rgb(image)[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(chained, expected, atol=1e-4)


def test_fit_lights_converges(capsys):
    """Inverse rendering, tiny: the image error falls by the stated factors, the recovered
    lights land near the truth, the shape moves towards the target, gradients stay finite."""
    result = runpy.run_path("examples/fit_lights.py")["main"](
        ["--size", "32", "--steps", "250", "--shape-steps", "60", "--subdivisions", "2"])
    assert "| position |" in capsys.readouterr().out
    lights, shape = result["lights"], result["shape"]
    assert lights["finite_gradients"] and shape["finite_gradients"]
    assert lights["losses"][-1] < lights["losses"][0] / 100  # 500x measured at this size
    recovered, true = lights["recovered"], lights["true"]
    assert (recovered["position"] - true["position"]).norm(dim=1).max() < 0.4  # from 1.3-1.7 away
    assert (recovered["kd"] - true["kd"]).abs().max() < 0.15
    assert 40 < recovered["shininess"].item() < 200  # from 30; true 120
    assert shape["losses"][-1] < shape["losses"][0] / 5
    assert shape["radius_rmse_end"] < shape["radius_rmse_start"] / 1.5


def test_fit_multiview_converges(capsys):
    """The multi-view fit, small: the silhouettes meet (IoU 0.996 at this size, from 0.85),
    the image error falls 20x or more, the light moves towards the truth."""
    result = runpy.run_path("examples/fit_multiview.py")["main"](["--quick"])
    assert "silhouette IoU" in capsys.readouterr().out
    before, after = result["iou"]
    assert 0.75 < before < 0.9 and after > 0.98
    assert result["mse"][1] < result["mse"][0] / 20
    truth, start = torch.tensor([2.5, 3.0, 2.5]), torch.tensor([1.5, 3.5, 3.0])
    assert (torch.tensor(result["light"]) - truth).norm() < (start - truth).norm() / 2


def test_gallery_assets_are_what_the_gallery_says(tmp_path):
    """make_assets writes the committed assets' kinds: each loads with the property its
    row of the gallery shows."""
    runpy.run_path("examples/gallery/make_assets.py")["main"](["--out", str(tmp_path)])
    for name in ("barrel.obj", "barrel.mtl"):  # the text files, written here alone, are the committed ones
        assert (tmp_path / name).read_text() == Path("examples/gallery", name).read_text(), name
    from torchphong.mesh import has_file_normals, load_mesh_file

    barrel, = load_mesh_file(tmp_path / "barrel.obj")
    assert set(barrel.textures) == {"kd", "ks"} and barrel.material["shininess"] == 40
    truck = load_mesh_file(tmp_path / "truck.glb")
    assert len(truck) == 4 and len({id(m.textures["kd"]) for m in truck}) == 3
    import trimesh

    scan = trimesh.load(tmp_path / "scan.ply", process=False)
    assert not has_file_normals(scan) and not scan.is_watertight
    gem, = load_mesh_file(tmp_path / "gem.glb")
    assert len(gem.vertices) == 3 * len(gem.faces)  # split: hard edges kept


def test_gallery_page_shows_the_gem_scene_as_it_is():
    page = Path("docs/gallery.md").read_text()
    shown = page[page.index("```json") + len("```json"):].split("```")[0]
    assert json.loads(shown) == json.loads(Path("examples/gallery/gem.json").read_text())


def test_the_sample_exr_frames_read_back_as_their_gbuffers(tmp_path):
    """The EXR frames that examples/sample_exr.py writes read back, by their pass names alone
    and through the mapping it writes, as the sphere G-buffers they hold, eye included."""
    pytest.importorskip("OpenEXR")
    namespace = runpy.run_path(str(Path(__file__).resolve().parents[1] / "examples" / "sample_exr.py"))
    namespace["main"]([str(tmp_path / "exr"), "--frames", "2", "--size", "24", "--mapping", str(tmp_path / "m.json")])
    mapping = load_mapping(tmp_path / "m.json")
    for frame in range(2):
        eye = namespace["eye_of"](frame, 2)
        expected = tp.sphere_gbuffer(eye=eye, height=24, width=24, kd=(0.8, 0.3, 0.2), ks=(0.5, 0.5, 0.5),
                                     dtype=torch.float32)
        for read in (tp.load_gbuffer(tmp_path / "exr" / f"frame_{frame:04d}.exr"),
                     tp.load_gbuffer(tmp_path / "exr" / f"frame_{frame:04d}.exr", mapping)):
            for name in ("position", "normal", "kd", "ks", "mask"):
                torch.testing.assert_close(getattr(read, name), getattr(expected, name), rtol=1e-6, atol=1e-6)
            torch.testing.assert_close(read.eye.double(), torch.tensor([eye], dtype=torch.float64), rtol=1e-5,
                                       atol=1e-5)
