"""Shared fixtures: devices, dtypes and their tolerances, random scenes."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

import torchphong as tp

if os.environ.get("PYTEST_XDIST_WORKER"):
    # Each of pytest-xdist's worker processes (one per core) computes with one torch thread,
    # and so do the processes its tests start: torch's threads wait for each other at every
    # operation, and two processes of two threads each on two cores slow each other down.
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)

#: The devices the device-parametrised tests run on: CUDA is skipped where there is none.
DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(),
                                                                 reason="no CUDA device"))]

#: (rtol, atol) of a dtype's results against the float64 reference. float32 and float64
#: start from torch.testing.assert_close's defaults; the half types are evaluated in float32
#: and rounded once, so their error is the rounding of the output (and of the inputs, which
#: the tests round before computing the reference).
TOLERANCE = {
    torch.float64: (1e-7, 1e-7),
    torch.float32: (1.3e-6, 1e-5),
    torch.float16: (2e-3, 1e-3),
    torch.bfloat16: (1.6e-2, 1e-2),
}


@pytest.fixture(params=DEVICES)
def device(request) -> str:
    return request.param


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    np.random.seed(0)


@pytest.fixture(autouse=True)
def _no_background_compilation(monkeypatch):
    """No test starts a background compilation by the way (a loop of renders in an example
    would, and the compiler would go on beside the tests that follow): each starts with no
    work counted and thresholds out of reach; the tests of that rule set their own."""
    from torchphong import compiled

    monkeypatch.setattr(compiled, "_seen", {})
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_WORK", 1 << 62)
    monkeypatch.setattr(compiled, "BACKGROUND_MIN_ELEMENTS", 1 << 62)


def random_lights_json(rng: np.random.Generator, *, kinds=("ambient", "point", "spot", "directional"), count=2):
    """A JSON list of ``count`` lights of each kind, positions around a unit-ish scene."""
    lights = []
    for kind in kinds:
        for _ in range(count):
            if kind == "ambient":
                lights.append({"type": "ambient", "color": rng.uniform(0, 0.2, 3).tolist()})
                continue
            light = {"type": kind, "ambient": rng.uniform(0, 0.2, 3).tolist(),
                     "diffuse": rng.uniform(0, 1, 3).tolist(), "specular": rng.uniform(0, 1, 3).tolist()}
            if kind in ("point", "spot"):
                light["position"] = rng.uniform(-3, 3, 3).tolist()
                light["attenuation"] = rng.uniform(0.1, 1, 3).tolist()
            if kind in ("spot", "directional"):
                light["direction"] = rng.normal(size=3).tolist()
            if kind == "spot":
                light["cutoff"] = float(rng.uniform(20, 90))
                light["exponent"] = float(rng.uniform(0, 8))
            lights.append(light)
    return lights


def random_gbuffer_arrays(rng: np.random.Generator, height=6, width=7, *, background_fraction=0.25):
    """A one-frame synthetic G-buffer as ``H x W x C`` float32 arrays (the ``.npz`` layout)."""
    mask = (rng.uniform(size=(height, width, 1)) > background_fraction).astype(np.float32)
    normal = rng.normal(size=(height, width, 3))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    arrays = {
        "position": rng.uniform(-1, 1, (height, width, 3)),
        "normal": normal,
        "ka": rng.uniform(0, 1, (height, width, 3)),
        "kd": rng.uniform(0, 1, (height, width, 3)),
        "ks": rng.uniform(0, 1, (height, width, 3)),
        "shininess": rng.uniform(0, 100, (height, width, 1)),
        "mask": mask,
        "depth": rng.uniform(1, 5, (height, width, 1)),
        "eye": np.array([0.3, 0.2, 4.0]),
    }
    arrays = {k: (v * mask if v.ndim == 3 and k != "mask" else v).astype(np.float32) for k, v in arrays.items()}
    arrays["face_id"] = np.where(mask > 0, 0, -1).astype(np.int64)
    return arrays


def gbuffer_from_arrays(arrays: dict, dtype=torch.float32, device="cpu") -> tp.GBuffer:
    """The :class:`GBuffer` ``(1, C, H, W)`` of ``H x W x C`` arrays."""
    fields = {}
    for name, value in arrays.items():
        tensor = torch.from_numpy(np.asarray(value))
        if name == "eye":
            fields[name] = tensor.to(dtype)[None]
        elif name == "face_id":
            fields[name] = tensor.permute(2, 0, 1)[None]
        else:
            fields[name] = tensor.to(dtype).permute(2, 0, 1)[None].contiguous()
    return tp.GBuffer(**fields).to(device)


def assert_close_report(actual: np.ndarray, expected: np.ndarray, *, rtol: float, atol: float):
    """Elementwise ``|a - e| <= atol + rtol |e|``, reporting the worst value and where it is."""
    actual, expected = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    excess = np.abs(actual - expected) - (atol + rtol * np.abs(expected))
    worst = np.unravel_index(np.argmax(excess), excess.shape)
    assert excess[worst] <= 0, (
        f"max excess {excess[worst]:.3g} at {worst}: got {actual[worst]!r}, expected {expected[worst]!r}"
    )


def write_gbuffer_files(folder, rng: np.random.Generator, sizes, *, name="f{}"):
    """One random ``.npz`` G-buffer per ``(height, width)`` of ``sizes`` in ``folder`` (made),
    named ``name.format(i)``; their paths."""
    folder.mkdir(exist_ok=True)
    paths = []
    for i, size in enumerate(sizes):
        paths.append(folder / f"{name.format(i)}.npz")
        np.savez(paths[-1], **random_gbuffer_arrays(rng, *size))
    return paths
