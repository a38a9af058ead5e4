"""The coarse-to-fine refinement's resampling keeps face texels apart from the background."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from mkdata.steps.refine import _masked_resize, _targets


def _disc(n: int, radius: float) -> torch.Tensor:
    ys, xs = torch.meshgrid(torch.arange(n) + 0.5, torch.arange(n) + 0.5, indexing="ij")
    return ((ys - n / 2) ** 2 + (xs - n / 2) ** 2) < radius**2


def test_masked_resize_reads_face_texels_only():
    face = _disc(64, 23.3)
    colour = torch.tensor([0.6, 0.4, 0.3])[:, None, None]
    maps = torch.where(
        face, colour, torch.tensor([5.0, -3.0, 9.0])[:, None, None]
    )  # loud background
    for size in (16, 32, 128):  # down and up
        weight = face.float()[None]
        out = _masked_resize(maps, weight, size)
        covered = (
            torch.nn.functional.interpolate(
                weight[None], size=(size, size), mode="area" if size < 64 else "bilinear"
            )[0, 0]
            > 1e-3
        )
        assert torch.allclose(out[:, covered], colour.expand(3, size, size)[:, covered], atol=1e-5)
    # the plain resize mixes the background in along the edge: the masked one exists for this
    plain = torch.nn.functional.interpolate(maps[None], size=(16, 16), mode="area")[0]
    edge = (
        torch.nn.functional.interpolate(face.float()[None, None], size=(16, 16), mode="area")[0, 0]
        - 0.5
    ).abs() < 0.45
    assert (plain[:, edge] - colour[:, :, 0]).abs().max() > 1.0


def test_coarse_stage_targets_weight_edge_texels_by_face_area():
    n = 64
    face = _disc(n, 23.3)
    colour = torch.tensor([0.5, 0.3, 0.2])[:, None, None]
    target = torch.where(face, colour, torch.zeros(3, 1, 1))
    normal = torch.zeros(3, n, n)
    normal[2] = 1
    coarse = SimpleNamespace(
        albedo=target.clone(), normal=normal, specular=torch.zeros(3, n, n), sh=torch.zeros(3, 9)
    )
    t = _targets(target, face, coarse, 16, masked=True)
    area = torch.nn.functional.interpolate(face.float()[None, None], size=(16, 16), mode="area")[
        0, 0
    ]
    assert torch.allclose(
        t.weight[0, 0], torch.where(area > 1e-3, area, torch.zeros(())), atol=1e-6
    )
    inside = t.weight[0, 0] > 0
    assert torch.allclose(t.target[0][:, inside], colour.expand(3, 16, 16)[:, inside], atol=1e-5)
    # the unmasked targets (binary weight > 0.5, background averaged in) differ exactly there
    old = _targets(target, face, coarse, 16, masked=False)
    assert (old.target[0][:, inside] - colour[:, :, 0]).abs().max() > 0.05
    # at the output size both are the face mask itself
    full = _targets(target, face, coarse, n, masked=True)
    assert torch.equal(full.weight[0, 0], face.float())
