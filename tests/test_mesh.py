"""Meshes through trimesh: normals as the lecture defines them, file normals, colours, transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

import torchphong as tp
from torchphong.mesh import Mesh, MeshBatch, average_vertex_normals, face_normals, load_mesh_file


def test_average_vertex_normals_are_normalised_face_averages():
    box = trimesh.creation.box()
    vertices, faces = torch.tensor(box.vertices), torch.tensor(box.faces)
    normals = average_vertex_normals(vertices, faces)
    per_face = face_normals(vertices, faces)
    for v in range(len(vertices)):
        adjacent = per_face[(faces == v).any(dim=1)]
        expected = adjacent.sum(0) / adjacent.sum(0).norm()
        torch.testing.assert_close(normals[v], expected)


def test_vertex_normals_are_plain_averages_of_unit_face_normals_welded():
    """Closed form: a vertex shared by a small face (normal +z) and a face 14x its area
    (normal at 45 degrees) gets the bisector, at 22.5 degrees, not the area-weighted
    direction; its duplicate at the same position gets the same normal."""
    vertices = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -10, 10], [0, 0, 0]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [4, 3, 1]])  # the second face uses the duplicate of vertex 0
    normals = average_vertex_normals(vertices, faces)
    bisector = torch.tensor([0.0, math.sin(math.pi / 8), math.cos(math.pi / 8)], dtype=torch.float64)
    torch.testing.assert_close(normals[0], bisector)
    torch.testing.assert_close(normals[4], bisector)
    torch.testing.assert_close(normals[2], torch.tensor([0.0, 0, 1], dtype=torch.float64))  # one face only


def test_face_normals_of_degenerate_faces_are_zero():
    vertices = torch.tensor([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], dtype=torch.float64)
    normals = face_normals(vertices, torch.tensor([[0, 1, 2], [0, 1, 3]]))
    assert normals[0].tolist() == [0, 0, 0] and normals[1].tolist() == [0, 0, 1]


def test_transform_and_mirror_keep_front_faces_outward():
    sphere = trimesh.creation.icosphere(subdivisions=1)
    mirror = np.diag([-2.0, 1.0, 1.0, 1.0])
    mirror[:3, 3] = [1, 2, 3]
    mesh = Mesh.from_trimesh(sphere, transform=mirror)
    outward = face_normals(mesh.vertices, mesh.faces)
    centroids = mesh.vertices[mesh.faces].mean(1) - torch.tensor([1.0, 2, 3], dtype=torch.float64)
    assert ((outward * centroids).sum(-1) > 0).all()
    torch.testing.assert_close(mesh.vertices[0], torch.tensor(sphere.vertices[0] * [-2, 1, 1] + [1, 2, 3]))


def test_file_normals_and_vertex_colours(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=1)
    custom = trimesh.unitize(np.random.default_rng(0).normal(size=sphere.vertices.shape))
    sphere.vertex_normals = custom
    sphere.visual.vertex_colors = np.tile([255, 128, 0, 255], (len(sphere.vertices), 1))
    sphere.export(tmp_path / "s.ply")
    [mesh] = load_mesh_file(tmp_path / "s.ply", vertex_normals="file")
    torch.testing.assert_close(mesh.vertex_normals, torch.tensor(custom), atol=1e-6, rtol=0)
    torch.testing.assert_close(mesh.vertex_colors[0], torch.tensor([1.0, 128 / 255, 0.0], dtype=torch.float64))
    batch = MeshBatch.pack([[(mesh, {"kd": 0.3, "ks": 0.0})]])
    torch.testing.assert_close(batch.materials["kd"], mesh.vertex_colors)  # colours are kd
    assert "ks" not in batch.materials  # no mesh is specular: structurally absent
    plain = trimesh.creation.icosphere(subdivisions=1)
    plain.export(tmp_path / "plain.stl")
    with pytest.raises(tp.InputError, match="has no vertex normals"):
        load_mesh_file(tmp_path / "plain.stl", vertex_normals="file")


def test_scene_files_with_several_meshes(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(), transform=trimesh.transformations.translation_matrix([2, 0, 0]))
    scene.add_geometry(trimesh.creation.icosphere(subdivisions=1))
    scene.export(tmp_path / "two.glb")
    meshes = load_mesh_file(tmp_path / "two.glb")
    assert sorted(len(m.faces) for m in meshes) == [12, 80]
    box = next(m for m in meshes if len(m.faces) == 12)
    assert box.vertices[:, 0].mean().item() == pytest.approx(2.0)


def test_bad_files(tmp_path):
    (tmp_path / "junk.obj").write_text("this is not\na mesh\n")
    with pytest.raises(tp.InputError, match="junk.obj"):
        load_mesh_file(tmp_path / "junk.obj")


def test_padded_and_packed_are_inverse():
    a = Mesh.from_trimesh(trimesh.creation.box())
    b = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=1))
    batch = MeshBatch.pack([[(a, {})], [(b, {}), (a, {})]])
    padded = batch.padded(batch.vertices, batch.vertex_batch)
    assert padded.shape == (2, 3, 42 + 8)
    torch.testing.assert_close(batch.packed(padded, batch.vertex_batch), batch.vertices)
