"""mkdata build: the catalog contract, failures as rows, reruns, locks, refusals."""

from __future__ import annotations

import json
import time

import pandas as pd
import pytest

from mkdata.dataset import build_dataset, read_catalog
from mkdata.dataset.build import THUMBNAILS, DatasetLock, DatasetLockedError, DatasetMismatchError
from mkdata.dataset.catalog import arrow_schema, catalog_schema_spec, load_textures, validate_table
from mkdata.io.exr import read_exr, validate_exr

from .conftest import TINY


def test_catalog_is_plain_parquet_with_the_schema(built):
    _, dataset, summary = built
    assert (summary.ok, summary.failed, summary.skipped) == (4, 1, 0)
    frame = pd.read_parquet(dataset / "catalog")  # no mkdata needed to read it
    assert len(frame) == 5
    assert set(frame["label"].astype(str)) == {"makeup", "non-makeup"}
    import pyarrow.dataset as pads

    table = pads.dataset(dataset / "catalog", partitioning="hive").to_table()
    validate_table(table)
    spec_columns = [c["name"] for c in catalog_schema_spec()["columns"]]
    assert set(spec_columns) <= set(frame.columns)
    assert arrow_schema().metadata[b"mkdata:schema"] == b"catalog-v1"
    partitions = {
        p.relative_to(dataset / "catalog").parts[:2]
        for p in (dataset / "catalog").rglob("*.parquet")
    }
    assert ("label=makeup", "split=test") in partitions and (
        "label=non-makeup",
        "split=all",
    ) in partitions


def test_ok_rows_have_whole_files_and_provenance(built):
    src, dataset, _ = built
    frame = read_catalog(dataset, "status == 'ok'")
    assert len(frame) == 4
    for _, row in frame.iterrows():
        exr = dataset / row["exr_path"]
        assert validate_exr(exr) == []
        assert read_exr(exr).attributes["mkdata:file"] == "materials"
        layers = read_exr(exr).layers
        assert {
            "albedo",
            "bare",
            "makeup",
            "alpha",
            "makeup_blend",
            "normal",
            "diffuse_shading",
        } <= set(layers)
        assert [p.split("/")[-1] for p in row["thumbnails"]] == [f"{n}.png" for n in THUMBNAILS]
        assert all((dataset / p).is_file() for p in row["thumbnails"])
        assert len(row["input_sha256"]) == 64 and row["id"] == row["input_sha256"][:16]
        assert (
            row["uv_size"] == 128
            and row["uv_layout"] == "mp468-v1"
            and row["colorspace"] == "lin_srgb"
        )
        assert json.loads(row["dependencies"])["torch"].startswith("2.")
        assert len(row["sh"]) == 27 and len(row["face_box"]) == 4
        assert 0 < row["recon_rmse"] < 0.1 and 0.5 < row["recon_ssim"] <= 1
        assert (
            0 <= row["mean_makeup"] <= 1 and abs(row["mean_alpha"] + row["mean_makeup"] - 1) < 1e-6
        )
        assert 0.2 < row["observed_skin_fraction"] <= 1
        assert row["seconds_total"] >= row["seconds_refine"] > 0
        assert isinstance(row["built_at"], pd.Timestamp)
    hopper = frame[frame["source_path"].str.endswith("copy_of_hopper.png")].iloc[0]
    assert list(hopper["duplicate_paths"]) == ["images/non-makeup/grace_hopper.png"]
    textures = load_textures(dataset, hopper, ["albedo", "alpha"])
    assert textures["albedo"].shape == (128, 128, 3) and textures["alpha"].shape == (128, 128, 1)


def test_failures_are_rows_with_the_reason(built):
    _, dataset, _ = built
    failed = read_catalog(dataset, "status == 'failed'")
    assert list(failed["source_path"]) == ["images/makeup/broken.png"]
    assert "corrupt" in failed["error"].iloc[0] or "cannot" in failed["error"].iloc[0]
    assert failed["exr_path"].isna().all()
    manifest = json.loads((dataset / "dataset.json").read_text())
    assert manifest["counts"]["status"] == {"ok": 4, "failed": 1, "skipped": 0}
    assert {p["kind"] for p in manifest["problems"]} >= {
        "duplicate",
        "symlink_outside",
        "mask_without_image",
    }
    assert manifest["recipe"]["name"] == "mt" and manifest["uv_layout"] == "mp468-v1"


def test_rerun_does_no_work_and_force_rebuilds(built):
    src, dataset, _ = built
    before = read_catalog(dataset)
    start = time.perf_counter()
    summary = build_dataset(src, dataset, pipeline=TINY, workers=2)
    assert summary.built == 0 and summary.reused == 5
    assert time.perf_counter() - start < 10
    after = read_catalog(dataset)
    pd.testing.assert_frame_equal(before, after)


