"""FLAME backend on generated FLAME-format files: safe loading, LBS, landmark fit, the pipeline."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import torch

from mkdata.errors import ConfigError
from mkdata.geometry.flame.fit import FlameFitSettings, fit_landmarks, project
from mkdata.geometry.flame.model import FlameLayer, landmarks_3d, load_flame, rodrigues
from mkdata.geometry.flame.unpickle import load_pickle
from tests.flame_files import write_fake_flame


@pytest.fixture(scope="module")
def flame_dir(tmp_path_factory):
    return write_fake_flame(tmp_path_factory.mktemp("flame"))


@pytest.fixture(scope="module")
def model(flame_dir):
    return load_flame(flame_dir)


class _RunsCode:
    def __reduce__(self):
        return (os.system, ("echo this must never run",))


class _Evals:
    def __reduce__(self):
        return (eval, ("1 + 1",))


@pytest.mark.parametrize("payload", [_RunsCode(), _Evals()])
def test_the_unpickler_refuses_code(tmp_path, payload):
    path = tmp_path / "generic_model.pkl"
    path.write_bytes(pickle.dumps({"v_template": payload}, protocol=2))
    with pytest.raises(ConfigError, match="refused to unpickle the global") as info:
        load_pickle(path)
    assert str(path) in str(info.value)
    with pytest.raises(ConfigError, match="refused"):
        load_flame(tmp_path)


def test_generated_files_load_like_flame(flame_dir, model):
    raw = (flame_dir / "generic_model.pkl").read_bytes()
    assert b"chumpy.ch" in raw and b"csc_matrix" in raw  # the real file's pickled types
    assert model.v_template.shape == (468, 3) and model.faces.shape[1] == 3
    assert (model.n_shape, model.n_expression) == (300, 100) and model.shapedirs.shape == (
        468,
        3,
        400,
    )
    assert model.j_regressor.shape == (5, 468) and np.allclose(model.j_regressor.sum(1), 1)
    assert list(model.parents) == [-1, 0, 1, 1, 1]
    assert (
        len(model.landmarks["faces"]) == 68
        and model.albedo is not None
        and model.texture is not None
    )
    assert {"face", "lips", "nose", "forehead", "eye_region"} <= set(model.masks)


def test_missing_keys_and_folders_are_clear_errors(tmp_path):
    (tmp_path / "generic_model.pkl").write_bytes(
        pickle.dumps({"v_template": np.zeros((3, 3))}, protocol=2)
    )
    with pytest.raises(ConfigError, match="lacks"):
        load_flame(tmp_path)
    with pytest.raises(ConfigError, match="not a folder"):
        load_flame(tmp_path / "nope")


def test_lbs_rest_pose_global_rotation_and_jaw(model):
    layer = FlameLayer(model)
    shape = torch.randn(1, 300, generator=torch.Generator().manual_seed(1))
    zeros = torch.zeros(1, 100)
    rest, joints = layer(shape, zeros, torch.zeros(1, 5, 3))
    shaped = torch.as_tensor(model.v_template) + torch.einsum(
        "k,vck->vc", shape[0], torch.as_tensor(model.shapedirs[:, :, :300])
    )
    torch.testing.assert_close(rest[0], shaped, atol=1e-6, rtol=0)
    pose = torch.zeros(1, 5, 3)
    pose[0, 0] = torch.tensor([0.2, -0.4, 0.1])
    turned, _ = layer(shape, zeros, pose)
    rot = rodrigues(pose[0, 0])
    root = joints[0, 0]
    torch.testing.assert_close(turned[0], (rest[0] - root) @ rot.T + root, atol=1e-5, rtol=0)
    jaw = torch.zeros(1, 5, 3)
    jaw[0, 2, 0] = 0.3
    opened, _ = layer(shape, zeros, jaw)
    jaw_weight = torch.as_tensor(model.weights[:, 2])
    # vertices the jaw does not skin move by the pose correctives only
    feature = (rodrigues(jaw[0, 1:]) - torch.eye(3)).reshape(-1)
    corrective = (feature @ layer.posedirs).view(-1, 3)
    still = jaw_weight == 0
    torch.testing.assert_close(
        opened[0][still], rest[0][still] + corrective[still], atol=1e-6, rtol=0
    )
    moved = (opened[0] - rest[0] - corrective).norm(dim=1)
    assert moved[jaw_weight > 0.5].min() > 1e-3


def test_landmark_fit_recovers_a_synthetic_face(model):
    layer = FlameLayer(model)
    g = torch.Generator().manual_seed(3)
    shape, expression = torch.randn(1, 300, generator=g), 0.5 * torch.randn(1, 100, generator=g)
    pose = torch.zeros(1, 5, 3)
    pose[0, 0] = torch.tensor([0.1, 0.35, -0.05])
    vertices, _ = layer(shape, expression, pose)
    scale, shift = torch.tensor(2400.0), torch.tensor([260.0, 300.0])
    target = project(landmarks_3d(model, vertices)[0], scale, shift)[:, :2].numpy()
    fit = fit_landmarks(model, target, FlameFitSettings(iterations=250))
    truth = project(vertices[0], scale, shift).numpy()
    width = np.ptp(truth[:, 0])
    assert fit.landmark_error < 0.005 * width
    assert np.abs(fit.vertices[:, :2] - truth[:, :2]).mean() < 0.01 * width


def test_pipeline_and_dataset_in_flame_uv_space(flame_dir, portraits, tmp_path, monkeypatch):
    from pathlib import Path

    from mkdata.config import load_pipeline
    from mkdata.dataset import build_dataset, read_catalog
    from mkdata.dataset.build import DatasetMismatchError
    from mkdata.face_setup import resolve_face_setup
    from mkdata.geometry.flame.backend import FlameBackend
    from mkdata.geometry.flame.photometric import PhotometricSettings
    from mkdata.pipeline import run_portrait, write_run
    from mkdata.uv.layout import load_layout

    tiny = str(Path(__file__).resolve().parents[1] / "data" / "tiny-pipeline.toml")
    backend = FlameBackend(
        flame_dir,
        settings=FlameFitSettings(iterations=120),
        photometric=PhotometricSettings(uv_size=128, iterations=20),
    )
    config = load_pipeline(tiny)
    setup = resolve_face_setup(config, face_model="flame", flame_dir=flame_dir)
    assert setup.uv_layout == "flame2020" and setup.prior is not None  # AlbedoMM's, as in the paper
    result = run_portrait(portraits["grace_hopper"], setup=setup, detector=backend)
    assert result.decomposition.unwrapped.layout.name == "flame2020"
    assert result.decomposition.coarse.albedo.shape == (3, 128, 128)
    assert load_layout("flame2020").n_vertices == backend.layout.n_vertices
    paths = write_run(result, tmp_path / "run", config=config)
    from mkdata.io.exr import read_exr

    assert read_exr(paths["materials.exr"]).attributes["mkdata:uv_layout"] == "flame2020"
    assert result.decomposition.unwrapped.geometry.extra["landmark_error_px"] < 10
    source = tmp_path / "src"
    source.mkdir()
    (source / "hopper.jpg").write_bytes(portraits["grace_hopper"].read_bytes())
    summary = build_dataset(source, tmp_path / "ds", pipeline=tiny, workers=0, flame_dir=flame_dir)
    assert summary.ok == 1
    assert set(read_catalog(tmp_path / "ds")["uv_layout"]) == {"flame2020"}
    with pytest.raises(DatasetMismatchError, match="mixing UV spaces"):
        build_dataset(source, tmp_path / "ds", pipeline=tiny, workers=0)


@pytest.fixture
def fixed_threads():
    """Hold torch's threads fixed for one test (the photometric test below: its first noise draw's
    error ratio 0.74-0.79 at a fixed 1 or 2 threads, 0.82-0.92 with a process starting and
    leaving during the fit)."""
    from tests.threads import held_threads

    with held_threads(torch.get_num_threads()):
        yield


def test_photometric_refinement_improves_a_noisy_landmark_fit(model, fixed_threads):
    """A synthetic render of a known FLAME face; landmarks with 4 px of noise; the photometric
    term (paper weights) pulls the geometry closer to the truth than the landmarks alone. Three
    noise draws: one alone is fragile (the first draw's error ratio went 0.77 -> 0.93 when the
    scene's blurs changed in the last float32 bit; the other two stay 0.44-0.59)."""
    from mkdata.geometry.flame.photometric import PhotometricSettings, refine_photometric
    from tests.flame_files import photometric_scene

    scene = photometric_scene(model)
    error = lambda fit: np.abs(fit.vertices[:, :2] - scene["truth"][:, :2]).mean()  # noqa: E731
    ratios = []
    for seed in (1, 2, 3):
        rng = np.random.default_rng(seed)
        noisy = scene["landmarks"] + rng.normal(0, 4, scene["landmarks"].shape)
        first = fit_landmarks(model, noisy, FlameFitSettings(iterations=200))
        refined = refine_photometric(
            model,
            scene["layout"],
            first,
            scene["photo"],
            noisy,
            settings=PhotometricSettings(uv_size=256, iterations=80),
        )
        ratios.append(error(refined) / error(first))
    assert max(ratios) < 1.0 and np.median(ratios) < 0.8, ratios


def test_cli_face_model_flame(flame_dir, portraits, tmp_path, monkeypatch):
    import json
    from pathlib import Path

    from typer.testing import CliRunner

    from mkdata.cli import app

    monkeypatch.delenv("MKDATA_FLAME_DIR", raising=False)
    tiny = str(Path(__file__).resolve().parents[1] / "data" / "tiny-pipeline.toml")
    runner = CliRunner()
    result = runner.invoke(
        app,
        [
            "unwrap",
            str(portraits["astronaut"]),
            "-o",
            str(tmp_path / "u"),
            "--pipeline",
            tiny,
            "--face-model",
            "flame",
            "--flame-dir",
            str(flame_dir),
        ],
    )
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "u" / "geometry.json").read_text())
    assert (
        record["topology"] == "flame2020"
        and record["uv_layout"] == "flame2020"
        and record["backend"] == "flame"
    )
    result = runner.invoke(
        app,
        ["unwrap", str(portraits["astronaut"]), "-o", str(tmp_path / "v"), "--face-model", "flame"],
    )
    assert result.exit_code == 2 and "--flame-dir" in result.output
    result = runner.invoke(
        app,
        [
            "unwrap",
            str(portraits["astronaut"]),
            "-o",
            str(tmp_path / "w"),
            "--face-model",
            "flame",
            "--flame-dir",
            str(tmp_path / "nothing"),
        ],
    )
    assert result.exit_code == 2 and "not a folder" in " ".join(result.output.split())
