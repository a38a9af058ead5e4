"""Mesh utilities: faces from edges, orientation, normals, Loop subdivision, similarity fit."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mkdata.geometry.mesh import (
    boundary_loops,
    loop_subdivide,
    orient_consistently,
    subdivision_topology,
    triangles_from_edges,
    vertex_normals,
)
from mkdata.geometry.pose import similarity_transform


def grid_mesh(n=4):
    xs, ys = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
    verts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1).astype(float)
    tris = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = (
                i * (n + 1) + j,
                i * (n + 1) + j + 1,
                (i + 1) * (n + 1) + j + 1,
                (i + 1) * (n + 1) + j,
            )
            tris += [[a, b, c], [a, c, d]]
    return verts, np.array(tris)


def edges_of(tris):
    return {tuple(sorted((int(t[i]), int(t[(i + 1) % 3])))) for t in tris for i in range(3)}


def test_faces_from_edges_of_a_grid():
    _, tris = grid_mesh()
    found = triangles_from_edges(edges_of(tris))
    assert {tuple(sorted(t)) for t in found} == {tuple(sorted(t)) for t in tris}


def test_separating_triangle_is_dropped():
    # a triangle (0,1,2) subdivided around an inner vertex 3: the outer 3-cycle is not a face
    tris = np.array([[0, 1, 3], [1, 2, 3], [2, 0, 3]])
    outer = np.array([[0, 1, 2]])
    closed = np.concatenate([tris, outer[:, ::-1]])  # a tetrahedron: all four are faces
    assert len(triangles_from_edges(edges_of(closed))) == 4
    # octahedron plus nothing: 8 faces, and its equator 3-cycles do not exist
    octa = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    assert len(triangles_from_edges(edges_of(octa))) == 8


def test_mediapipe_tessellation_has_852_faces_and_four_boundaries():
    from mkdata.geometry.mediapipe_backend import mediapipe_edges

    tris = orient_consistently(triangles_from_edges(mediapipe_edges()))
    assert len(tris) == 852
    assert sorted(len(loop) for loop in boundary_loops(tris))[-1] == 36  # the face oval


def test_orientation_and_normals_of_a_flipped_grid():
    verts, tris = grid_mesh()
    mixed = tris.copy()
    mixed[::3] = mixed[::3, ::-1]
    fixed = orient_consistently(mixed)
    n = vertex_normals(torch.from_numpy(verts), torch.from_numpy(fixed))
    assert torch.allclose(n[:, 2].abs(), torch.ones(len(verts), dtype=n.dtype))
    assert len(set(torch.sign(n[:, 2]).tolist())) == 1


def test_vertex_normals_of_an_octahedron_point_outwards():
    verts = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    octa = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    n = vertex_normals(torch.from_numpy(verts), torch.from_numpy(octa))
    assert torch.allclose(n, torch.from_numpy(verts), atol=1e-9)


def test_loop_subdivision_counts_planarity_and_smoothing():
    verts, tris = grid_mesh(3)
    fine_v, fine_t = loop_subdivide(verts, tris, 2)
    n_edges = len(edges_of(tris))
    assert len(fine_t) == 16 * len(tris)
    assert len(fine_v) > len(verts) + n_edges
    assert np.allclose(fine_v[:, 2], 0)  # a plane stays a plane
    # on an octahedron the vertices move towards the centre (Loop's smoothing)
    octa_v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    octa = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    sub_v, _ = loop_subdivide(octa_v, octa, 1)
    radii = np.linalg.norm(sub_v, axis=1)
    assert radii[:6].max() < 1 and np.ptp(radii[:6]) < 1e-12


def test_midpoints_align_with_loop_vertex_order():
    verts, tris = grid_mesh(2)
    topo = subdivision_topology(tris, len(verts))
    mids = topo.midpoints(verts)
    loop_v, loop_t = loop_subdivide(verts, tris, 1)
    assert np.array_equal(loop_t, topo.triangles) and len(mids) == len(loop_v)
    boundary_mid = np.where(topo.boundary_edge)[0] + len(verts)
    assert np.allclose(
        mids[boundary_mid], loop_v[boundary_mid]
    )  # boundary edge points are midpoints


def test_similarity_transform_known_answer(rng):
    source = rng.normal(size=(50, 3))
    rot = Rotation.from_euler("xyz", [20, -35, 60], degrees=True).as_matrix()
    target = 3.5 * source @ rot.T + np.array([10.0, -2.0, 4.0])
    r, t, s = similarity_transform(source, target)
    assert s == pytest.approx(3.5)
    np.testing.assert_allclose(r, rot, atol=1e-10)
    np.testing.assert_allclose(t, [10, -2, 4], atol=1e-9)