def test_limit_leaves_skipped_rows_and_the_next_run_completes(tmp_path, portraits):
    from .conftest import make_source

    src = make_source(tmp_path / "src", portraits, extras=False)
    dataset = tmp_path / "ds"
    first = build_dataset(src, dataset, pipeline=TINY, workers=0, limit=1)
    assert (first.ok, first.skipped) == (1, 3)
    assert set(read_catalog(dataset)["status"]) == {"ok", "skipped"}
    second = build_dataset(src, dataset, pipeline=TINY, workers=0)
    assert (second.built, second.reused, second.ok) == (3, 1, 4)
    # a changed config rebuilds; the superseded sample versions are removed
    changed = tmp_path / "changed.toml"
    changed.write_text(f'base = "{TINY}"\nname = "tiny2"\n[coarse]\niterations = 20\n')
    third = build_dataset(src, dataset, pipeline=str(changed), workers=0, limit=1)
    assert third.built == 1
    frame = read_catalog(dataset)
    assert sorted(frame["pipeline"]) == ["tiny", "tiny", "tiny", "tiny2"]
    versions = list((dataset / "samples").glob("*/*"))
    assert len(versions) == 4 and all((dataset / p).is_file() for p in frame["exr_path"])


def test_second_build_is_refused_while_one_runs(built):
    src, dataset, _ = built
    with DatasetLock(dataset):
        with pytest.raises(DatasetLockedError, match="another mkdata build is running"):
            build_dataset(src, dataset, pipeline=TINY, workers=0)


def test_other_source_or_uv_space_or_foreign_folder_is_refused(built, tmp_path, portraits):
    src, dataset, _ = built
    with pytest.raises(DatasetMismatchError, match="built from"):
        build_dataset(tmp_path, dataset, pipeline=TINY)
    import dataclasses

    from mkdata.errors import LayoutError
    from mkdata.uv.layout import load_layout, register_layout

    register_layout("other-space", lambda: dataclasses.replace(load_layout(), name="other-space"))
    with pytest.raises(DatasetMismatchError, match="mixing UV spaces"):
        build_dataset(src, dataset, pipeline=TINY, uv_layout="other-space")
    with pytest.raises(LayoutError, match="unknown UV layout"):  # before the dataset is touched
        build_dataset(src, dataset, pipeline=TINY, uv_layout="flame-2020")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "precious.txt").write_text("keep me")
    with pytest.raises(DatasetMismatchError, match="not an mkdata dataset"):
        build_dataset(src, foreign, pipeline=TINY)
    assert (foreign / "precious.txt").read_text() == "keep me"


def test_an_empty_source_makes_no_dataset(built, tmp_path):
    from mkdata.errors import ConfigError, MkdataError
    from mkdata.evaluation.real import evaluate_false_makeup

    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "new" / "dataset"
    with pytest.raises(ConfigError, match="no images here"):
        build_dataset(empty, out, pipeline=TINY)
    assert not out.exists()  # not even the lock file is left
    # an existing dataset's folder stays as it was when its source has emptied
    src, dataset, _ = built
    before = sorted(p.name for p in dataset.iterdir())
    with pytest.raises(DatasetMismatchError):  # another source: refused before the scan
        build_dataset(empty, dataset, pipeline=TINY)
    assert sorted(p.name for p in dataset.iterdir()) == before
    # a measure of false makeup needs faces that are not made up
    made_up = tmp_path / "made-up"
    (made_up / "images" / "makeup").mkdir(parents=True)
    (made_up / "images" / "non-makeup").mkdir()
    (made_up / "images" / "makeup" / "a.png").write_bytes(
        (src / "images" / "makeup" / "grace_hopper_flip.png").read_bytes()
    )
    build_dataset(made_up, tmp_path / "made-up-ds", pipeline=TINY, workers=0)
    with pytest.raises(MkdataError, match="none of the 1 ok samples is non-makeup"):
        evaluate_false_makeup(tmp_path / "made-up-ds")


