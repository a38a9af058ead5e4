"""mkdata build's default extractor, prior:dataset: bare-skin subspaces of the dataset's own
non-makeup faces, each face held out of the subspace it gets; a changed extractor only
re-extracts."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
from PIL import Image, ImageEnhance

from mkdata.dataset import build_dataset
from mkdata.dataset.bare_subspaces import bare_folds, model_file, recorded_spec
from mkdata.dataset.catalog import read_catalog
from mkdata.errors import ConfigError
from mkdata.io.exr import read_exr
from mkdata.makeup.prior_extractor import PriorExtractor, PriorExtractorSettings
from mkdata.makeup.revision import extraction_revision
from mkdata.model.makeup_model import MakeupModel
from mkdata.steps.extract import load_extractor
from mkdata.uv.layout import load_layout, rasterize_layout

from .conftest import TINY

DECOMPOSITION_LAYERS = (
    "observed",
    "completed",
    "albedo_coarse",
    "albedo",
    "normal",
    "diffuse_shading",
    "specular",
)


def _source(root, portraits):
    """Six non-makeup faces (the two portraits, mirrored, brighter) and two makeup ones (more
    saturated)."""
    (root / "images" / "makeup").mkdir(parents=True)
    (root / "images" / "non-makeup").mkdir(parents=True)
    for name, path in portraits.items():
        image = Image.open(path).convert("RGB")
        image.save(root / "images" / "non-makeup" / f"{name}.png")
        image.transpose(Image.Transpose.FLIP_LEFT_RIGHT).save(
            root / "images" / "non-makeup" / f"{name}_flip.png"
        )
        ImageEnhance.Brightness(image).enhance(1.1).save(
            root / "images" / "non-makeup" / f"{name}_bright.png"
        )
        ImageEnhance.Color(image).enhance(1.3).save(root / "images" / "makeup" / f"{name}_sat.png")
    return root


@pytest.fixture(scope="module")
def own(tmp_path_factory, portraits):
    root = tmp_path_factory.mktemp("own")
    src = _source(root / "src", portraits)
    summary = build_dataset(src, root / "ds", pipeline=TINY, workers=2, bare_min_faces=4)
    return src, root / "ds", summary


def _copy(dataset, tmp_path):
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy, symlinks=True)
    (copy / ".lock").unlink(missing_ok=True)
    return copy


def test_folds_are_balanced_and_stable():
    ids = [f"{i:04x}" for i in range(11)]
    folds = bare_folds(ids, 2)
    assert sorted(folds) == sorted(ids) and sorted(np.bincount(list(folds.values()))) == [5, 6]
    assert bare_folds(reversed(ids), 2) == folds
    assert sorted(np.bincount(list(bare_folds(ids, 5).values()))) == [2, 2, 2, 2, 3]


def test_every_bare_face_gets_a_subspace_that_never_saw_it(own):
    _, dataset, summary = own
    assert summary.built == 8 and summary.reextracted == 8 and not summary.reextract_failures
    record = json.loads((dataset / "dataset.json").read_text())["bare_subspace"]
    assert record["used"] and record["faces"] == 6
    assert record == summary.bare_subspace and all(
        "identity" in p for p in record["parts"].values()
    )
    frame = read_catalog(dataset)
    bare_ids = set(frame.loc[frame["label"] == "non-makeup", "id"])
    assert record["folds"] == 3  # 6 faces: at most len // 2 folds
    folds = bare_folds(bare_ids, record["folds"])
    for _, row in frame.iterrows():
        model = MakeupModel.load(recorded_spec(dataset, row["extractor"]).removeprefix("prior:"))
        fitted_on = set(model.meta["sample_ids"])
        # at most half as many components as faces; the mirrored faces are fitted too
        assert (
            model.kind == "albedo"
            and 1 <= model.n_components <= len(fitted_on) // 2
            and model.meta["augment_flip"]
        )
        if row["label"] == "non-makeup":
            assert row["id"] not in fitted_on
            assert fitted_on == {i for i in bare_ids if folds[i] != folds[row["id"]]}
        else:
            assert fitted_on == bare_ids and row["extractor"].startswith("prior:dataset/full:")
        # the EXR says which extractor made its makeup layers, and they are what that extractor
        # gives
        exr = read_exr(dataset / row["exr_path"])
        assert exr.attributes["mkdata:extractor"] == row["extractor"]
        assert exr.attributes["mkdata:extraction_revision"] == row["extraction_revision"]
    files = sorted(v["file"] for v in record["parts"].values())
    assert sorted(f"models/{p.name}" for p in (dataset / "models").iterdir()) == files
    assert sorted({model_file(e) for e in frame["extractor"]}) == files


def test_rerun_fits_and_extracts_nothing(own, tmp_path):
    src, dataset, _ = own
    copy = _copy(dataset, tmp_path)
    before = read_catalog(copy)
    models = sorted((copy / "models").iterdir())
    again = build_dataset(src, copy, pipeline=TINY, workers=0, bare_min_faces=4)
    assert (again.built, again.reused, again.reextracted) == (0, 8, 0)
    after = read_catalog(copy)
    assert list(after["exr_path"]) == list(before["exr_path"]) and list(after["extractor"]) == list(
        before["extractor"]
    )
    assert sorted((copy / "models").iterdir()) == models


def test_an_upgrade_that_changes_the_extraction_reextracts_and_decomposes_nothing(
    own, tmp_path, monkeypatch
):
    """Every row records the revision of the extraction that made it; a mkdata whose extraction
    differs (here: the prior's lip threshold moved) re-extracts every ok sample with the same
    extractor and decomposes none, and a rerun of that mkdata does nothing."""
    import mkdata.dataset.build as build_module

    src, dataset, _ = own
    copy = _copy(dataset, tmp_path)
    before = read_catalog(copy).set_index("id")
    assert set(before["extraction_revision"]) == {extraction_revision()}
    moved = extraction_revision(replace(PriorExtractorSettings(), lip_test_low=3.0))
    assert moved != extraction_revision()
    monkeypatch.setattr(build_module, "extraction_revision", lambda: moved)
    summary = build_dataset(src, copy, pipeline=TINY, workers=0, bare_min_faces=4)
    assert (summary.built, summary.reextracted) == (0, 8)
    after = read_catalog(copy).set_index("id")
    assert set(after["extraction_revision"]) == {moved}
    assert list(after.loc[before.index, "extractor"]) == list(before["extractor"])
    assert (after.loc[before.index, "seconds_refine"] == before["seconds_refine"]).all()
    for sample_id, row in after.iterrows():
        assert row["exr_path"] != before.loc[sample_id, "exr_path"]
        assert read_exr(copy / row["exr_path"]).attributes["mkdata:extraction_revision"] == moved
    assert json.loads((copy / "dataset.json").read_text())["extraction_revision"] == moved
    again = build_dataset(src, copy, pipeline=TINY, workers=0, bare_min_faces=4)
    assert (again.built, again.reextracted) == (0, 0)


def test_another_extractor_only_reextracts(own, tmp_path):
    src, dataset, _ = own
    copy = _copy(dataset, tmp_path)
    before = read_catalog(copy).set_index("id")
    summary = build_dataset(src, copy, pipeline=TINY, workers=0, extractor="prior")
    assert (summary.built, summary.reextracted, summary.bare_subspace) == (0, 8, None)
    after = read_catalog(copy).set_index("id")
    assert set(after["extractor"]) == {"prior"}
    # the decomposition is the one already built: same timings, same layers to the bit
    assert (after["seconds_refine"] == before["seconds_refine"]).all()
    assert (after["recon_rmse"] == before["recon_rmse"]).all()
    raster = rasterize_layout(load_layout(), int(after["uv_size"].iloc[0]))
    prior = PriorExtractor()
    for sample_id, row in after.iterrows():
        assert row["exr_path"] != before.loc[sample_id, "exr_path"]
        new, old = (
            read_exr(copy / row["exr_path"]),
            read_exr(dataset / before.loc[sample_id, "exr_path"]),
        )
        for name in DECOMPOSITION_LAYERS:
            np.testing.assert_array_equal(new.layer(name), old.layer(name))
        albedo = torch.from_numpy(new.layer("albedo")).permute(2, 0, 1).contiguous()
        made = prior.extract(albedo, raster)
        # alpha is stored as half (schemas/exr-v1.json): equal to the half rounding
        np.testing.assert_array_equal(
            new.layer("alpha")[..., 0], made.alpha[0].numpy().astype(np.float16).astype(np.float32)
        )
        assert row["mean_makeup"] == pytest.approx(
            float((1 - made.alpha[0])[raster.masks["skin"]].mean()), abs=1e-6
        )
        metrics = json.loads((copy / row["exr_path"]).with_name("metrics.json").read_text())
        assert 0 < metrics["image_table1_srgb"]["final"]["rmse"] < 0.5
        assert all((copy / t).is_file() for t in row["thumbnails"])
    # no row refers to a subspace any more: the model files are gone
    assert not list((copy / "models").glob("bare-*.npz"))


def test_too_few_bare_faces_is_the_plain_prior_and_says_why(own, tmp_path):
    src, dataset, _ = own
    copy = _copy(dataset, tmp_path)
    summary = build_dataset(src, copy, pipeline=TINY, workers=0, bare_min_faces=7)
    assert (
        summary.bare_subspace["used"] is False
        and "6 ok non-makeup faces, fewer than 7" in summary.bare_subspace["reason"]
    )
    assert set(read_catalog(copy)["extractor"]) == {"prior"} and summary.reextracted == 8


def test_prior_dataset_outside_a_build_is_refused():
    with pytest.raises(ConfigError, match="is for mkdata build"):
        load_extractor("prior:dataset")


def test_a_failed_reextraction_keeps_the_sample_as_it_was(own, tmp_path, monkeypatch):
    import mkdata.dataset.worker as build

    src, dataset, _ = own
    copy = _copy(dataset, tmp_path)
    before = read_catalog(copy).set_index("id")
    broken = before.index[0]
    real = build.write_thumbnails

    def failing(folder, *args, **kwargs):  # the re-extraction of one sample fails half-way
        if broken in str(folder):
            raise OSError(28, "No space left on device")
        return real(folder, *args, **kwargs)

    monkeypatch.setattr(build, "write_thumbnails", failing)
    summary = build_dataset(src, copy, pipeline=TINY, workers=0, extractor="prior")
    assert [f["id"] for f in summary.reextract_failures] == [broken] and summary.reextracted == 7
    assert "No space left" in summary.reextract_failures[0]["error"]
    after = read_catalog(copy).set_index("id")
    assert after.loc[broken, "extractor"] == before.loc[broken, "extractor"]
    assert (
        after.loc[broken, "exr_path"] == before.loc[broken, "exr_path"]
        and (copy / after.loc[broken, "exr_path"]).is_file()
    )
    # its subspace stays while a row uses it
    assert (copy / model_file(after.loc[broken, "extractor"])).is_file()


@pytest.mark.slow
def test_kill_9_during_either_pass_then_resume(tmp_path, portraits):
    """Killed while decomposing or while re-extracting, the dataset stays consistent, and the next
    run ends with every sample on its held-out subspace and nothing left over."""
    import random
    import subprocess
    import sys
    import time

    from .test_crash import _check_consistent, kill_build_when

    src = _source(tmp_path / "src", portraits)
    dataset = tmp_path / "ds"
    command = [
        sys.executable,
        "-m",
        "mkdata",
        "build",
        str(src),
        "-o",
        str(dataset),
        "--pipeline",
        TINY,
        "--workers",
        "2",
        "--bare-min-faces",
        "4",
    ]
    models, samples = dataset / "models", dataset / "samples"

    def first_pass() -> bool:  # a sample written, no subspace fitted yet
        return any(samples.glob("*/*")) and not any(models.glob("*.npz"))

    def second_pass() -> bool:  # the subspaces fitted: the re-extraction starts
        return any(models.glob("*.npz"))

    landed = {
        "first pass": kill_build_when(command, first_pass, dataset),
        "second pass": kill_build_when(command, second_pass, dataset),
    }
    # and once more at a random point of the resumed build (or after it ended)
    started = time.monotonic()
    delay = random.Random(11).uniform(0.5, 6.0)
    landed["random"] = kill_build_when(command, lambda: time.monotonic() - started > delay, dataset)
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    frame = _check_consistent(dataset)
    assert len(frame) == 8 and set(frame["status"]) == {"ok"}
    assert all(e.startswith("prior:dataset/") for e in frame["extractor"])
    assert all((dataset / model_file(e)).is_file() for e in frame["extractor"])
    assert len(list((dataset / "samples").glob("*/*"))) == 8 and not list(dataset.rglob(".tmp*"))
    assert {f"models/{p.name}" for p in (dataset / "models").iterdir()} == {
        model_file(e) for e in frame["extractor"]
    }
    assert landed["first pass"] and landed["second pass"], landed


def test_cli_build_reports_the_subspaces_and_reextracts(own, tmp_path):
    from typer.testing import CliRunner

    from mkdata.cli import app

    src, dataset, _ = own
    copy = _copy(dataset, tmp_path)
    runner = CliRunner()
    result = runner.invoke(
        app,
        [
            "build",
            str(src),
            "-o",
            str(copy),
            "--pipeline",
            TINY,
            "--workers",
            "0",
            "--bare-min-faces",
            "4",
            "--bare-folds",
            "2",
        ],
    )
    text = " ".join(result.output.split())
    assert result.exit_code == 0, result.output
    # two folds instead of three: new held-out subspaces; the full one (the makeup faces') is the
    # same
    assert "(0 built, 8 reused, 6 re-extracted)" in text
    assert (
        "bare-skin subspaces of 6 non-makeup faces: full (K=3) and 2 with one fold held out (3-3 "
        "faces, K=1-1)" in text
    )
    assert json.loads((copy / "dataset.json").read_text())["bare_subspace"]["folds"] == 2
    result = runner.invoke(
        app,
        [
            "build",
            str(src),
            "-o",
            str(copy),
            "--pipeline",
            TINY,
            "--workers",
            "0",
            "--bare-min-faces",
            "100",
        ],
    )
    text = " ".join(result.output.split())
    assert (
        result.exit_code == 0
        and "no bare-skin subspace (6 ok non-makeup faces, fewer than 100): the plain prior" in text
    )
    assert set(read_catalog(copy)["extractor"]) == {"prior"}


def test_a_new_makeup_face_is_extracted_once(own, tmp_path, portraits):
    """Adding makeup faces leaves the subspaces as they are: the new face gets the full one in the
    first pass and nothing is re-extracted; adding a non-makeup face re-fits and re-extracts."""
    src, dataset, _ = own
    source = tmp_path / "src"
    shutil.copytree(src, source)
    copy = _copy(dataset, tmp_path)
    manifest = json.loads((copy / "dataset.json").read_text())
    (copy / "dataset.json").write_text(json.dumps({**manifest, "source": str(source.resolve())}))
    image = Image.open(portraits["astronaut"]).convert("RGB")
    ImageEnhance.Contrast(image).enhance(1.2).save(
        source / "images" / "makeup" / "astronaut_contrast.png"
    )
    summary = build_dataset(source, copy, pipeline=TINY, workers=0, bare_min_faces=4)
    assert (summary.built, summary.reused, summary.reextracted) == (1, 8, 0)
    frame = read_catalog(copy)
    new = frame[frame["source_path"].str.endswith("astronaut_contrast.png")].iloc[0]
    assert new["extractor"] == manifest["bare_subspace"]["parts"]["full"]["identity"]
    ImageEnhance.Contrast(image).enhance(0.9).save(
        source / "images" / "non-makeup" / "astronaut_soft.png"
    )
    summary = build_dataset(source, copy, pipeline=TINY, workers=0, bare_min_faces=4)
    assert (summary.built, summary.reextracted) == (1, 10) and summary.bare_subspace["faces"] == 7


def test_prior_dataset_folder_is_its_full_subspace(own, tmp_path):
    """``--extractor prior:DATASET`` (a folder) runs the prior with the subspace that dataset
    fitted on
    all its non-makeup faces: for single portraits, and for building another collection."""
    from typer.testing import CliRunner

    from mkdata.cli import app
    from mkdata.dataset.bare_subspaces import dataset_subspace, resolve_extractor_spec
    from mkdata.makeup.bare_subspace import BareSubspace

    src, dataset, _ = own
    full = (
        dataset
        / json.loads((dataset / "dataset.json").read_text())["bare_subspace"]["parts"]["full"][
            "file"
        ]
    )
    assert (
        dataset_subspace(dataset) == full
        and resolve_extractor_spec(f"prior:{dataset}") == f"prior:{full}"
    )
    extractor = load_extractor(resolve_extractor_spec(f"prior:{dataset}"))
    expected = BareSubspace.load(full)
    assert extractor.bare_subspace.name == full.name
    torch.testing.assert_close(extractor.bare_subspace.basis, expected.basis, rtol=0, atol=0)
    # mkdata extract on a decomposition outside the dataset records the file, not the folder
    row = read_catalog(dataset).iloc[0]
    outdir = tmp_path / "one"
    shutil.copytree((dataset / row["exr_path"]).parent, outdir)
    result = CliRunner().invoke(app, ["extract", str(outdir), "--extractor", f"prior:{dataset}"])
    assert result.exit_code == 0, result.output
    assert f"prior:{full}" in "".join(
        result.output.split()
    )  # the output names the file (rich wraps long lines)
    assert read_exr(outdir / "materials.exr").attributes["mkdata:extractor"] == f"prior:{full}"
    # another dataset built with it: every face re-extracted with that one file, recorded by name
    # and hash
    copy = _copy(dataset, tmp_path)
    result = CliRunner().invoke(
        app,
        [
            "build",
            str(src),
            "-o",
            str(copy),
            "--pipeline",
            TINY,
            "--workers",
            "0",
            "--extractor",
            f"prior:{dataset}",
        ],
    )
    assert result.exit_code == 0, result.output
    identities = set(read_catalog(copy)["extractor"])
    assert len(identities) == 1 and identities.pop().startswith(f"prior:{full.name}:")
    # naming the dataset being built is refused (that is prior:dataset)
    with pytest.raises(ConfigError, match="names the dataset being built"):
        build_dataset(src, copy, pipeline=TINY, workers=0, extractor=f"prior:{copy}")


def test_prior_dataset_folder_errors_say_why(own, tmp_path):
    from mkdata.dataset.bare_subspaces import resolve_extractor_spec

    src, dataset, _ = own
    with pytest.raises(ConfigError, match="resolve it to its subspace file first"):
        load_extractor(f"prior:{dataset}")  # below the dataset layer a folder is not looked into
    with pytest.raises(ConfigError, match="not a dataset of mkdata build"):
        resolve_extractor_spec(f"prior:{tmp_path}")
    copy = _copy(dataset, tmp_path)
    build_dataset(src, copy, pipeline=TINY, workers=0, bare_min_faces=7)
    with pytest.raises(ConfigError, match="6 ok non-makeup faces, fewer than 7"):
        resolve_extractor_spec(f"prior:{copy}")
    gone = tmp_path / "gone"
    shutil.copytree(dataset, gone, symlinks=True)
    for model in (gone / "models").glob("bare-full-*.npz"):
        model.unlink()
    with pytest.raises(ConfigError, match="is gone"):
        resolve_extractor_spec(f"prior:{gone}")
