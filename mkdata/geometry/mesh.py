"""Triangle-mesh utilities: triangles from an edge graph, orientation, normals, Loop subdivision."""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass
from itertools import combinations

import numpy as np
import torch


def triangles_from_edges(edges: list[tuple[int, int]] | set) -> np.ndarray:
    """Recover the faces of a triangulated surface from its undirected edge list.

    Every 3-cycle of the graph is a candidate; a 3-cycle whose three edges each belong to three
    candidates is a separating triangle (not a face) and is dropped. In a manifold triangulation
    the rest are exactly the faces.

    Returns:
        (F, 3) int64 triangles, unoriented (sorted vertex ids).
    """
    undirected = {tuple(sorted(e)) for e in edges}
    neighbours: dict[int, set[int]] = defaultdict(set)
    for a, b in undirected:
        neighbours[a].add(b)
        neighbours[b].add(a)
    cycles = set()
    for a, b in undirected:
        for c in neighbours[a] & neighbours[b]:
            cycles.add(tuple(sorted((a, b, c))))
    count: dict[tuple[int, int], int] = defaultdict(int)
    for tri in cycles:
        for edge in combinations(tri, 2):
            count[edge] += 1
    faces = [t for t in cycles if not all(count[e] >= 3 for e in combinations(t, 2))]
    return np.array(sorted(faces), dtype=np.int64)


def orient_consistently(triangles: np.ndarray) -> np.ndarray:
    """Flip triangles so that neighbours traverse their shared edge in opposite directions.

    Works per connected component by breadth-first search; the orientation of each component's
    first triangle is kept (orient the whole mesh afterwards with a normal test).
    """
    triangles = np.array(triangles, dtype=np.int64, copy=True)
    edge_faces: dict[tuple[int, int], list[int]] = defaultdict(list)
    for f, tri in enumerate(triangles):
        for i in range(3):
            edge_faces[tuple(sorted((tri[i], tri[(i + 1) % 3])))].append(f)
    visited = np.zeros(len(triangles), dtype=bool)
    for seed in range(len(triangles)):
        if visited[seed]:
            continue
        visited[seed] = True
        queue = deque([seed])
        while queue:
            f = queue.popleft()
            tri = triangles[f]
            for i in range(3):
                a, b = int(tri[i]), int(tri[(i + 1) % 3])
                for g in edge_faces[tuple(sorted((a, b)))]:
                    if visited[g]:
                        continue
                    other = [int(v) for v in triangles[g]]
                    directed = {(other[k], other[(k + 1) % 3]) for k in range(3)}
                    if (a, b) in directed:  # same direction: flip g
                        triangles[g] = triangles[g][::-1]
                    visited[g] = True
                    queue.append(g)
    return triangles


def boundary_loops(triangles: np.ndarray) -> list[list[int]]:
    """Closed boundary loops of an oriented manifold mesh, each as an ordered vertex list."""
    count: dict[tuple[int, int], int] = defaultdict(int)
    directed = []
    for tri in triangles:
        for i in range(3):
            a, b = int(tri[i]), int(tri[(i + 1) % 3])
            count[tuple(sorted((a, b)))] += 1
            directed.append((a, b))
    nxt = {a: b for a, b in directed if count[tuple(sorted((a, b)))] == 1}
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(loop)
    return loops


def face_normals(vertices: torch.Tensor, triangles: torch.Tensor) -> torch.Tensor:
    """Unnormalised face normals (twice the area), (..., V, 3) x (F, 3) -> (..., F, 3)."""
    v0 = vertices[..., triangles[:, 0], :]
    v1 = vertices[..., triangles[:, 1], :]
    v2 = vertices[..., triangles[:, 2], :]
    return torch.linalg.cross(v1 - v0, v2 - v0, dim=-1)


