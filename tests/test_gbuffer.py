"""The G-buffer type and its .npz file (docs/gbuffer-file.md)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchphong as tp
from torchphong._checks import InputError
from torchphong.gbuffer import inspect_gbuffer

from .conftest import gbuffer_from_arrays, random_gbuffer_arrays


def test_save_load_roundtrip(tmp_path):
    arrays = random_gbuffer_arrays(np.random.default_rng(0), 5, 4)
    path = tmp_path / "frame.npz"
    gbuffer_from_arrays(arrays).save(path)
    with np.load(path) as written:
        for name, value in arrays.items():
            np.testing.assert_array_equal(written[name], value)
            assert written[name].dtype == (np.int64 if name == "face_id" else np.float32)
    loaded = tp.load_gbuffer(path)
    assert loaded.position.shape == (1, 3, 5, 4) and loaded.eye.shape == (1, 3) and loaded.face_id.dtype == torch.int64
    assert inspect_gbuffer(path) == (5, 4)
    assert not list(tmp_path.glob(".*partial*"))


@pytest.mark.parametrize("save", [np.savez, np.savez_compressed], ids=["stored", "deflated"])
@pytest.mark.parametrize("layout", ["C", "F"])
@pytest.mark.parametrize("stored_dtype", ["<f4", ">f4", "<f8", ">f2", "<i2", "|u1"])
def test_arrays_load_as_numpy_reads_them(tmp_path, save, layout, stored_dtype):
    """Every array, in either byte order, memory order, dtype and zip method, loads as the
    values ``np.load`` reads (float32; ``face_id`` int64), ``(1, C, H, W)``."""
    arrays = random_gbuffer_arrays(np.random.default_rng(1), 5, 4)
    written = {name: np.asarray(value.astype(stored_dtype), order=layout) for name, value in arrays.items()}
    save(tmp_path / "frame.npz", **written)
    loaded = tp.load_gbuffer(tmp_path / "frame.npz")
    with np.load(tmp_path / "frame.npz") as expected:
        for name in expected.files:
            value = getattr(loaded, name)
            reference = torch.from_numpy(expected[name].astype(np.float64))
            reference = reference[None] if name == "eye" else reference.permute(2, 0, 1)[None]
            assert value.dtype == (torch.int64 if name == "face_id" else torch.float32)
            assert value.shape == reference.shape
            torch.testing.assert_close(value.double(), reference.to(value.dtype).double(), rtol=0, atol=0)


def test_unknown_arrays_ignored_and_materials_default(tmp_path):
    arrays = random_gbuffer_arrays(np.random.default_rng(0), 3, 3)
    minimal = {k: arrays[k] for k in ("position", "normal", "mask", "eye")}
    np.savez(tmp_path / "f.npz", **minimal, albedo_from_elsewhere=np.zeros((3, 3, 3)))
    loaded = tp.load_gbuffer(tmp_path / "f.npz")
    assert (loaded.kd == 1).all() and (loaded.ka == 0).all() and (loaded.ks == 0).all() and (loaded.shininess == 1).all()


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.pop("normal"), "G-buffer has no 'normal' array"),
        (lambda a: a.pop("eye"), "G-buffer has no 'eye' array"),
        (lambda a: a.update(kd=np.zeros((2, 3, 3), np.float32)), r"'kd' is 2 x 3, other arrays are 3 x 3"),
        (lambda a: a.update(normal=np.zeros((3, 3, 2), np.float32)), r"'normal' must be H x W x 3"),
        (lambda a: a.update(eye=np.zeros(4, np.float32)), r"'eye' must be 3 numbers, got shape \(4,\)"),
    ],
)
def test_raises_naming_file_and_array(tmp_path, change, message):
    arrays = random_gbuffer_arrays(np.random.default_rng(0), 3, 3)
    change(arrays)
    path = tmp_path / "broken.npz"
    np.savez(path, **arrays)
    with pytest.raises(InputError, match="broken.npz: " + message):
        tp.load_gbuffer(path)


def test_raises_on_unreadable(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz: not a readable"):
        tp.load_gbuffer(tmp_path / "junk.npz")
    with pytest.raises(InputError, match="missing.npz"):
        tp.load_gbuffer(tmp_path / "missing.npz")
    with pytest.raises(InputError, match="one frame"):
        tp.GBuffer.cat([tp.sphere_gbuffer(height=2, width=2)] * 2).save(tmp_path / "two.npz")


def test_rows_cat_and_saturating_cast():
    g = tp.sphere_gbuffer(height=6, width=5, ks=(1, 1, 1), shininess=1e5)
    assert g.rows(2, 4).position.shape == (1, 3, 2, 5) and g.rows(2, 4).eye.shape == (1, 3)
    assert tp.GBuffer.cat([g, g]).batch_size == 2
    half = g.to(dtype=torch.float16)
    assert half.shininess.dtype == torch.float16 and half.face_id.dtype == torch.int64
    assert torch.isfinite(half.shininess).all() and half.shininess.max() == 65504
