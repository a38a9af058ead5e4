"""Generate the mkdata UV layout `mp468-v1` from what the MediaPipe wheel and our dependencies
carry.

Run with ``make layout``; it writes ``mkdata/uv/data/mp468-v1.npz`` (committed, a few tens of kB).

Steps:
1. Triangles: the wheel's FACEMESH_TESSELATION is an edge list; its faces are the 3-cycles of
   the edge graph minus the separating ones (see ``triangles_from_edges``).
2. Canonical shape: MediaPipe meshes of the two public-domain portraits that matplotlib
   (grace_hopper.jpg) and scikit-image (astronaut.png) ship, Procrustes-aligned, averaged, and made
   exactly mirror-symmetric. Frame: X to the subject's left, Y up, Z to the viewer; centimetres
   (face-oval width 15 cm).
3. Mirror pairs: the vertex permutation that reflects the shape across its symmetry plane, found by
   optimal assignment and checked to be an automorphism of the edge graph.
4. UVs: a flip-free minimiser of the area-weighted symmetric Dirichlet energy (close to an isometry,
   so texel density is even), started from a cylindrical projection, symmetrised exactly
   (u -> 1 - u on mirror pairs) and fitted into [0, 1]^2.
5. Regions: each triangle gets a semantic label from MediaPipe's named contours (lips, eyes,
   brows, nose, face oval), decided in UV space; labels are made mirror-symmetric.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from mkdata.geometry.mediapipe_backend import (
    N_MESH_VERTICES,
    MediaPipeFaceMesh,
    mediapipe_contours,
    mediapipe_edges,
)
from mkdata.geometry.mesh import boundary_loops, orient_consistently, triangles_from_edges
from mkdata.geometry.pose import similarity_transform
from mkdata.io.images import load_image
from mkdata.uv.regions import REGION_CODES

VERSION = "mp468-v1"


def portrait_paths() -> list[Path]:
    import matplotlib.cbook
    import skimage.data

    return [
        Path(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)),
        Path(os.path.dirname(skimage.data.__file__)) / "astronaut.png",
    ]


def detect_shapes(paths: list[Path], triangles: np.ndarray) -> list[np.ndarray]:
    detector = MediaPipeFaceMesh(canonical_vertices=np.zeros((468, 3)), triangles=triangles)
    shapes = []
    for path in paths:
        faces = detector.landmarks(load_image(path).srgb8)
        mesh = faces[0][:N_MESH_VERTICES]
        # image frame (x right, y down, z away) -> canonical-like frame (Y up, Z to the viewer)
        shapes.append(mesh * np.array([1.0, -1.0, -1.0]))
    detector.close()
    return shapes


def mirror_permutation(shape: np.ndarray, edges: set) -> np.ndarray:
    """Vertex permutation of the left/right mirror symmetry, refined by alternating plane fits."""
    centred = shape - shape.mean(0)
    normal = np.array([1.0, 0.0, 0.0])
    for _ in range(5):
        reflect = np.eye(3) - 2 * np.outer(normal, normal)
        mirrored = centred @ reflect.T
        cost = ((centred[:, None, :] - mirrored[None, :, :]) ** 2).sum(-1)
        _, perm = linear_sum_assignment(cost)
        # refit the plane: rigid fit of the shape to its permuted reflection gives a rotation whose
        # axis-angle tells how much the plane must turn; simpler, use the pair midpoints' spread.
        diffs = centred - centred[perm]
        u, _, _ = np.linalg.svd(diffs.T @ diffs)
        normal = u[:, 0] * np.sign(u[0, 0])
    perm = np.asarray(perm)
    if not np.array_equal(perm[perm], np.arange(len(perm))):
        raise RuntimeError("mirror assignment is not an involution")
    return perm


def asymmetric_diagonals(perm: np.ndarray, edges: set, tris: np.ndarray) -> list[tuple[int, int]]:
    """Edges whose mirror image is not an edge.

    MediaPipe's triangulation splits three quads per side along opposite diagonals; anything
    other than such quad diagonals means the mirror assignment is wrong.
    """
    bad = [
        e for e in sorted(edges) if tuple(sorted((int(perm[e[0]]), int(perm[e[1]])))) not in edges
    ]
    for a, b in bad:
        quad = {int(v) for t in tris if a in t and b in t for v in t}
        mirrored = {int(perm[v]) for v in quad}
        others = sorted(mirrored - {int(perm[a]), int(perm[b])})
        if len(quad) != 4 or len(others) != 2 or tuple(others) not in edges:
            raise RuntimeError(f"mirror map breaks edge {(a, b)}: not a quad diagonal flip")
    return [(int(a), int(b)) for a, b in bad]


def canonical_shape(shapes: list[np.ndarray], perm: np.ndarray, oval: list[int]) -> np.ndarray:
    reference = shapes[0] - shapes[0].mean(0)
    aligned = []
    for shape in shapes:
        r, t, s = similarity_transform(shape, reference)
        aligned.append(s * shape @ r.T + t)
    mean = np.mean(aligned, axis=0)
    # put the symmetry plane at X = 0 with Y up: rotate so the mirror-pair directions are along X
    diffs = mean - mean[perm]
    u, _, _ = np.linalg.svd(diffs.T @ diffs)
    x_axis = u[:, 0] * np.sign(u[0, 0])
    y_axis = np.array([0.0, 1.0, 0.0]) - x_axis[1] * x_axis
    y_axis /= np.linalg.norm(y_axis)
    z_axis = np.cross(x_axis, y_axis)
    frame = np.stack([x_axis, y_axis, z_axis])
    mean = (mean - mean.mean(0)) @ frame.T
    reflect = np.array([-1.0, 1.0, 1.0])
    sym = 0.5 * (mean + mean[perm] * reflect)
    sym -= sym.mean(0)
    sym[:, 0] = np.where(perm == np.arange(len(perm)), 0.0, sym[:, 0])
    width = sym[oval, 0].max() - sym[oval, 0].min()
    return sym * (15.0 / width)


def orient_outwards(triangles: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    tris = orient_consistently(triangles)
    v = vertices[tris]
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return tris if normals[:, 2].sum() > 0 else tris[:, ::-1].copy()


def _local_frames(vertices: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Each triangle's edge vectors (e1, e2) in its own 2D orthonormal frame: (F, 2, 2)."""
    p = vertices[tris]
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    x = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    n = np.cross(e1, e2)
    y = np.cross(n / np.linalg.norm(n, axis=1, keepdims=True), x)
    return np.stack(
        [
            np.stack([(e1 * x).sum(1), (e1 * y).sum(1)], 1),
            np.stack([(e2 * x).sum(1), (e2 * y).sum(1)], 1),
        ],
        axis=2,
    )  # columns are e1, e2