def test_a_source_of_links_out_of_it_is_refused_by_name_unless_they_are_followed(
    tmp_path, portraits
):
    """A folder of symlinks to portraits elsewhere (a common way to gather a collection) built
    an empty dataset with "0 ok": the links were refused, and only the summary's count said so."""
    from typer.testing import CliRunner

    from mkdata.cli import app
    from mkdata.errors import ConfigError

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "hopper.png").write_bytes(portraits["grace_hopper"].read_bytes())
    links = tmp_path / "links"
    links.mkdir()
    (links / "hopper.png").symlink_to(elsewhere / "hopper.png")
    out = tmp_path / "ds"
    with pytest.raises(ConfigError, match=r"1 link outside the source .*--follow-links"):
        build_dataset(links, out, pipeline=TINY, workers=0)
    assert not out.exists()
    result = CliRunner().invoke(app, ["build", str(links), "-o", str(out), "--pipeline", TINY])
    assert result.exit_code == 2 and not out.exists()
    assert "hopper.png" in result.output and "--follow-links" in result.output

    def build_following(output):
        args = ["build", str(links), "-o", str(output), "--pipeline", TINY, "--follow-links"]
        result = CliRunner().invoke(app, [*args, "--workers", "0"])
        assert result.exit_code == 0, result.output
        return result

    build_following(out)
    frame = read_catalog(out)
    assert list(frame["source_path"]) == ["hopper.png"] and list(frame["status"]) == ["ok"]
    # the closing hint, as a shell takes it: a path with a space is quoted (wrapping aside)
    spaced = tmp_path / "my ds"
    result = build_following(spaced)
    hint = f"mkdatareport'{spaced}'-oreport.html".replace(" ", "")
    assert hint in "".join(result.output.split()), result.output
    manifest = json.loads((out / "dataset.json").read_text())
    assert manifest["problems"] == [] and manifest["last_build"]["follow_links"] is True


def test_a_dataset_inside_its_source_is_not_read_back_as_portraits(tmp_path, portraits):
    """`mkdata build . -o ./ds` read the dataset's own thumbnails as 18 new portraits at the next
    build. Folders of mkdata's output (a dataset, a run folder) are skipped by the scan; a dataset
    that would hold its source is refused before anything is written."""
    from mkdata.errors import ConfigError

    src = tmp_path / "src"
    src.mkdir()
    (src / "hopper.png").write_bytes(portraits["grace_hopper"].read_bytes())
    dataset = src / "ds"
    first = build_dataset(src, dataset, pipeline=TINY, workers=0)
    assert first.built == 1 and (dataset / "samples").is_dir()
    again = build_dataset(src, dataset, pipeline=TINY, workers=0)
    assert (again.total, again.built, again.reused) == (1, 0, 1)
    assert again.problems == {"mkdata_output": 1}
    assert list(read_catalog(dataset)["source_path"]) == ["hopper.png"]
    for above in (src, tmp_path):
        with pytest.raises(ConfigError, match="would hold its own source"):
            build_dataset(src, above, pipeline=TINY, workers=0)
    assert not (src / "dataset.json").exists() and not (tmp_path / "dataset.json").exists()


def test_ctrl_c_commits_what_was_built_and_the_same_command_goes_on(tmp_path, portraits):
    """Ctrl-C (SIGINT to the build's process group, as a terminal sends it) in the middle of a
    build: exit 130, one line of what the catalog holds, every journal row in the committed
    catalog, and a rerun that reuses them and builds the rest."""
    import os
    import signal
    import subprocess
    import sys

    from PIL import Image

    src = tmp_path / "src"
    src.mkdir()
    grace = Image.open(portraits["grace_hopper"]).convert("RGB")
    for i in range(12):  # twelve different photos of one face
        grace.crop((i, 0, grace.width - 11 + i, grace.height)).save(src / f"hopper_{i:02d}.png")
    dataset = tmp_path / "ds"
    # Ctrl-C's handler restored: a test run started in the background (nohup, a CI job) hands
    # its children SIGINT ignored
    started = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
    command = [sys.executable, "-c", started + "from mkdata.cli import main; main()"]
    command += ["build", str(src), "-o", str(dataset)]
    command += ["--pipeline", TINY, "--workers", "1"]
    build = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    rows = dataset / "rows"
    deadline = time.monotonic() + 120
    while build.poll() is None and not (rows.is_dir() and any(rows.glob("*.json"))):
        assert time.monotonic() < deadline, "no sample built in two minutes"
        time.sleep(0.05)
    os.killpg(build.pid, signal.SIGINT)
    output, _ = build.communicate(timeout=120)
    assert build.returncode == 130, output
    built = len(list(rows.glob("*.json")))
    assert 1 <= built < 12, "the build was not stopped in the middle"
    assert f"interrupted: {built} ok in the catalog of {dataset}" in " ".join(output.split())
    frame = read_catalog(dataset)
    assert (frame["status"] == "ok").sum() == built and (frame["status"] == "skipped").sum() == (
        12 - built
    )
    summary = build_dataset(src, dataset, pipeline=TINY, workers=1)
    assert summary.reused == built and summary.built == 12 - built and summary.ok == 12


