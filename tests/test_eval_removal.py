"""mkdata eval removal: makeup painted in image space on bare portraits, then run + edit --sigma
1."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.evaluation.face_paint import (
    PRODUCTS,
    face_regions,
    paint_look,
    photo_shading,
    sample_look,
)
from mkdata.evaluation.removal import score_removal

TINY = str(Path(__file__).resolve().parent / "data" / "tiny-pipeline.toml")
runner = CliRunner()


@pytest.fixture(scope="module")
def hopper_regions(hopper):
    image, geometry = hopper
    return image, face_regions(geometry.vertices, image.linear.shape[:2])


def test_products_go_where_the_landmarks_say(hopper_regions, hopper):
    image, regions = hopper_regions
    v = hopper[1].vertices
    ys = {name: np.average(np.nonzero(m > 0.5)[0]) for name, m in regions.products.items()}
    xs = {name: np.nonzero(m > 0.5)[1] for name, m in regions.products.items()}
    nose_tip = v[1]
    # eyeshadow above the nose tip, lipstick below, the blush on both sides of the nose
    assert ys["eyeshadow"] < nose_tip[1] < ys["lipstick"]
    assert (xs["blush"] < nose_tip[0]).any() and (xs["blush"] > nose_tip[0]).any()
    for name, m in regions.products.items():
        assert 0 <= m.min() and m.max() <= 1 and (m > 0.5).sum() > 50, name
        assert (m * (1 - regions.face) > 0.5).sum() < 0.05 * (m > 0.5).sum(), name


def test_paint_follows_the_compositing_equation(hopper_regions):
    image, regions = hopper_regions
    look = sample_look(np.random.default_rng(3))
    shading = photo_shading(image.linear, regions)
    painted, opacities = paint_look(image.linear, look, regions, shading)
    outside = np.maximum.reduce(list(opacities.values())) == 0
    assert np.array_equal(painted[outside], image.linear[outside])
    lips = opacities["lipstick"] > 0.3
    o = opacities["lipstick"][lips][:, None]
    expected = (1 - o) * image.linear[lips] + o * shading[lips][:, None] * look.colours["lipstick"]
    # the lipstick is painted last but one; away from the other products it is the equation itself
    alone = (opacities["eyeshadow"][lips] == 0) & (opacities["blush"][lips] < 1e-6)
    assert alone.sum() > 50
    np.testing.assert_allclose(painted[lips][alone], np.clip(expected[alone], 0, 1), atol=1e-5)
    # S is 1 at the median skin pixel and smooth; opacities stay in the documented ranges
    skin = regions.face * (1 - regions.features) > 0.5
    assert abs(np.median(shading[skin]) - 1) < 0.05
    for name, o in opacities.items():
        low, high = PRODUCTS[name].opacity
        assert o.max() <= high + 1e-6 and o.max() >= 0.9 * low, name


def test_scores_of_known_answers():
    rng = np.random.default_rng(0)
    bare = rng.uniform(0.2, 0.6, (40, 40, 3)).astype(np.float32)
    o = np.zeros((40, 40), np.float32)
    o[10:20, 10:30] = 0.6
    painted = (1 - o[..., None]) * bare + o[..., None] * np.array([0.5, 0.05, 0.1], np.float32)
    face = np.ones((40, 40), np.float32)
    perfect = score_removal(bare, painted, bare, {"lipstick": o}, o, face)
    assert (
        perfect["painted_rmse_ratio"] == 0
        and perfect["lips_recall"] == pytest.approx(1)
        and perfect["lips_opacity_mae"] == 0
    )
    nothing = score_removal(bare, painted, painted, {"lipstick": o}, np.zeros_like(o), face)
    assert nothing["painted_rmse_ratio"] == pytest.approx(1) and nothing[
        "face_rmse_ratio"
    ] == pytest.approx(1)
    assert nothing["lips_recall"] == 0 and nothing["lips_opacity_mae"] == pytest.approx(0.6)
    half = score_removal(bare, painted, painted, {"lipstick": o}, o / 2, face)
    assert half["lips_recall"] == pytest.approx(0.5)


def test_cli_eval_removal_runs_the_real_path_and_reuses_decompositions(portraits, tmp_path):
    folder = tmp_path / "bare" / "images" / "non-makeup"
    folder.mkdir(parents=True)
    (folder / "hopper.jpg").write_bytes(portraits["grace_hopper"].read_bytes())
    (tmp_path / "bare" / "images" / "makeup").mkdir()
    (tmp_path / "bare" / "images" / "makeup" / "other.jpg").write_bytes(
        portraits["astronaut"].read_bytes()
    )
    out = tmp_path / "removal.json"
    args = ["eval", "removal", str(tmp_path / "bare"), "--pipeline", TINY, "-o", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    assert report["n"] == 1 and report["cases"][0]["source_path"].endswith(
        "hopper.jpg"
    )  # only the bare faces
    assert report["work"] == str(tmp_path / "removal-cases")  # where its cases are
    case = report["cases"][0]
    for key in (
        "painted_rmse",
        "painted_rmse_nothing",
        "face_rmse",
        "face_rmse_nothing",
        "lips_recall",
        "eyes_recall",
        "cheeks_recall",
        "lips_opacity_mae",
        "false_makeup",
    ):
        assert key in case and np.isfinite(case[key]), key
    assert 0 <= case["lips_recall"] <= 1 and case["painted_rmse_nothing"] > 0.01
    assert Path(case["sheet"]).is_file() and out.with_suffix(".html").is_file()
    work = tmp_path / "removal-cases"
    assert (work / "hopper-look0" / "removed" / "edited.png").is_file()
    assert set(report["targets_met"]) >= {"painted_rmse_ratio", "lips_recall", "false_makeup"}
    # the same looks again, into another report with --work naming the first one's cases: the
    # decompositions are reused, the scores are the same
    stamp = (work / "hopper-look0" / "geometry.json").stat().st_mtime_ns
    other = tmp_path / "other.json"
    result = runner.invoke(app, [*args[:-1], str(other), "--work", str(work)])
    assert result.exit_code == 0, result.output
    assert not (tmp_path / "other-cases").exists()
    again = json.loads(other.read_text())["cases"][0]
    assert (work / "hopper-look0" / "geometry.json").stat().st_mtime_ns == stamp
    # re-extracted from the albedo as stored in materials.exr (half floats), not the one in memory
    assert again["painted_rmse"] == pytest.approx(case["painted_rmse"], abs=1e-3)
    assert again["look"] == case["look"]


def test_a_report_kept_inside_its_folder_of_portraits_is_not_read_back_as_portraits(
    portraits, tmp_path
):
    """`eval removal photos -o photos/r.json` kept its painted photos in photos/r-cases/; the
    next run read them as bare portraits. The cases folder is marked as mkdata's output and
    skipped; a --work that is the folder or above it is refused before any work."""
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "hopper.jpg").write_bytes(portraits["grace_hopper"].read_bytes())
    args = ["eval", "removal", str(folder), "--pipeline", TINY, "-o", str(folder / "r.json")]
    for _ in range(2):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        report = json.loads((folder / "r.json").read_text())
        assert report["n"] == 1 and not report["skipped"], report["skipped"]
    assert json.loads((folder / "r-cases" / "mkdata-cases.json").read_text())["schema"] == (
        "mkdata-cases-v1"
    )
    for work in (folder, tmp_path):
        result = runner.invoke(app, [*args, "--work", str(work)])
        assert result.exit_code == 2 and "would hold the folder of portraits" in result.output


def test_two_processes_on_one_work_folder_decompose_each_case_once(tmp_path, monkeypatch):
    """Two trainings (or a training and an evaluation) started on one work folder both found a
    case missing and both decomposed it, the second overwriting the first's files while it read
    them. They now take turns on the run folder: the second reuses the first's decomposition."""
    import threading
    import time

    import mkdata.apps.portrait
    import mkdata.pipeline
    from mkdata.config import load_pipeline
    from mkdata.evaluation.removal import _run

    image = tmp_path / "look.png"
    image.write_bytes(b"the painted photo")
    decomposed, order = [], []

    def slow_run(image, **_):
        decomposed.append(image)
        time.sleep(0.3)  # another process looks at the folder meanwhile
        return "result"

    def write(result, run_dir, **_):
        (run_dir / "materials.exr").write_bytes(b"layers")

    monkeypatch.setattr(mkdata.pipeline, "run_portrait", slow_run)
    monkeypatch.setattr(mkdata.pipeline, "write_run", write)
    monkeypatch.setattr(mkdata.apps.portrait, "load_portrait", lambda d, **_: order.append(d) or d)
    config = load_pipeline(TINY)
    run_dir = tmp_path / "work" / "face-wide0"
    workers = [
        threading.Thread(target=_run, args=(image, run_dir, config, None, "cpu")) for _ in range(2)
    ]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert decomposed == [image] and order == [run_dir, run_dir]
    assert json.loads((run_dir / "eval-key.json").read_text())["pipeline"] == config.config_hash