def vertex_normals(vertices: torch.Tensor, triangles: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals.

    Args:
        vertices: (..., V, 3) positions in any right-handed frame.
        triangles: (F, 3) int64 vertex ids, counter-clockwise seen from the side the normal
            points to.

    Returns:
        (..., V, 3) unit normals (zero for isolated vertices).
    """
    fn = face_normals(vertices, triangles)
    normals = torch.zeros_like(vertices)
    for k in range(3):
        normals = normals.index_add(-2, triangles[:, k], fn)
    return torch.nn.functional.normalize(normals, dim=-1, eps=1e-12)


@dataclass(frozen=True)
class Subdivision:
    """One level of subdivision: new vertices are the old ones followed by one per edge.

    Attributes:
        triangles: (4F, 3) triangles of the finer mesh.
        edges: (E, 2) the edges of the coarse mesh, in the order of the new edge vertices.
        boundary_edge: (E,) bool, edge belongs to one triangle only.
    """

    triangles: np.ndarray
    edges: np.ndarray
    boundary_edge: np.ndarray

    def midpoints(self, values: np.ndarray | torch.Tensor):
        """Linear subdivision of per-vertex values (..., V, C) -> (..., V + E, C)."""
        mid = 0.5 * (values[..., self.edges[:, 0], :] + values[..., self.edges[:, 1], :])
        cat = torch.cat if isinstance(values, torch.Tensor) else np.concatenate
        return cat([values, mid], -2) if cat is torch.cat else cat([values, mid], axis=-2)


def subdivision_topology(triangles: np.ndarray, n_vertices: int) -> Subdivision:
    """Connectivity of a 1-to-4 split (shared by Loop and midpoint subdivision)."""
    triangles = np.asarray(triangles, dtype=np.int64)
    pairs = np.sort(
        np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1
    )
    edges, inverse, counts = np.unique(pairs, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(3, -1).T + n_vertices  # (F, 3): ids of the edge vertices 01, 12, 20
    a, b, c = triangles.T
    ab, bc, ca = inverse.T
    fine = np.stack(
        [
            np.stack([a, ab, ca], 1),
            np.stack([ab, b, bc], 1),
            np.stack([ca, bc, c], 1),
            np.stack([ab, bc, ca], 1),
        ],
        axis=1,
    ).reshape(-1, 3)
    return Subdivision(triangles=fine, edges=edges, boundary_edge=counts == 1)


def loop_subdivide(
    vertices: np.ndarray, triangles: np.ndarray, levels: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Loop subdivision (Loop 1987) with the standard boundary rules.

    Vertex order: after each level, the old vertices keep their ids and the edge vertices follow
    in the order of :func:`subdivision_topology`, so values carried by midpoint subdivision
    (UVs) stay aligned with the Loop positions.

    Args:
        vertices: (V, 3) positions.
        triangles: (F, 3) triangles.
        levels: number of 1-to-4 refinements.

    Returns:
        (V', 3) positions and (4^levels F, 3) triangles.
    """
    verts = np.asarray(vertices, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    for _ in range(levels):
        topo = subdivision_topology(tris, len(verts))
        verts = _loop_positions(verts, tris, topo)
        tris = topo.triangles
    return verts, tris


def _loop_positions(verts: np.ndarray, tris: np.ndarray, topo: Subdivision) -> np.ndarray:
    n = len(verts)
    # opposite vertices of each edge, for the interior 3/8-1/8 rule
    opposite_sum = np.zeros((len(topo.edges), 3))
    edge_index = {tuple(e): i for i, e in enumerate(topo.edges)}
    for tri in tris:
        for k in range(3):
            a, b, c = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            opposite_sum[edge_index[tuple(sorted((int(a), int(b))))]] += verts[c]
    ends = verts[topo.edges[:, 0]] + verts[topo.edges[:, 1]]
    edge_pts = np.where(
        topo.boundary_edge[:, None], 0.5 * ends, 0.375 * ends + 0.125 * opposite_sum
    )
    # vertex rule
    neighbour_sum = np.zeros((n, 3))
    valence = np.zeros(n)
    boundary_sum = np.zeros((n, 3))
    boundary_count = np.zeros(n)
    for (a, b), is_boundary in zip(topo.edges, topo.boundary_edge):
        neighbour_sum[a] += verts[b]
        neighbour_sum[b] += verts[a]
        valence[a] += 1
        valence[b] += 1
        if is_boundary:
            boundary_sum[a] += verts[b]
            boundary_sum[b] += verts[a]
            boundary_count[a] += 1
            boundary_count[b] += 1
    k = np.maximum(valence, 1)
    beta = (0.625 - (0.375 + 0.25 * np.cos(2 * np.pi / k)) ** 2) / k
    interior = (1 - k * beta)[:, None] * verts + beta[:, None] * neighbour_sum
    boundary = 0.75 * verts + 0.125 * boundary_sum
    on_boundary = (boundary_count == 2)[:, None]
    new_verts = np.where(on_boundary, boundary, interior)
    return np.concatenate([new_verts, edge_pts])