def inner_lip_pairs(vertices: np.ndarray, contours: dict) -> list[tuple[int, int]]:
    """(upper, lower) vertex pairs facing each other across the mouth opening."""
    lips = loops_from_contour(contours["lips"])
    lips.sort(key=lambda c: np.ptp(vertices[c, 0]))
    inner = lips[0]
    pts = vertices[inner]
    left, right = int(np.argmin(pts[:, 0])), int(np.argmax(pts[:, 0]))
    order = np.roll(np.array(inner), -left)
    r = int(np.where(order == inner[right])[0][0])
    arc_a, arc_b = list(order[1:r]), list(order[r + 1 :])
    upper, lower = (
        (arc_a, arc_b) if vertices[arc_a, 1].mean() > vertices[arc_b, 1].mean() else (arc_b, arc_a)
    )
    pairs = []
    for u in upper:
        low = min(lower, key=lambda w: abs(vertices[w, 0] - vertices[u, 0]))
        pairs.append((int(u), int(low)))
    return pairs


def symmetric_dirichlet_uv(
    vertices: np.ndarray,
    tris: np.ndarray,
    steps: int = 4000,
    separations: list | None = None,
    margin: float = 0.25,
) -> np.ndarray:
    """Flip-free minimiser of sum_t A_t (|J|^2 + |J^-1|^2), starting from a cylindrical map.

    ``separations`` are (upper, lower) vertex pairs across the mouth: an isometric unrolling of the
    inward-curling lips would make the two lips overlap in UV, so a hinge penalty keeps each upper
    vertex at least ``margin`` (cm) above its lower partner.
    """
    radius = 1.1 * (vertices[:, 0].max() - vertices[:, 0].min()) / 2
    centre_z = vertices[:, 2].max() - radius
    theta = np.arctan2(vertices[:, 0], vertices[:, 2] - centre_z)
    init = np.stack([radius * theta, vertices[:, 1]], axis=1)
    rest = torch.from_numpy(_local_frames(vertices, tris))
    rest_inv = torch.linalg.inv(rest)
    area = 0.5 * torch.abs(torch.det(rest))
    t = torch.from_numpy(tris)
    pairs = None if not separations else torch.tensor(separations, dtype=torch.int64)

    def signed_area(uv: torch.Tensor) -> torch.Tensor:
        p = uv[t]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])

    def energy(uv: torch.Tensor) -> torch.Tensor:
        p = uv[t]
        d = torch.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], dim=2)  # (F, 2, 2) columns
        jac = d @ rest_inv
        det = torch.det(jac)
        fro = (jac**2).sum((1, 2))
        value = (area * (fro + fro / det**2)).sum() / area.sum()
        if pairs is not None:
            gap = uv[pairs[:, 0], 1] - uv[pairs[:, 1], 1]
            value = value + 100.0 * torch.relu(margin - gap).pow(2).sum()
        return value

    uv = torch.tensor(init, dtype=torch.float64, requires_grad=True)
    if (signed_area(uv) <= 0).any():
        raise RuntimeError("cylindrical initialisation has flipped triangles")
    step = 1e-2
    value = energy(uv)
    for _ in range(steps):
        (grad,) = torch.autograd.grad(value, uv)
        while step > 1e-12:
            cand = (uv - step * grad).detach()
            if (signed_area(cand) > 0).all():
                cand_value = energy(cand)
                if cand_value < value:
                    break
            step *= 0.5
        else:
            break
        uv = cand.requires_grad_(True)
        value = energy(uv)
        step *= 1.5
    return uv.detach().numpy()


