"""The torch rasterizer against the slow reference, plus coverage invariants."""

from __future__ import annotations

import pytest
import torch

from mkdata.render.rasterize import rasterize, rasterize_reference


def random_mesh(seed: int, n_vertices=30, n_triangles=25, size=24):
    g = torch.Generator().manual_seed(seed)
    v = torch.rand(n_vertices, 2, generator=g, dtype=torch.float64) * size
    z = torch.rand(n_vertices, generator=g, dtype=torch.float64)
    t = torch.randint(0, n_vertices, (n_triangles, 3), generator=g)
    keep = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
    return v, z, t[keep]


@pytest.mark.parametrize("seed", range(4))
def test_matches_reference_with_depth(seed, device):
    v, z, t = random_mesh(seed)
    frags = rasterize(v.to(device), t.to(device), 24, 24, depth=z.to(device))
    expected = rasterize_reference(v, t, 24, 24, depth=z)
    assert torch.equal(frags.triangle_id.cpu(), expected)


def test_small_chunks_give_the_same_result():
    v, z, t = random_mesh(7)
    a = rasterize(v, t, 24, 24, depth=z)
    b = rasterize(v, t, 24, 24, depth=z, max_candidates=7)
    assert torch.equal(a.triangle_id, b.triangle_id)
    assert torch.allclose(a.barycentric, b.barycentric)


def test_barycentrics_reproduce_pixel_centres():
    v, z, t = random_mesh(3)
    frags = rasterize(v, t, 24, 24, depth=z)
    pos = frags.interpolate(v, t)
    ii, jj = torch.nonzero(frags.covered, as_tuple=True)
    centres = torch.stack([jj + 0.5, ii + 0.5], 1).double()
    assert torch.allclose(pos[ii, jj], centres, atol=1e-5)
    assert torch.allclose(frags.barycentric[frags.covered].sum(1), torch.ones(len(ii)), atol=1e-6)


def test_square_split_in_two_covers_each_pixel_once():
    # two triangles sharing a diagonal: every pixel of the square is covered, none twice
    v = torch.tensor([[0.0, 0.0], [16.0, 0.0], [16.0, 16.0], [0.0, 16.0]], dtype=torch.float64)
    t = torch.tensor([[0, 1, 2], [0, 2, 3]])
    frags = rasterize(v, t, 16, 16)
    assert bool(frags.covered.all())
    area = torch.bincount(frags.triangle_id.flatten(), minlength=2)
    assert int(area.sum()) == 256 and abs(int(area[0]) - int(area[1])) <= 16


def test_nearer_triangle_wins():
    v = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]] * 2, dtype=torch.float64)
    t = torch.tensor([[0, 1, 2], [3, 4, 5]])
    far_first = rasterize(v, t, 10, 10, depth=torch.tensor([5.0, 5, 5, 1, 1, 1]))
    near_first = rasterize(v, t, 10, 10, depth=torch.tensor([1.0, 1, 1, 5, 5, 5]))
    covered = far_first.covered
    assert bool((far_first.triangle_id[covered] == 1).all())
    assert bool((near_first.triangle_id[covered] == 0).all())
    assert torch.allclose(far_first.depth[covered], torch.ones(int(covered.sum())))


def test_window_offset_matches_full_image():
    v, z, t = random_mesh(5, size=40)
    full = rasterize(v, t, 40, 40, depth=z)
    window = rasterize(v, t, 20, 25, depth=z, offset=(10, 5))
    assert torch.equal(window.triangle_id, full.triangle_id[5:25, 10:35])


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match=r"\(V, 2\)"):
        rasterize(torch.zeros(3, 3), torch.zeros(1, 3, dtype=torch.long), 4, 4)