def test_cli_eval_removal_refuses_bad_input_before_work(tmp_path):
    result = runner.invoke(
        app, ["eval", "removal", str(tmp_path / "none"), "-o", str(tmp_path / "r.json")]
    )
    assert result.exit_code == 2 and "not a folder" in result.output
    (tmp_path / "empty").mkdir()
    result = runner.invoke(
        app, ["eval", "removal", str(tmp_path / "empty"), "-o", str(tmp_path / "r.json")]
    )
    assert result.exit_code == 2 and "no portraits" in result.output
    result = runner.invoke(
        app, ["eval", "removal", str(tmp_path), "--composite", "x", "-o", str(tmp_path / "r.json")]
    )
    assert result.exit_code == 2 and "--composite" in result.output
    (tmp_path / "w").write_text("")
    result = runner.invoke(
        app, ["eval", "removal", str(tmp_path), "--work", str(tmp_path / "w"), "-o", "r.json"]
    )
    assert result.exit_code == 2 and "--work" in result.output


def test_a_folder_where_no_portrait_can_be_measured_says_why_and_fails(tmp_path):
    """Every image skipped (no face, unreadable): the report is written with the reasons, the
    command says them and exits 1 instead of reporting nothing as a success."""
    from PIL import Image

    folder = tmp_path / "faceless"
    folder.mkdir()
    noise = np.random.default_rng(0).integers(0, 255, (160, 160, 3), dtype=np.uint8)
    Image.fromarray(noise).save(folder / "noise.png")
    (folder / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg")
    report = tmp_path / "r.json"
    result = runner.invoke(
        app, ["eval", "removal", str(folder), "-o", str(report), "--pipeline", TINY]
    )
    assert result.exit_code == 1, result.output
    assert "2 portraits skipped: " in result.output and "no face detected (1)" in result.output
    assert "no portrait could be measured" in result.output
    written = json.loads(report.read_text())
    assert written["n"] == 0 and len(written["skipped"]) == 2


def test_a_look_read_back_from_the_json_paints_the_same(hopper_regions):
    from mkdata.evaluation.face_paint import PaintedLook

    image, regions = hopper_regions
    look = sample_look(np.random.default_rng(7), seed=7)
    again = PaintedLook.from_dict(json.loads(json.dumps(look.to_dict())))
    assert again.to_dict() == look.to_dict() and again.seed == 7
    shading = photo_shading(image.linear, regions)
    ours, _ = paint_look(image.linear, look, regions, shading)
    theirs, _ = paint_look(image.linear, again, regions, shading)
    assert np.abs(ours - theirs).max() < 2e-4  # to_dict keeps 4 decimals of colour, 3 of opacity
