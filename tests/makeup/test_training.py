"""The learned extractor E: training runs, checkpoints, exact resume, loading and use."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mkdata.errors import ConfigError
from mkdata.makeup.training import (
    AlbedoSet,
    LearnedExtractor,
    TrainSettings,
    augment_bare,
    histogram_loss,
    train_extractor,
)
from mkdata.uv.layout import rasterize_layout


@pytest.fixture(scope="module")
def raster(layout):
    return rasterize_layout(layout, 64)


def settings(steps: int) -> TrainSettings:
    return TrainSettings(
        uv_size=64, steps=steps, checkpoint_every=2, synthetic_ratio=1.0, width=8, blocks=1
    )


def test_histogram_loss_is_zero_for_matching_histograms():
    mask = torch.ones(8, 8, dtype=torch.bool)
    x = torch.rand(1, 3, 8, 8)
    shuffled = x.flatten(2)[:, :, torch.randperm(64)].view(1, 3, 8, 8)
    assert float(histogram_loss(x, shuffled, mask)) == pytest.approx(0.0, abs=1e-7)
    assert float(histogram_loss(x, x * 0.5, mask)) > 0.05


def test_bare_augmentation_mirrors_half_and_changes_the_tone_only(raster):
    """Each augmented bare face is the face or its mirror image, times one gain per channel."""
    n = raster.size
    face = raster.covered
    albedo = (
        torch.linspace(0.2, 0.6, n)[None, None, :] * torch.tensor([1.0, 0.8, 0.6])[:, None, None]
    ).expand(3, n, n)
    albedo = (albedo * face).contiguous()  # left-right ramp: its mirror image differs
    mirrored, valid = raster.mirror(albedo)
    mirrored = torch.where(valid, mirrored, albedo)
    rng = np.random.default_rng(0)
    out = augment_bare(albedo[None].expand(200, -1, -1, -1), raster, rng, tone_jitter=0.05)
    inside = face & valid & (albedo[0] > 0.1)
    flips = 0
    for x in out:
        gain = x[:, inside].sum(1) / albedo[:, inside].sum(1)
        as_is = torch.allclose(x[:, inside], (albedo * gain[:, None, None])[:, inside], atol=1e-5)
        gain_m = x[:, inside].sum(1) / mirrored[:, inside].sum(1)
        as_mirror = torch.allclose(
            x[:, inside], (mirrored * gain_m[:, None, None])[:, inside], atol=1e-5
        )
        assert as_is != as_mirror, (
            "each output is the face or its mirror image, not both or neither"
        )
        assert ((gain > 0.8) & (gain < 1.25)).all()
        flips += as_mirror
    assert 70 < flips < 130


def test_resume_continues_exactly(raster, tmp_path):
    straight = tmp_path / "straight.ckpt"
    train_extractor(AlbedoSet([], []), raster, settings(4), straight)
    resumed = tmp_path / "resumed.ckpt"
    train_extractor(AlbedoSet([], []), raster, settings(2), resumed)
    assert torch.load(resumed, weights_only=False)["step"] == 2
    seen = []
    train_extractor(  # picks up at step 2, and says so before its first step
        AlbedoSet([], []), raster, settings(4), resumed, progress=lambda *a: seen.append(a[0])
    )
    assert seen == [2, 3, 4]
    a = torch.load(straight, weights_only=False)["generator"]
    b = torch.load(resumed, weights_only=False)["generator"]
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)
    # resumed where it is done already: no step, the checkpoint untouched, its step returned
    before = resumed.read_bytes()
    seen.clear()
    done = train_extractor(
        AlbedoSet([], []), raster, settings(4), resumed, progress=lambda *a: seen.append(a[0])
    )
    assert done == {"step": 4} and seen == [4]  # a bar of 4/4, not 0/4
    assert resumed.read_bytes() == before
    with pytest.raises(ConfigError, match="other settings"):
        train_extractor(
            AlbedoSet([], []),
            raster,
            TrainSettings(uv_size=64, steps=6, width=16, blocks=1),
            resumed,
        )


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
    result = runner.invoke(
        app,
        [
            "train",
            "extractor",
            "-o",
            str(ckpt),
            "--steps",
            "2",
            "--uv-size",
            "128",
            "--checkpoint-every",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    out = tmp_path / "d"
    assert (
        runner.invoke(
            app, ["decompose", str(portraits["astronaut"]), "-o", str(out), "--pipeline", "preview"]
        ).exit_code
        == 0
    )
    result = runner.invoke(app, ["extract", str(out), "--extractor", str(ckpt)])
    assert result.exit_code == 0, result.output


class _Payload:
    """Unpickling this runs os.system: what a hostile checkpoint carries."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        import os

        return (os.system, (self.command,))


def test_a_checkpoint_with_code_is_refused_before_it_runs(raster, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from mkdata.cli import app
    from mkdata.errors import ConfigError
    from mkdata.makeup.training import LearnedExtractor

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "x", "payload": _Payload(f"touch {marker}")}, evil)
    with pytest.raises(ConfigError, match="evil.pt"):
        LearnedExtractor(evil)
    assert not marker.exists()
    run = tmp_path / "run"
    run.mkdir()
    result = CliRunner().invoke(app, ["extract", str(run), "--extractor", str(evil)])
    assert result.exit_code == 2 and not marker.exists()
    # resuming training from it is refused the same way
    with pytest.raises(ConfigError, match="evil.pt"):
        train_extractor(AlbedoSet([], []), raster, settings(1), evil)
    assert not marker.exists()


def test_checkpoints_and_natural_colours_with_nan_are_refused(tmp_path):
    import json

    from mkdata.errors import ConfigError
    from mkdata.io.checkpoints import read_checkpoint, save_checkpoint
    from mkdata.makeup.natural_colours import NaturalColours, default_natural_colours

    good = {"format": "x", "net": {"conv.weight": torch.ones(2, 2)}, "about": {"n": 1}}
    save_checkpoint(tmp_path / "good.pt", good)
    assert torch.equal(
        read_checkpoint(tmp_path / "good.pt")["net"]["conv.weight"], torch.ones(2, 2)
    )
    good["net"]["conv.weight"][0, 1] = float("inf")
    save_checkpoint(tmp_path / "inf.pt", good)
    with pytest.raises(ConfigError, match=r"inf.pt: .*net\['conv.weight'\] holds NaN or infinite"):
        read_checkpoint(tmp_path / "inf.pt")
    shipped = json.loads(default_natural_colours().to_json())
    shipped.pop("format")
    for key, value, reason in (
        ("lip_log_mean", [float("nan"), 0.0, 0.0], "lip_log_mean is not finite"),
        ("lip_log_sd", [0.1, -0.1, 0.1], "lip_log_sd has a negative spread"),
        ("lip_test_cov", [[1, 0, 0], [0, -1, 0], [0, 0, 1]], "lip_test_cov is not a covariance"),
        ("cheek_test_cov", [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]], "cheek_test_cov is not a covar"),
        ("eye_chroma_mean", [0.1, 0.2], "eye_chroma_mean is not a 3-vector"),
    ):
        with pytest.raises(ConfigError, match=reason):
            NaturalColours.from_dict({**shipped, key: value}, "n.json")
    assert NaturalColours.from_dict(shipped) == default_natural_colours()