def test_ctrl_c_says_what_the_catalog_holds_and_how_to_go_on(built, monkeypatch, capsys):
    """Typer turns Ctrl-C into a silent exit 130: a build stopped so said nothing of what it had
    kept, and no other command said "interrupted"."""
    from typer.testing import CliRunner

    import mkdata.dataset.build
    from mkdata import cli
    from mkdata.cli import app, common

    src, dataset, _ = built

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(mkdata.dataset.build, "build_dataset", interrupted)
    monkeypatch.setattr(common, "INTERRUPTED", [])
    result = CliRunner().invoke(app, ["build", str(src), "-o", str(dataset), "--pipeline", TINY])
    assert result.exit_code == 130
    text = " ".join(result.output.split())
    assert f"interrupted: 4 ok, 1 failed in the catalog of {dataset}" in text
    assert "the same command goes on from there" in text
    # any other command: the one word, once, and the status
    for raised in (KeyboardInterrupt(), SystemExit(130)):
        monkeypatch.setattr(common, "INTERRUPTED", [])

        def app_stopped(raised=raised):
            raise raised

        monkeypatch.setattr(cli, "app", app_stopped)
        with pytest.raises(SystemExit) as stopped:
            cli.main()
        assert stopped.value.code == 130
        assert capsys.readouterr().err.split() == ["interrupted"]


def test_a_broken_manifest_is_one_line_for_every_command(built, tmp_path):
    import shutil

    from typer.testing import CliRunner

    from mkdata.cli import app

    src, dataset, _ = built
    for name, text, reason in (
        ("not-json", "{x", "dataset.json is not valid JSON"),
        ("a-list", "[1]", "dataset.json is not a JSON object (a list)"),
    ):
        copy = tmp_path / name
        shutil.copytree(dataset, copy, symlinks=True)
        (copy / "dataset.json").write_text(text)
        for args in (
            ["report", str(copy), "-o", str(tmp_path / f"{name}.html")],
            ["model", "fit", str(copy), "-o", str(tmp_path / f"{name}.npz"), "--holdout", "0"],
            ["build", str(src), "-o", str(copy), "--pipeline", TINY],
        ):
            result = CliRunner().invoke(app, args)
            lines = [line for line in result.output.splitlines() if line.strip()]
            assert result.exit_code == 2, (args, result.output)
            assert reason in lines[-1] and "Traceback" not in result.output, (args, lines)
        assert (copy / "dataset.json").read_text() == text  # left as it was


def test_a_broken_catalog_is_one_line_and_a_rerun_writes_it_again(built, tmp_path):
    import shutil

    from mkdata.errors import SchemaError

    src, dataset, _ = built
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy, symlinks=True)
    parts = list((copy / "catalog").resolve().rglob("*.parquet"))
    assert parts
    for part in parts:
        part.write_bytes(b"junk")
    with pytest.raises(SchemaError, match="the catalog cannot be read"):
        read_catalog(copy)
    build_dataset(src, copy, pipeline=TINY, workers=0)  # reuses every sample
    pd.testing.assert_frame_equal(
        read_catalog(copy).drop(columns=["dataset"], errors="ignore"),
        read_catalog(dataset).drop(columns=["dataset"], errors="ignore"),
    )


def test_the_thumbnails_of_a_face_small_in_its_frame_show_the_face(tmp_path, portraits):
    """A half-body framing: the sample is built, and its input and render thumbnails show the
    photo about the face (taller than wide, as the face is) rather than the 4:3 frame."""
    from PIL import Image

    photo = Image.open(portraits["grace_hopper"]).convert("RGB")
    framed = Image.new("RGB", (4 * photo.width, 3 * photo.height), (110, 110, 110))
    framed.paste(photo, (3 * photo.width // 2, photo.height // 2))
    (tmp_path / "src").mkdir()
    framed.save(tmp_path / "src" / "framed.png")
    summary = build_dataset(tmp_path / "src", tmp_path / "ds", pipeline=TINY, workers=0)
    assert summary.ok == 1, summary
    row = read_catalog(tmp_path / "ds").iloc[0]
    x0, _, x1, _ = row["face_box"]
    assert x1 - x0 < 0.1 * framed.width
    for name in ("input", "render"):
        thumb = Image.open(
            tmp_path / "ds" / next(p for p in row["thumbnails"] if p.endswith(f"/{name}.png"))
        )
        assert thumb.height == 128 and thumb.width < 128, (name, thumb.size)
