"""The relight job on Ray Data, on a local Ray instance started here (no external cluster):
its outputs equal the single-process run's, it resumes by output existence, and a damaged
frame is reported without losing the rest."""

from __future__ import annotations

import json

import numpy as np
import pytest

import torchphong as tp
from torchphong.cli import main
from torchphong.random_lights import RandomLights
from torchphong.relight_job import run_relight

from .conftest import random_lights_json, write_gbuffer_files

ray = pytest.importorskip("ray")
pytest.importorskip("ray.data")

from torchphong.ray_relight import run_relight_on_ray  # noqa: E402

#: One local Ray for the module: its tests run in one worker (``--dist loadgroup``).
pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


@pytest.fixture
def frames(tmp_path):
    folder = tmp_path / "in"
    write_gbuffer_files(folder, np.random.default_rng(5), [(4, 5) if i % 2 else (3, 6) for i in range(7)])
    (folder / "broken.npz").write_bytes(b"not a zip")
    spec = {"lights": [{"type": "point", "position": {"uniform": [[-2, 1, 2], [2, 3, 4]]}, "color": 1},
                       {"type": "ambient", "color": {"uniform": [0.0, 0.1]}}]}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    return tmp_path, folder


def _images(folder):
    return {p.name: (np.load(p) if p.suffix == ".npy" else p.read_text()) for p in sorted(folder.iterdir())}


def test_ray_equals_the_single_process_run_and_resumes(local_ray, frames):
    root, folder = frames
    variants = [tp.load_lights(random_lights_json(np.random.default_rng(k))) for k in range(2)]
    for variant_source in (variants, RandomLights.load(root / "spec.json", count=2, seed=3)):
        single = run_relight([folder], variant_source, root / "single", fmt="npy", progress=False, compile=False,
                             overwrite=True)
        on_ray = run_relight_on_ray([folder], variant_source, root / "ray", fmt="npy", batch_size=3, overwrite=True)
        assert on_ray.written == single.written == 14
        assert list(on_ray.failed) == list(single.failed) == [str(folder / "broken.npz")]
        expected, got = _images(root / "single"), _images(root / "ray")
        assert expected.keys() == got.keys()
        for name, value in expected.items():
            if name.endswith(".npy"):
                np.testing.assert_allclose(got[name], value, rtol=1e-6, atol=1e-7)
            else:
                assert json.loads(got[name]) == json.loads(value)  # the same random lights
    # Resumable by output existence: remove two images, and only those are redone.
    (root / "ray" / "f1_0.npy").unlink()
    (root / "ray" / "f4_1.npy").unlink()
    resumed = run_relight_on_ray([folder], variant_source, root / "ray", fmt="npy")
    assert resumed.written == 2 and resumed.skipped == 12


def test_cli_ray(local_ray, frames, capsys):
    root, folder = frames
    (root / "lights.json").write_text(json.dumps([{"type": "directional", "direction": [0, 0, -1], "color": 1}]))
    status = main(["relight", str(folder), "--lights", str(root / "lights.json"), "-o", str(root / "out"),
                   "--format", "npy", "--ray"])
    assert status == 1 and "broken.npz" in capsys.readouterr().err  # the damaged frame, reported
    assert sorted(p.name for p in (root / "out").iterdir()) == [f"f{i}.npy" for i in range(7)]
    assert main(["relight", str(folder), "--lights", str(root / "lights.json"), "-o", str(root / "x"), "--ray",
                 "--workers", "2"]) == 2


def test_a_failed_check_on_the_driver_writes_nothing(local_ray, frames):
    root, folder = frames
    arrays = dict(np.load(folder / "f0.npz"))
    del arrays["normal"]
    np.savez(folder / "no_normal.npz", **arrays)
    lights = [tp.load_lights([{"type": "ambient", "color": 0.1}])]
    with pytest.raises(tp.InputError, match="no_normal.npz: G-buffer has no 'normal' array"):
        run_relight_on_ray([folder], lights, root / "out", fmt="npy")
    assert not (root / "out").exists()


def test_each_task_shades_on_one_thread_and_writes_its_own_frames(frames, monkeypatch):
    """Ray runs one task per CPU, so a task's shading uses one thread (called here directly);
    a task reads its block's frames itself and hands back one small row per frame."""
    import torch

    from torchphong.ray_relight import _RelightBlock
    from torchphong.relight_job import FrameFiles, RelightJob, Shader

    root, folder = frames
    shader = Shader([tp.load_lights([{"type": "ambient", "color": 0.1}])], {}, "cpu", torch.float32, False, 1 << 16)
    job = RelightJob.plan([folder / "f0.npz", folder / "f2.npz", folder / "broken.npz"], shader, root / "out",
                          fmt="npy", batch_size=1, overwrite=False, mapping=None)
    threads = []
    monkeypatch.setattr(shader, "write", lambda frames, *args: threads.append(torch.get_num_threads()) or len(frames))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        result = _RelightBlock(FrameFiles(job.pending), shader, job.wanted, 2)({"id": np.arange(len(job.pending))})
    finally:
        torch.set_num_threads(before)
    assert threads == [1]  # f0 and f2 (one size) in one batch of 2, on one thread
    assert result["written"].tolist() == [2, 0] and result["index"].tolist() == [0, 1]
    assert result["error"].tolist() == ["", ""]
    assert len(job.summary.failed) == 1  # broken.npz: found by the plan on the driver, never sent to a task


@pytest.mark.parametrize("cpus", [1, 2, 16])
@pytest.mark.parametrize("frames", [1, 3, 31, 32, 33, 1000, 100_000])
def test_blocks_keep_every_cpu_busy_and_each_task_short(frames, cpus):
    from torchphong.ray_relight import MAX_FRAMES_PER_TASK, TASKS_PER_CPU, task_count

    tasks = task_count(frames, cpus)
    assert 1 <= tasks <= frames
    assert tasks >= min(frames, TASKS_PER_CPU * cpus)  # a CPU that ends early takes another task
    assert -(-frames // tasks) <= MAX_FRAMES_PER_TASK  # the largest block
