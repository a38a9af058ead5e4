"""Numbers out of range on the command line: a one-line error naming the option, before any
work, and nothing written. NaN and infinity are refused too (every comparison with NaN is false,
so a plain range check lets it through)."""

from __future__ import annotations

import math

import pytest
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.errors import ConfigError, check_number

runner = CliRunner()


def test_check_number_refuses_nan_infinity_and_out_of_range_values():
    check_number("--t", 0.5, at_least=0, at_most=1)
    check_number("--limit", None, at_least=1)  # an option left out
    check_number("--holdout", 0.0, at_least=0, below=1)
    for value in (math.nan, math.inf, -math.inf):
        with pytest.raises(ConfigError, match="--sigma must be a finite number, got"):
            check_number("--sigma", value)
    with pytest.raises(ConfigError, match=r"--holdout must be a finite number >= 0 and < 1"):
        check_number("--holdout", 1.0, at_least=0, below=1)
    with pytest.raises(ConfigError, match=r"^--steps must be >= 1, got 0$"):
        check_number("--steps", 0, at_least=1)
    with pytest.raises(ConfigError, match=r"--rate must be a finite number > 0, got 0.0"):
        check_number("--rate", 0.0, above=0)


def _cases(image: str, tmp) -> list[tuple[list[str], str, str]]:
    """(arguments, the option the error must name, the path that must not appear)."""
    out = str(tmp / "out")
    report = str(tmp / "out.json")
    folder = str(tmp)
    return [
        (["edit", image, "--sigma", "nan", "-o", out], "--sigma", out),
        (["edit", image, "--scale", "inf", "-o", out], "--scale", out),
        (["edit", image, "--sequence", "1", "-o", out], "--sequence", out),
        (["edit", image, "--sequence", "100000", "-o", out], "--sequence", out),
        (["transfer", image, image, "--amount", "nan", "-o", out], "--amount", out),
        (["run", image, "--threads", "0", "-o", out], "--threads", out),
        (["build", folder, "-o", out, "--workers", "-1"], "--workers", out),
        (["build", folder, "-o", out, "--limit", "-1"], "--limit", out),
        (["build", folder, "-o", out, "--gpus-per-task", "nan"], "--gpus-per-task", out),
        (["build", folder, "-o", out, "--bare-folds", "1"], "--bare-folds", out),
        (["catalog", out, "--limit", "-1"], "--limit", out),
        (["report", out, "-o", report, "--max-samples", "-1"], "--max-samples", report),
        (["model", "fit", out, "-o", report, "--components", "0"], "--components", report),
        (["model", "fit", out, "-o", report, "--holdout", "1"], "--holdout", report),
        (["model", "fit", out, "-o", report, "--uv-size", "-1"], "--uv-size", report),
        (["model", "sample", report, "-n", "0", "-o", out], "-n", out),
        (["model", "sample", report, "--scale", "nan", "-o", out], "--scale", out),
        (
            ["reconstruct", image, "--model", report, "--iterations", "0", "-o", out],
            "--iterations",
            out,
        ),
        (
            ["layout", "export", str(tmp / "face.obj"), "--size", "0"],
            "--size",
            str(tmp / "face.obj"),
        ),
        (["eval", "synthetic", "-o", report, "--n", "0"], "--n", report),
        (["eval", "relight", "-o", report, "--lightings", "1"], "--lightings", report),
        (
            ["eval", "false-makeup", folder, "-o", report, "--threshold", "nan"],
            "--threshold",
            report,
        ),
        (["eval", "real", folder, "-o", report, "--limit", "0"], "--limit", report),
        (["eval", "false-makeup", folder, "-o", report, "--limit", "-1"], "--limit", report),
        (["eval", "false-makeup", folder, "-o", report, "--workers", "-1"], "--workers", report),
        (["eval", "removal", folder, "-o", report, "--looks", "0"], "--looks", report),
        (["eval", "removal", folder, "-o", report, "--limit", "0"], "--limit", report),
        (["train", "extractor", "-o", report, "--steps", "0"], "--steps", report),
        (
            ["train", "extractor", "-o", report, "--synthetic-ratio", "nan"],
            "--synthetic-ratio",
            report,
        ),
        (["train", "extractor", "-o", report, "--uv-size", "0"], "--uv-size", report),
        (
            ["train", "extractor", "-o", report, "--checkpoint-every", "0"],
            "--checkpoint-every",
            report,
        ),
        (["train", "coverage", folder, "-o", report, "--limit", "0"], "--limit", report),
    ]


def test_numbers_out_of_range_fail_in_one_line_before_any_work(portraits, tmp_path):
    for args, option, written in _cases(str(portraits["grace_hopper"]), tmp_path):
        result = runner.invoke(app, args)
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert result.exit_code == 2, (args, result.output)
        assert isinstance(result.exception, SystemExit), (args, result.exception)
        assert len(lines) == 1 and lines[0].startswith("mkdata: error: "), (args, lines)
        assert f"{option} must be" in lines[0] and "got" in lines[0], (args, lines)
        assert not (tmp_path / written).exists(), (args, "wrote", written)


def test_the_library_refuses_the_same_numbers():
    import numpy as np

    from mkdata.dataset.build import BuildOptions
    from mkdata.makeup.training import TrainSettings
    from mkdata.model.pca import TexturePCA
    from mkdata.model.reconstruct import ReconstructSettings

    textures = np.random.default_rng(0).random((6, 3, 16, 16), dtype=np.float32)
    with pytest.raises(ConfigError, match="n_components must be >= 1"):
        TexturePCA(n_components=0).fit(textures)
    # n samples span n - 1 directions around their mean (K = n gave a NaN variance)
    with pytest.raises(ConfigError, match="6 samples cannot give 6 components: ask for at most 5"):
        TexturePCA(n_components=6).fit(textures)
    assert np.isfinite(TexturePCA(n_components=5).fit(textures).explained_variance_).all()
    pca = TexturePCA(n_components=2).fit(textures)
    assert pca.sample(3, random_state=0).shape == (3, 3, 16, 16)
    with pytest.raises(ConfigError, match="n_samples must be >= 1"):
        pca.sample(0)
    with pytest.raises(ConfigError, match="scale must be a finite number"):
        pca.sample(2, scale=math.nan)
    with pytest.raises(ConfigError, match="--iterations must be >= 1"):
        ReconstructSettings(iterations=0)
    with pytest.raises(ConfigError, match="--batch-size must be >= 1"):
        TrainSettings(batch_size=0)
    with pytest.raises(ConfigError, match="--threads must be >= 1"):
        BuildOptions(threads=0)
    assert BuildOptions(workers=0).workers == 0  # 0: build in this process