def symmetrise(uv: np.ndarray, perm: np.ndarray) -> np.ndarray:
    centred = uv - np.array([uv[perm == np.arange(len(perm)), 0].mean(), 0.0])
    sym = 0.5 * (centred + centred[perm] * np.array([-1.0, 1.0]))
    sym[perm == np.arange(len(perm)), 0] = 0.0
    return sym


def fit_unit_square(uv: np.ndarray, margin: float = 0.02) -> tuple[np.ndarray, float]:
    """Scale each axis to fill [margin, 1 - margin]^2.

    Per-axis scaling keeps the relative texel density (area ratio) of every triangle, so the
    evenness of the isometric map is kept while no texels are wasted; the price is an anisotropy
    (returned: v scale / u scale) that is the same everywhere.
    """
    lo, hi = uv.min(0), uv.max(0)
    scale = (1 - 2 * margin) / (hi - lo)
    centre = 0.5 * (lo + hi)
    return (uv - centre) * scale + 0.5, float(scale[1] / scale[0])


def loops_from_contour(edges: set[tuple[int, int]]) -> list[list[int]]:
    """Order a contour edge set into chains (polylines) or closed loops."""
    adj: dict[int, list[int]] = {}
    for a, b in edges:
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    seen, chains = set(), []
    starts = [v for v, n in adj.items() if len(n) == 1] + list(adj)
    for start in starts:
        if start in seen:
            continue
        chain, prev, v = [start], None, start
        seen.add(start)
        while True:
            nxt = [n for n in adj[v] if n != prev and n not in seen]
            if not nxt:
                break
            prev, v = v, nxt[0]
            chain.append(v)
            seen.add(v)
        chains.append(chain)
    return chains


def _inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    from matplotlib.path import Path as MplPath

    return MplPath(polygon).contains_points(points)


