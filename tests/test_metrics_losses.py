"""Metrics and losses: known answers and invariants."""

from __future__ import annotations

import math

import pytest
import torch

from mkdata.errors import ConfigError
from mkdata.losses import (
    VGGPerceptual,
    blurred_l1,
    difference_l1,
    masked_l1,
    pair_weights,
    structural_loss,
    structural_target,
    total_variation,
)
from mkdata.metrics import psnr, rmse, ssim
from mkdata.render.filters import gaussian_blur2d


def test_rmse_psnr_known_answers():
    a = torch.zeros(3, 4, 4)
    b = torch.full((3, 4, 4), 0.1)
    assert rmse(a, b) == pytest.approx(0.1)
    assert psnr(a, b) == pytest.approx(20.0)
    mask = torch.zeros(4, 4, dtype=torch.bool)
    mask[0, 0] = True
    b[:, 0, 0] = 0.5
    assert rmse(a, b, mask) == pytest.approx(0.5)
    assert math.isinf(psnr(a, a))


def test_ssim_identity_and_noise():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, 64, 64, generator=g)
    assert ssim(x, x) == pytest.approx(1.0, abs=1e-5)
    noisy = (x + 0.2 * torch.randn(3, 64, 64, generator=g)).clamp(0, 1)
    assert ssim(x, noisy) < 0.9
    assert ssim(x, noisy) < ssim(x, (x + 0.05 * torch.randn(3, 64, 64, generator=g)).clamp(0, 1))


def test_tv_and_l1_known_answers():
    x = torch.zeros(1, 2, 8, 8)
    assert float(total_variation(x)) == 0.0
    x[..., :, 4:] = 1.0  # one vertical edge: 1/7 of the horizontal differences are 1
    assert float(total_variation(x)) == pytest.approx(1 / 7)
    per = total_variation(x, torch.ones(8, 8), per_channel=True)
    assert per.shape == (2,) and torch.allclose(per, torch.full((2,), 1 / 7))
    w = torch.zeros(1, 1, 8, 8)
    w[..., :2, :] = 1
    assert float(masked_l1(torch.ones(1, 3, 8, 8), torch.zeros(1, 3, 8, 8), w)) == pytest.approx(
        1.0
    )


def test_difference_l1_matches_the_plain_expression():
    # the hand-written backward pass against autograd's, with a target's differences, a batch of
    # two, a partial mask and exact ties (integer maps: many differences are exactly 0, where
    # |.| has gradient 0)
    g = torch.Generator().manual_seed(4)
    for x0 in (
        torch.rand(2, 3, 9, 11, generator=g, dtype=torch.float64),
        torch.randint(0, 3, (2, 3, 9, 11), generator=g).double(),
    ):
        target = torch.randint(0, 3, (2, 3, 9, 11), generator=g).double()
        weight = (torch.rand(2, 1, 9, 11, generator=g) > 0.3).double()
        tx, ty = target[..., :, 1:] - target[..., :, :-1], target[..., 1:, :] - target[..., :-1, :]
        wx, wy = pair_weights(weight)
        x = x0.clone().requires_grad_(True)
        fast = difference_l1(x, wx, wy, (tx, ty))
        plain = ((x[..., :, 1:] - x[..., :, :-1] - tx).abs() * wx).sum((0, 2, 3)) + (
            (x[..., 1:, :] - x[..., :-1, :] - ty).abs() * wy
        ).sum((0, 2, 3))
        assert fast.shape == (3,) and torch.allclose(fast, plain, rtol=1e-12)
        upstream = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
        (g_fast,) = torch.autograd.grad(fast, x, upstream)
        (g_plain,) = torch.autograd.grad(plain, x, upstream)
        assert torch.allclose(g_fast, g_plain, rtol=1e-12, atol=1e-15)
    assert torch.autograd.gradcheck(
        lambda y: difference_l1(y, wx, wy),
        (torch.rand(2, 3, 9, 11, generator=g, dtype=torch.float64).requires_grad_(True),),
    )


def test_blurred_l1_matches_the_plain_expression():
    g = torch.Generator().manual_seed(7)
    x0 = torch.rand(1, 4, 20, 18, generator=g, dtype=torch.float64)
    target = torch.rand(1, 4, 20, 18, generator=g, dtype=torch.float64)
    weight = torch.rand(1, 4, 20, 18, generator=g, dtype=torch.float64) * (
        torch.rand(1, 1, 20, 18, generator=g) > 0.3
    )
    x = x0.clone().requires_grad_(True)
    fast = blurred_l1(x, target, weight, 1.3, 7)
    y = x0.clone().requires_grad_(True)
    plain = (
        (gaussian_blur2d(y, 1.3, kernel_size=7, padding="zeros") - target).abs() * weight
    ).sum()
    assert float(fast.detach()) == pytest.approx(float(plain.detach()), rel=1e-12)
    (g_fast,), (g_plain,) = torch.autograd.grad(fast, x), torch.autograd.grad(plain, y)
    assert torch.allclose(g_fast, g_plain, rtol=1e-10, atol=1e-14)
    assert torch.autograd.gradcheck(
        lambda z: blurred_l1(z, target, weight, 1.3, 7), (x0.clone().requires_grad_(True),)
    )


