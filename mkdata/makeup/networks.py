"""Networks of the learned extractor E (paper Sec. 3.3): generator and PatchGAN discriminators."""

from __future__ import annotations

import torch
import torch.nn as nn


class ResidualBlock(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, padding_mode="reflect"),
            nn.InstanceNorm2d(channels, affine=True),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1, padding_mode="reflect"),
            nn.InstanceNorm2d(channels, affine=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class ExtractorNet(nn.Module):
    """Encoder-decoder with residual blocks: albedo D (B, 3, N, N) in [0, 1] -> (bare, makeup,
    alpha).

    Two stride-2 downsamplings, ``blocks`` residual blocks, two upsamplings (the shape of the
    DSD-GAN / CycleGAN generators). Outputs B and M in [0, 1] (sigmoid) and A in [0, 1] with a
    bias towards 1 (no makeup) at initialisation.
    """

    def __init__(self, width: int = 32, blocks: int = 4) -> None:
        super().__init__()
        w = width
        self.encoder = nn.Sequential(
            nn.Conv2d(3, w, 7, padding=3, padding_mode="reflect"),
            nn.InstanceNorm2d(w, affine=True),
            nn.ReLU(),
            nn.Conv2d(w, 2 * w, 4, stride=2, padding=1),
            nn.InstanceNorm2d(2 * w, affine=True),
            nn.ReLU(),
            nn.Conv2d(2 * w, 4 * w, 4, stride=2, padding=1),
            nn.InstanceNorm2d(4 * w, affine=True),
            nn.ReLU(),
        )
        self.blocks = nn.Sequential(*[ResidualBlock(4 * w) for _ in range(blocks)])
        self.decoder = nn.Sequential(
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
            nn.Conv2d(4 * w, 2 * w, 3, padding=1),
            nn.InstanceNorm2d(2 * w, affine=True),
            nn.ReLU(),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
            nn.Conv2d(2 * w, w, 3, padding=1),
            nn.InstanceNorm2d(w, affine=True),
            nn.ReLU(),
        )
        self.head = nn.Conv2d(w + 3, 7, 3, padding=1)
        with torch.no_grad():
            self.head.bias.zero_()
            self.head.bias[6] = 4.0  # sigmoid(4) = 0.98: start with almost no makeup

    def forward(self, albedo: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        features = self.decoder(self.blocks(self.encoder(albedo)))
        out = self.head(torch.cat([features, albedo], 1))
        bare = torch.sigmoid(
            out[:, 0:3] + torch.logit(albedo.clamp(1e-3, 1 - 1e-3))
        )  # residual on D
        makeup = torch.sigmoid(out[:, 3:6])
        alpha = torch.sigmoid(out[:, 6:7])
        return bare, makeup, alpha


class PatchDiscriminator(nn.Module):
    """PatchGAN (Isola et al. 2017): a map of real/fake scores over overlapping patches."""

    def __init__(self, width: int = 32, layers: int = 3) -> None:
        super().__init__()
        mods: list[nn.Module] = [nn.Conv2d(3, width, 4, stride=2, padding=1), nn.LeakyReLU(0.2)]
        c = width
        for _ in range(layers - 1):
            mods += [
                nn.Conv2d(c, 2 * c, 4, stride=2, padding=1),
                nn.InstanceNorm2d(2 * c, affine=True),
                nn.LeakyReLU(0.2),
            ]
            c *= 2
        mods += [
            nn.Conv2d(c, c, 4, padding=1),
            nn.InstanceNorm2d(c, affine=True),
            nn.LeakyReLU(0.2),
            nn.Conv2d(c, 1, 4, padding=1),
        ]
        self.net = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)