def label_triangles(
    uv: np.ndarray, tris: np.ndarray, perm: np.ndarray, contours: dict
) -> np.ndarray:
    """Semantic region code per triangle (see mkdata.uv.regions.REGION_CODES)."""
    centroid = uv[tris].mean(1)
    labels = np.full(len(tris), REGION_CODES["other_skin"], dtype=np.int8)
    lips = loops_from_contour(contours["lips"])
    lips.sort(key=lambda c: -np.ptp(uv[c, 0]))
    outer, inner = lips[0], lips[1]
    mouth_v = uv[outer, 1].mean()

    def split(loop: list[int]) -> tuple[np.ndarray, np.ndarray]:
        pts = uv[loop]
        left, right = int(np.argmin(pts[:, 0])), int(np.argmax(pts[:, 0]))
        order = np.roll(np.array(loop), -left)
        r = int(np.where(order == loop[right])[0][0])
        # both arcs run from the left corner to the right one
        arc_a, arc_b = order[: r + 1], np.append(order[r:], order[0])[::-1]
        return (arc_a, arc_b) if uv[arc_a, 1].mean() > uv[arc_b, 1].mean() else (arc_b, arc_a)

    outer_up, outer_low = split(outer)
    inner_up, inner_low = split(inner)
    upper_poly = uv[np.concatenate([outer_up, inner_up[::-1]])]
    lower_poly = uv[np.concatenate([outer_low, inner_low[::-1]])]
    labels[_inside(centroid, upper_poly)] = REGION_CODES["upper_lip"]
    labels[_inside(centroid, lower_poly)] = REGION_CODES["lower_lip"]

    nose = sorted({v for e in contours["nose"] for v in e})
    from scipy.spatial import ConvexHull

    hull = ConvexHull(uv[nose])
    nose_poly = uv[nose][hull.vertices]
    free = labels == REGION_CODES["other_skin"]
    labels[free & _inside(centroid, nose_poly)] = REGION_CODES["nose"]

    brow_tops = []
    eye_centres = {}
    for side in ("left", "right"):
        eye = loops_from_contour(contours[f"{side}_eye"])[0]
        eye_pts = uv[eye]
        centre = eye_pts.mean(0)
        eye_centres[side] = centre
        chains = loops_from_contour(contours[f"{side}_eyebrow"])
        chains.sort(key=lambda c: uv[c, 1].mean())
        lower, upper = chains[0], chains[1]
        brow_poly = uv[np.concatenate([lower, upper[::-1]])]
        # brows in the mesh are thin bands; grow the polygon a little about its centroid
        brow_poly = brow_poly.mean(0) + 1.15 * (brow_poly - brow_poly.mean(0))
        free = np.isin(labels, [REGION_CODES["other_skin"], REGION_CODES["nose"]])
        labels[free & _inside(centroid, brow_poly)] = REGION_CODES[f"{side}_brow"]
        brow_tops.append(uv[upper])
        # eye surround (eyeshadow, liner): up to the lower edge of the brow, and a band below
        # the lower lid; it reaches a little past the eye corners
        rel = eye_pts - centre
        lower_arc = centre + rel[rel[:, 1] <= 0] * np.array([1.4, 1.9])
        corners = centre + rel[[np.argmin(rel[:, 0]), np.argmax(rel[:, 0])]] * np.array([1.4, 1.0])
        brow_low = uv[lower]
        upper_edge = np.concatenate([corners, brow_low])
        upper_edge = upper_edge[np.argsort(upper_edge[:, 0])]
        lower_edge = np.concatenate([corners, lower_arc])
        lower_edge = lower_edge[np.argsort(-lower_edge[:, 0])]
        surround = np.concatenate([upper_edge, lower_edge])
        free = labels == REGION_CODES["other_skin"]
        labels[free & _inside(centroid, surround) & ~_inside(centroid, eye_pts)] = REGION_CODES[
            f"{side}_eye_surround"
        ]

    tops = np.concatenate(brow_tops)
    tops = tops[np.argsort(tops[:, 0])]
    brow_line = np.interp(centroid[:, 0], tops[:, 0], tops[:, 1])
    free = labels == REGION_CODES["other_skin"]
    labels[free & (centroid[:, 1] > brow_line)] = REGION_CODES["forehead"]

    lower_lip_bottom = uv[outer_low, 1].min()
    corners_x = uv[outer, 0].min(), uv[outer, 0].max()
    half = 0.5 * (corners_x[1] - corners_x[0])
    mid = 0.5 * sum(corners_x)
    free = labels == REGION_CODES["other_skin"]
    chin = (
        free
        & (centroid[:, 1] < lower_lip_bottom - 0.01)
        & (np.abs(centroid[:, 0] - mid) < 1.15 * half)
    )
    labels[chin] = REGION_CODES["chin"]

    eye_level = 0.5 * (eye_centres["left"][1] + eye_centres["right"][1])
    free = labels == REGION_CODES["other_skin"]
    cheek = free & (centroid[:, 1] < eye_level) & (centroid[:, 1] > mouth_v - 0.12)
    left_side = centroid[:, 0] > 0.5 if eye_centres["left"][0] > 0.5 else centroid[:, 0] < 0.5
    labels[cheek & left_side] = REGION_CODES["left_cheek"]
    labels[cheek & ~left_side] = REGION_CODES["right_cheek"]
    return symmetrise_labels(labels, tris, perm, left_side)