def test_structural_loss_matches_its_definition():
    # gradient L1 plus the mean of w (1 - SSIM) at each scale, written with autograd and the
    # metrics' ssim_map: the fused SSIM term's hand-written gradient must give the same
    from mkdata.metrics import ssim_map

    g = torch.Generator().manual_seed(8)
    a0 = torch.rand(1, 3, 40, 44, generator=g, dtype=torch.float64)
    b = (a0 + 0.2 * torch.rand(1, 3, 40, 44, generator=g, dtype=torch.float64)).clamp(0, 1)
    w = (torch.rand(1, 1, 40, 44, generator=g) > 0.2).double()
    a = a0.clone().requires_grad_(True)
    ours = structural_loss(a, b, w)
    r = a0.clone().requires_grad_(True)
    wx, wy = w[..., :, 1:] * w[..., :, :-1], w[..., 1:, :] * w[..., :-1, :]
    dx = (r[..., :, 1:] - r[..., :, :-1]) - (b[..., :, 1:] - b[..., :, :-1])
    dy = (r[..., 1:, :] - r[..., :-1, :]) - (b[..., 1:, :] - b[..., :-1, :])
    reference = (dx.abs() * wx).sum() / wx.sum() + (dy.abs() * wy).sum() / wy.sum()
    for factor in (2, 4):
        sw = torch.nn.functional.avg_pool2d(w, factor)
        s = ssim_map(
            torch.nn.functional.avg_pool2d(r, factor), torch.nn.functional.avg_pool2d(b, factor)
        )[:, None]
        reference = reference + ((1 - s) * sw).sum() / sw.sum() / 2
    assert float(ours.detach()) == pytest.approx(float(reference.detach()), rel=1e-10)
    (g_ours,), (g_ref,) = torch.autograd.grad(ours, a), torch.autograd.grad(reference, r)
    assert torch.allclose(g_ours, g_ref, rtol=1e-8, atol=1e-12)


def test_structural_loss_is_zero_only_for_equal_images():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(1, 3, 64, 64, generator=g)
    w = torch.ones(1, 1, 64, 64)
    assert float(structural_loss(x, x, w)) == pytest.approx(0.0, abs=1e-5)
    assert float(structural_loss(x, torch.rand(1, 3, 64, 64, generator=g), w)) > 0.1


def test_prepared_structural_target_gives_the_same_loss_and_gradient():
    # the refinement prepares T_f once per stage; the loss and its gradient must not change
    g = torch.Generator().manual_seed(2)
    a = torch.rand(1, 3, 48, 48, generator=g).requires_grad_(True)
    b = torch.rand(1, 3, 48, 48, generator=g)
    w = (torch.rand(1, 1, 48, 48, generator=g) > 0.3).float()
    plain = structural_loss(a, b, w, ssim_scales=(2, 4, 8))  # 48 // 8 < 8: that scale is skipped
    (grad_plain,) = torch.autograd.grad(plain, a)
    prepared = structural_loss(a, structural_target(b, w, ssim_scales=(2, 4, 8)))
    (grad_prepared,) = torch.autograd.grad(prepared, a)
    assert float(prepared.detach()) == pytest.approx(float(plain.detach()), rel=1e-6)
    assert torch.allclose(grad_prepared, grad_plain, atol=1e-9)
    with pytest.raises(ValueError, match="weight"):
        structural_loss(a, b)


def test_zero_padded_blur_matches_reflect_away_from_the_border():
    g = torch.Generator().manual_seed(3)
    x = torch.rand(1, 2, 40, 40, generator=g)
    reflect, zeros = (
        gaussian_blur2d(x, 2.0, kernel_size=11),
        gaussian_blur2d(x, 2.0, kernel_size=11, padding="zeros"),
    )
    assert torch.allclose(reflect[..., 5:-5, 5:-5], zeros[..., 5:-5, 5:-5], atol=1e-6)
    # at the border zero padding darkens a constant image, reflect padding does not
    ones = torch.ones(1, 1, 40, 40)
    assert float(gaussian_blur2d(ones, 2.0, padding="zeros")[0, 0, 0, 0]) < 0.5
    assert torch.allclose(gaussian_blur2d(ones, 2.0), ones)
    with pytest.raises(ValueError, match="padding"):
        gaussian_blur2d(x, 2.0, padding="wrap")


