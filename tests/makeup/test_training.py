"""The learned extractor E: training runs, checkpoints, exact resume, loading and use."""

from __future__ import annotations

import pytest
import torch
from typer.testing import CliRunner

from mkdata.errors import ConfigError
from mkdata.makeup.training import AlbedoSet, LearnedExtractor, TrainSettings, histogram_loss, train_extractor
from mkdata.uv.layout import rasterize_layout


@pytest.fixture(scope="module")
def raster(layout):
    return rasterize_layout(layout, 64)


def settings(steps: int) -> TrainSettings:
    return TrainSettings(uv_size=64, steps=steps, checkpoint_every=2, synthetic_ratio=1.0, width=8, blocks=1)


def test_histogram_loss_is_zero_for_matching_histograms():
    mask = torch.ones(8, 8, dtype=torch.bool)
    x = torch.rand(1, 3, 8, 8)
    shuffled = x.flatten(2)[:, :, torch.randperm(64)].view(1, 3, 8, 8)
    assert float(histogram_loss(x, shuffled, mask)) == pytest.approx(0.0, abs=1e-7)
    assert float(histogram_loss(x, x * 0.5, mask)) > 0.05


def test_resume_continues_exactly(raster, tmp_path):
    straight = tmp_path / "straight.ckpt"
    train_extractor(AlbedoSet([], []), raster, settings(4), straight)
    resumed = tmp_path / "resumed.ckpt"
    train_extractor(AlbedoSet([], []), raster, settings(2), resumed)
    assert torch.load(resumed, weights_only=False)["step"] == 2
    train_extractor(AlbedoSet([], []), raster, settings(4), resumed)  # picks up at step 2
    a = torch.load(straight, weights_only=False)["generator"]
    b = torch.load(resumed, weights_only=False)["generator"]
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)
    with pytest.raises(ConfigError, match="other settings"):
        train_extractor(AlbedoSet([], []), raster, TrainSettings(uv_size=64, steps=6, width=16, blocks=1), resumed)


def test_trained_extractor_keeps_the_blend_exact(raster, tmp_path):
    path = tmp_path / "e.ckpt"
    train_extractor(AlbedoSet([], []), raster, settings(2), path)
    extractor = LearnedExtractor(path)
    albedo = torch.rand(3, 64, 64) * raster.covered
    out = extractor.extract(albedo, raster)
    face = raster.covered
    recon = out.alpha * out.bare + (1 - out.alpha) * out.makeup
    assert torch.allclose(recon[:, face], albedo[:, face], atol=1e-4)
    (tmp_path / "junk.ckpt").write_text("nope")
    with pytest.raises(ConfigError, match="cannot load"):
        LearnedExtractor(tmp_path / "junk.ckpt")


def test_cli_train_and_extract(portraits, tmp_path):
    from mkdata.cli import app

    runner = CliRunner()
    ckpt = tmp_path / "e.ckpt"
    result = runner.invoke(app, ["train", "extractor", "-o", str(ckpt), "--steps", "2", "--uv-size", "128", "--checkpoint-every", "1"])
    assert result.exit_code == 0, result.output
    out = tmp_path / "d"
    assert runner.invoke(app, ["decompose", str(portraits["astronaut"]), "-o", str(out), "--pipeline", "preview"]).exit_code == 0
    result = runner.invoke(app, ["extract", str(out), "--extractor", str(ckpt)])
    assert result.exit_code == 0, result.output
