"""The mp468-v1 layout: validity, symmetry, texel density, regions, OBJ layouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mkdata.errors import LayoutError
from mkdata.uv.layout import layout_from_obj, load_layout, rasterize_layout
from mkdata.uv.regions import HOLES, MIRROR_REGIONS, REGION_CODES


def signed_areas(uv, tris):
    q = uv[tris]
    e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def test_layout_is_valid(layout):
    assert layout.name == "mp468-v1" and layout.n_vertices == 468
    assert layout.uv.min() >= 0 and layout.uv.max() <= 1
    area = signed_areas(layout.uv, layout.triangles)
    assert (area > 1e-6).all(), "flipped or degenerate triangles"
    assert len(layout.triangles) == 852


def test_layout_is_mirror_symmetric(layout):
    m = layout.mirror
    assert np.array_equal(m[m], np.arange(468))
    np.testing.assert_allclose(layout.uv[m, 0], 1 - layout.uv[:, 0], atol=1e-9)
    np.testing.assert_allclose(layout.uv[m, 1], layout.uv[:, 1], atol=1e-9)
    np.testing.assert_allclose(layout.vertices[m] * [-1, 1, 1], layout.vertices, atol=1e-4)


def test_texel_density_is_even(layout):
    p, tris = layout.vertices.astype(float), layout.triangles
    area3 = 0.5 * np.linalg.norm(
        np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]]), axis=1
    )
    density = signed_areas(layout.uv, tris) / area3
    density /= np.median(density)
    assert np.percentile(density, 5) > 0.6 and np.percentile(density, 95) < 1.5
    for region in ("left_cheek", "right_cheek", "nose"):
        sel = layout.triangle_region == REGION_CODES[region]
        assert np.median(density[sel]) > 0.7, f"{region} is starved of texels"


@pytest.mark.parametrize("size", [256, 512, 1024])
def test_mirror_pairs_map_left_regions_onto_right(layout, size):
    raster = rasterize_layout(layout, size)
    for left, right in MIRROR_REGIONS:
        if left in HOLES:  # holes have no texels on the face: mirror their boundary loops
            assert set(layout.mirror[layout.holes[left]]) == set(layout.holes[right])
            a, b = raster.masks[left].flip(-1), raster.masks[right]
            assert float((a & b).sum() / (a | b).sum()) >= 0.95
            continue
        a = raster.masks[left]
        mirrored, _ = raster.mirror(a.float())
        b = raster.masks[right]
        iou = float((mirrored.bool() & b).sum() / (mirrored.bool() | b).sum())
        assert iou >= 0.95, (left, right, iou)
        assert int(a.sum()) > 0


def test_regions_partition_the_face(layout):
    raster = rasterize_layout(layout, 256)
    masks = raster.masks
    total = sum(masks[name].int() for name in REGION_CODES)
    assert torch.equal(total.bool(), raster.covered) and int(total.max()) == 1
    for hole in HOLES:
        assert not bool((masks[hole] & raster.covered).any())
    assert int(masks["left_eye"].sum()) > 100 and int(masks["mouth"].sum()) > 0
    # the subject's left eye is on the u > 0.5 side (the right of a frontal photo)
    cols = torch.nonzero(masks["left_eye"])[:, 1].float().mean() / 256
    assert cols > 0.5


def test_mirror_of_a_texture_is_the_horizontal_flip(layout):
    raster = rasterize_layout(layout, 128)
    tex = torch.rand(3, 128, 128)
    mirrored, valid = raster.mirror(tex)
    assert torch.allclose(mirrored[:, valid], tex.flip(-1)[:, valid])
    assert float(valid.float().sum() / raster.covered.float().sum()) > 0.99


def test_subdivided_layout_covers_the_same_texels(layout):
    coarse = rasterize_layout(layout, 256)
    fine = rasterize_layout(layout.subdivided(1), 256)
    assert (coarse.covered ^ fine.covered).float().mean() < 1e-3
    for name in ("lips", "nose", "left_brow"):
        assert (coarse.masks[name] ^ fine.masks[name]).float().sum() < 0.02 * coarse.masks[
            name
        ].float().sum() + 5


def test_canonical_obj_layout(shared_data):
    obj = shared_data / "mediapipe" / "canonical_face_model.obj"
    alt = load_layout(obj)
    assert alt.name == "obj:canonical_face_model.obj" and alt.n_vertices == 468
    raster = rasterize_layout(alt, 256)
    assert float(raster.covered.float().mean()) > 0.2
    assert int(raster.masks["lips"].sum()) > 50 and int(raster.masks["left_cheek"].sum()) > 500
    assert not bool((raster.masks["left_eye"] & raster.covered).any())


def test_bad_obj_layouts(tmp_path, layout):
    few = tmp_path / "few.obj"
    few.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    with pytest.raises(LayoutError, match="3 vertices"):
        layout_from_obj(few)
    nouv = tmp_path / "nouv.obj"
    nouv.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(LayoutError, match="without texture coordinates"):
        layout_from_obj(nouv)
    with pytest.raises(LayoutError, match="unknown UV layout"):
        load_layout("mp999")


def test_committed_layout_is_what_the_generator_writes(tmp_path):
    """The data file is reproducible from the wheel and dependencies (`make layout`).

    The connectivity, the mirror map and the regions must come out identical. The UVs come from
    landmarks detected on the two public-domain portraits and a float64 descent whose line search
    makes discrete choices, so dependency releases move them slightly: 8e-5 with the packages
    resolved on 2026-12-15 (the same on every run of one environment), 0.04 texel at 512x512. The
    bound is 1e-3, half a texel there.
    """
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "make_uv_layout.py"
    out = tmp_path / "layout.npz"
    subprocess.run(
        [sys.executable, str(script), "--out", str(out)], check=True, capture_output=True
    )
    fresh, committed = load_layout(out), load_layout()
    assert np.array_equal(fresh.triangles, committed.triangles)
    assert np.array_equal(fresh.mirror, committed.mirror)
    assert np.array_equal(fresh.triangle_region, committed.triangle_region)
    np.testing.assert_allclose(fresh.uv, committed.uv, atol=1e-3)


def texel_cover_count(layout, size: int) -> np.ndarray:
    """How many triangles contain each texel centre (computed per triangle, no z-buffer)."""
    pts = layout.texel_positions(size)
    count = np.zeros((size, size), dtype=np.int32)
    for a, b, c in layout.triangles:
        tri = pts[[a, b, c]]
        x0, y0 = np.floor(tri.min(0)).astype(int)
        x1, y1 = np.ceil(tri.max(0)).astype(int)
        ys, xs = np.mgrid[max(y0, 0) : min(y1, size), max(x0, 0) : min(x1, size)]
        p = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], 1)
        m = np.array([tri[1] - tri[0], tri[2] - tri[0]]).T
        w = np.linalg.solve(m, (p - tri[0]).T).T
        inside = (w[:, 0] >= 1e-9) & (w[:, 1] >= 1e-9) & (w.sum(1) <= 1 - 1e-9)
        np.add.at(count, (ys.ravel()[inside], xs.ravel()[inside]), 1)
    return count


def test_no_two_triangles_overlap_in_uv(layout):
    """Flip-free is not enough: a fold (the lips once were) overlaps without flipping."""
    count = texel_cover_count(layout, 512)
    assert count.max() == 1, f"{int((count > 1).sum())} texels lie in several triangles"