def test_blur_matches_a_direct_convolution():
    # reflect padding of the whole image once, then the separable taps, written out per texel;
    # several channels (the convolution runs in channels-last layout) and one
    import numpy as np

    from mkdata.render.filters import gaussian_kernel1d

    g = torch.Generator().manual_seed(6)
    for channels in (1, 4):
        x = torch.rand(1, channels, 13, 17, generator=g, dtype=torch.float64)
        k = gaussian_kernel1d(1.5, 5, dtype=torch.float64).numpy()
        padded = np.pad(x[0].numpy(), ((0, 0), (5, 5), (5, 5)), mode="reflect")
        rows = sum(k[i] * padded[:, :, i : i + 17] for i in range(11))
        expected = sum(k[i] * rows[:, i : i + 13, :] for i in range(11))
        assert np.allclose(gaussian_blur2d(x, 1.5, kernel_size=11)[0].numpy(), expected, rtol=1e-12)
        zero = np.pad(x[0].numpy(), ((0, 0), (5, 5), (5, 5)))
        rows = sum(k[i] * zero[:, :, i : i + 17] for i in range(11))
        expected = sum(k[i] * rows[:, i : i + 13, :] for i in range(11))
        assert np.allclose(
            gaussian_blur2d(x, 1.5, kernel_size=11, padding="zeros")[0].numpy(),
            expected,
            rtol=1e-12,
        )


def _fake_vgg16_state() -> dict:
    from mkdata.losses import _VGG_CONFIGS, _vgg_features

    torch.manual_seed(0)
    features = _vgg_features(_VGG_CONFIGS["vgg16"])
    state = {f"features.{k}": v for k, v in features.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(2, 2)  # torchvision files carry the classifier too
    return state


def test_vgg_perceptual_loads_a_torchvision_state_dict(tmp_path):
    path = tmp_path / "vgg16.pth"
    torch.save(_fake_vgg16_state(), path)
    loss = VGGPerceptual.from_file(path)
    assert loss.arch == "vgg16"
    x = torch.rand(1, 3, 32, 32)
    w = torch.ones(1, 1, 32, 32)
    assert float(loss(x, x, w)) == 0.0
    assert float(loss(x, torch.rand(1, 3, 32, 32), w)) > 0


def test_vgg_perceptual_refuses_other_files(tmp_path):
    bad = tmp_path / "bad.pth"
    torch.save({"features.0.weight": torch.zeros(1)}, bad)
    with pytest.raises(ConfigError, match="VGG16 or VGG19"):
        VGGPerceptual.from_file(bad)
    (tmp_path / "junk.pth").write_text("nope")
    with pytest.raises(ConfigError, match="cannot load"):
        VGGPerceptual.from_file(tmp_path / "junk.pth")


def test_lpips_from_weight_files(tmp_path):
    from mkdata.losses import LPIPS

    torch.save(_fake_vgg16_state(), tmp_path / "vgg16.pth")
    torch.manual_seed(0)
    lins = {
        f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1)
        for i, c in enumerate((64, 128, 256, 512, 512))
    }
    torch.save(lins, tmp_path / "lpips_vgg.pth")
    metric = LPIPS.from_files(tmp_path / "vgg16.pth", tmp_path / "lpips_vgg.pth")
    x = torch.rand(2, 3, 64, 64)
    assert torch.allclose(metric(x, x), torch.zeros(2), atol=1e-6)
    near, far = metric(x, (x + 0.02).clamp(0, 1)), metric(x, torch.rand(2, 3, 64, 64))
    assert bool((far > near).all())
    del lins["lin3.model.1.weight"]
    torch.save(lins, tmp_path / "broken.pth")
    with pytest.raises(ConfigError, match="lin3"):
        LPIPS.from_files(tmp_path / "vgg16.pth", tmp_path / "broken.pth")


def test_rmse_after_gain_removes_a_per_channel_scale():
    from mkdata.metrics import rmse_after_gain

    g = torch.Generator().manual_seed(2)
    truth = torch.rand(3, 16, 16, generator=g)
    mask = torch.ones(16, 16, dtype=torch.bool)
    scaled = truth * torch.tensor([2.0, 0.5, 1.5])[:, None, None]
    assert rmse_after_gain(scaled, truth, mask) == pytest.approx(0.0, abs=1e-6)
    assert rmse_after_gain(scaled + 0.1 * torch.rand(3, 16, 16, generator=g), truth, mask) > 0.01