_SWAP = {
    "left_cheek": "right_cheek",
    "left_brow": "right_brow",
    "left_eye_surround": "right_eye_surround",
}


def symmetrise_labels(
    labels: np.ndarray, tris: np.ndarray, perm: np.ndarray, left_side: np.ndarray
) -> np.ndarray:
    names = {v: k for k, v in REGION_CODES.items()}
    swap = {**_SWAP, **{v: k for k, v in _SWAP.items()}}
    index = {tuple(sorted(t)): i for i, t in enumerate(tris)}
    out = labels.copy()
    for i, tri in enumerate(tris):
        j = index.get(tuple(sorted(int(v) for v in perm[tri])))
        if j is not None and left_side[i] and i != j:
            name = names[int(labels[i])]
            out[j] = REGION_CODES[swap.get(name, name)]
    return out


def density_stats(vertices: np.ndarray, uv: np.ndarray, tris: np.ndarray) -> dict:
    p, q = vertices[tris], uv[tris]
    area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
    area2 = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    ratio = area2 / area3
    ratio /= np.median(ratio)
    return {
        "min_uv_area": float(area2.min()),
        "density_p05": float(np.percentile(ratio, 5)),
        "density_p95": float(np.percentile(ratio, 95)),
        "density_min": float(ratio.min()),
        "density_max": float(ratio.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("mkdata/uv/data/mp468-v1.npz"))
    parser.add_argument("--steps", type=int, default=4000)
    args = parser.parse_args()

    edges = mediapipe_edges()
    contours = mediapipe_contours()
    tris = triangles_from_edges(edges)
    paths = portrait_paths()
    shapes = detect_shapes(paths, tris)
    perm = mirror_permutation(shapes[0], edges)
    oval = sorted({v for e in contours["face_oval"] for v in e})
    vertices = canonical_shape(shapes, perm, oval)
    tris = orient_outwards(tris, vertices)
    flips = asymmetric_diagonals(perm, edges, tris)
    loops = boundary_loops(tris)
    uv = symmetric_dirichlet_uv(
        vertices, tris, steps=args.steps, separations=inner_lip_pairs(vertices, contours)
    )
    uv, anisotropy = fit_unit_square(symmetrise(uv, perm))
    labels = label_triangles(uv, tris, perm, contours)

    loops.sort(key=len, reverse=True)
    named = {"outline": loops[0]}
    eye_sets = {s: {v for e in contours[f"{s}_eye"] for v in e} for s in ("left", "right")}
    for loop in loops[1:]:
        for side, verts in eye_sets.items():
            if set(loop) <= verts or len(set(loop) & verts) > len(loop) // 2:
                named[f"{side}_eye"] = loop
                break
        else:
            named["mouth"] = loop
    stats = density_stats(vertices, uv, tris)
    sources = [
        {"file": p.name, "sha256": hashlib.sha256(p.read_bytes()).hexdigest()} for p in paths
    ]
    meta = {
        "name": VERSION,
        "topology": "mp468",
        "frame": "X to the subject's left, Y up, Z to the viewer; centimetres (face oval 15 wide)",
        "uv_convention": "u right, v up (OBJ); texture row 0 is v = 1",
        "generator": "scripts/make_uv_layout.py",
        "sources": sources,
        "n_triangles": int(len(tris)),
        "density": stats,
        "asymmetric_diagonals": flips,
        "anisotropy_v_over_u": anisotropy,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        args.out,
        vertices=vertices.astype(np.float32),
        triangles=tris.astype(np.int32),
        uv=uv.astype(np.float64),
        mirror=perm.astype(np.int32),
        triangle_region=labels.astype(np.int8),
        **{f"hole_{k}": np.array(v, dtype=np.int32) for k, v in named.items()},
        meta=np.array(json.dumps(meta)),
    )
    print(json.dumps(meta, indent=1))


if __name__ == "__main__":
    main()
