"""Datasets on an S3-compatible store: a real S3 server (moto's server mode) started on
127.0.0.1 by the tests, the real client (s3fs / botocore) talking HTTP to it."""

from __future__ import annotations

import json
import shutil
import socket
from pathlib import Path

import pandas as pd
import pytest

TINY = str(Path(__file__).resolve().parents[1] / "data" / "tiny-pipeline.toml")


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def s3_server():
    """``http://127.0.0.1:PORT``, an S3 server for this module, with the environment a user of
    an S3-compatible store sets (credentials and ``AWS_ENDPOINT_URL``)."""
    server_mod = pytest.importorskip("moto.server", reason="moto[server] is a dev dependency")
    pytest.importorskip("s3fs", reason="s3fs is a dev dependency")
    port = _free_port()
    server = server_mod.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    patch = pytest.MonkeyPatch()
    for key, value in {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": endpoint,
    }.items():
        patch.setenv(key, value)
    import s3fs

    s3fs.S3FileSystem.clear_instance_cache()
    fs = s3fs.S3FileSystem(client_kwargs={"endpoint_url": endpoint})
    if not fs.exists("mkdata-test"):  # moto keeps its buckets for the whole test process
        fs.mkdir("mkdata-test")
    yield endpoint
    patch.undo()
    server.stop()


@pytest.fixture(scope="module")
def source(tmp_path_factory, portraits):
    folder = tmp_path_factory.mktemp("s3-source")
    for name, path in portraits.items():
        shutil.copyfile(path, folder / f"{name}{path.suffix}")
    return folder


def _options(endpoint: str) -> dict:
    return {"client_kwargs": {"endpoint_url": endpoint}}


def test_build_into_s3_equals_a_local_build_and_reruns_as_a_no_op(s3_server, source, tmp_path):
    from typer.testing import CliRunner

    from mkdata.cli import app
    from mkdata.dataset import build_dataset, read_catalog

    url = "s3://mkdata-test/datasets/one"
    runner = CliRunner()
    result = runner.invoke(
        app, ["build", str(source), "-o", url, "--pipeline", TINY, "--workers", "0"]
    )
    assert result.exit_code == 0, result.output
    # pandas reads the catalog with no mkdata, as a user would
    frame = pd.read_parquet(f"{url}/catalog", storage_options=_options(s3_server))
    assert len(frame) == 2 and set(frame["status"]) == {"ok"}
    # every file a row names is on the store, and nothing was written locally
    import s3fs

    fs = s3fs.S3FileSystem(client_kwargs={"endpoint_url": s3_server})
    for _, row in frame.iterrows():
        assert fs.exists(f"mkdata-test/datasets/one/{row['exr_path']}")
        assert all(fs.exists(f"mkdata-test/datasets/one/{t}") for t in row["thumbnails"])
    assert not Path("s3:").exists()
    local = build_dataset(source, tmp_path / "local", pipeline=TINY, workers=0)
    assert local.ok == 2
    theirs = read_catalog(url).set_index("id")
    ours = read_catalog(tmp_path / "local").set_index("id")
    assert sorted(theirs.index) == sorted(ours.index)
    for column in ("status", "label", "uv_layout", "build_hash", "extractor"):
        assert theirs[column].to_dict() == ours[column].to_dict()
    for column in ("recon_rmse", "recon_ssim", "mean_makeup"):
        pd.testing.assert_series_equal(theirs[column], ours[column], atol=1e-4, check_names=False)
    again = build_dataset(source, url, pipeline=TINY, workers=0)
    assert (again.built, again.reused, again.reextracted) == (0, 2, 0)
    # the catalog command and the textures read from the store
    listed = runner.invoke(app, ["catalog", url, "--format", "json"])
    assert listed.exit_code == 0, listed.output
    assert len(json.loads(listed.output)) == 2
    from mkdata.dataset import load_textures

    layers = load_textures(url, theirs.reset_index().iloc[0], ["albedo", "alpha"])
    assert layers["albedo"].shape[-1] == 3 and layers["alpha"].shape[-1] == 1
    # report (thumbnails fetched from the store), false makeup and a model fit read it too
    page = tmp_path / "report.html"
    assert runner.invoke(app, ["report", url, "-o", str(page)]).exit_code == 0
    copies = sorted((tmp_path / "report_files").glob("*.png"))
    assert len(copies) == 2 * 9 and all(p.stat().st_size > 100 for p in copies)
    result = runner.invoke(app, ["eval", "false-makeup", url, "-o", str(tmp_path / "fm.json")])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "fm.json").read_text())["n"] == 2
    result = runner.invoke(app, ["eval", "real", url, "-o", str(tmp_path / "real.json")])
    assert result.exit_code == 0, result.output
    real = json.loads((tmp_path / "real.json").read_text())
    assert real["n"] == 2 and real["summary"]["final_rmse"]["n"] == 2  # metrics.json were read
    result = runner.invoke(
        app,
        ["model", "fit", url, "-o", str(tmp_path / "m.npz"), "--kind", "albedo", "--holdout", "0"],
    )
    assert result.exit_code == 0, result.output


def test_a_lease_keeps_a_second_build_out_and_a_dead_ones_lease_is_taken_over(s3_server, source):
    import time

    from mkdata.dataset import build_dataset
    from mkdata.dataset.journal import DatasetLockedError
    from mkdata.dataset.store import ObjectStore

    url = "s3://mkdata-test/datasets/leased"
    store = ObjectStore(url)
    holder = {"holder": "pid 1 on elsewhere", "renewed": time.time()}
    assert store.create_exclusive(".lock", json.dumps(holder).encode())
    assert not store.create_exclusive(".lock", b"{}")  # the conditional PUT refuses a second
    with pytest.raises(DatasetLockedError, match="pid 1 on elsewhere"):
        build_dataset(source, url, pipeline=TINY, workers=0)
    assert not store.exists("dataset.json")  # nothing was written
    store.put_json(".lock", {**holder, "renewed": time.time() - 3600})  # its holder died
    summary = build_dataset(source, url, pipeline=TINY, workers=0)
    assert summary.ok == 2 and not store.exists(".lock")


def test_damaged_and_orphaned_objects_are_found_and_rebuilt(s3_server, source):
    from mkdata.dataset import build_dataset, read_catalog
    from mkdata.dataset.store import ObjectStore

    url = "s3://mkdata-test/datasets/damaged"
    build_dataset(source, url, pipeline=TINY, workers=0)
    store = ObjectStore(url)
    rows = read_catalog(url)
    first = rows.iloc[0]
    # a same-size corruption is found by --verify only; a truncation by the size check
    data = bytearray(store.get_bytes(first["exr_path"]))
    data[-10:] = b"\0" * 10
    store.put_bytes(first["exr_path"], bytes(data))
    assert build_dataset(source, url, pipeline=TINY, workers=0).built == 0
    assert build_dataset(source, url, pipeline=TINY, workers=0, verify=True).built == 1
    second = read_catalog(url).set_index("id").loc[rows.iloc[1]["id"]]
    store.put_bytes(second["exr_path"], b"truncated")
    summary = build_dataset(source, url, pipeline=TINY, workers=0)
    assert (summary.built, summary.reused) == (1, 1)
    # an upload whose build died before its row is collected by the next build
    store.put_bytes(f"samples/{first['id']}/deadbeef-1/materials.exr", b"partial")
    build_dataset(source, url, pipeline=TINY, workers=0)
    assert not store.exists(f"samples/{first['id']}/deadbeef-1/materials.exr")
    versions = {rel.split("/")[2] for rel in store.list_files(f"samples/{first['id']}")}
    assert len(versions) == 1  # one version per sample, the catalog's


def test_unreachable_store_is_a_one_line_error(s3_server, source):
    from typer.testing import CliRunner

    from mkdata.cli import app

    result = CliRunner().invoke(
        app, ["build", str(source), "-o", "s3://no-such-bucket/x", "--pipeline", TINY]
    )
    assert result.exit_code == 2
    assert "no such bucket" in " ".join(result.output.split())


def test_the_datasets_own_bare_skin_subspaces_live_on_the_store(s3_server, portraits, tmp_path):
    """``prior:dataset`` on an object store: the driver fits the subspaces, uploads them under
    ``models/``, and the workers download the one their task names."""
    from PIL import Image, ImageOps

    from mkdata.dataset import build_dataset, read_catalog
    from mkdata.dataset.store import ObjectStore

    bare = tmp_path / "src" / "images" / "non-makeup"
    bare.mkdir(parents=True)
    (tmp_path / "src" / "images" / "makeup").mkdir()
    for name, path in portraits.items():
        image = Image.open(path).convert("RGB")
        image.save(bare / f"{name}.png")
        ImageOps.mirror(image).save(bare / f"{name}-mirrored.png")
    shutil.copyfile(portraits["grace_hopper"], tmp_path / "src" / "images" / "makeup" / "a.jpg")
    url = "s3://mkdata-test/datasets/subspaces"
    summary = build_dataset(
        tmp_path / "src", url, pipeline=TINY, workers=0, layout="mt", bare_min_faces=4, bare_folds=2
    )
    assert summary.ok == 5 and summary.bare_subspace["used"], summary.bare_subspace
    store = ObjectStore(url)
    models = sorted(rel for rel in store.list_files("models"))
    assert len(models) == 3  # full and one per fold
    extractors = set(read_catalog(url)["extractor"])
    assert {e.split(":")[0] for e in extractors} == {"prior"} and all(
        "dataset/" in e for e in extractors
    )
    again = build_dataset(
        tmp_path / "src", url, pipeline=TINY, workers=0, layout="mt", bare_min_faces=4, bare_folds=2
    )
    assert (again.built, again.reextracted) == (0, 0)


def test_a_source_on_the_store_builds_the_same_dataset_as_its_folder(s3_server, source, tmp_path):
    """``mkdata build s3://.../portraits``: the driver scans a mirror; a worker that cannot see
    the mirror (another node) fetches its files and checks their sha256; hostile object names and
    a file replaced after the scan are one-line errors."""
    import s3fs
    from typer.testing import CliRunner

    from mkdata.cli import app
    from mkdata.dataset import build_dataset, read_catalog
    from mkdata.dataset.sources import fetch_sample_file, mirror_source
    from mkdata.dataset.worker import source_file
    from mkdata.errors import ConfigError, MkdataError

    fs = s3fs.S3FileSystem(client_kwargs={"endpoint_url": s3_server})
    for path in sorted(source.iterdir()):
        fs.put_file(str(path), f"mkdata-test/sources/plain/{path.name}")
    url = "s3://mkdata-test/sources/plain"
    cache = tmp_path / "cache"
    result = CliRunner().invoke(
        app,
        ["build", url, "-o", str(tmp_path / "remote"), "--pipeline", TINY, "--workers", "0"],
        env={"MKDATA_CACHE": str(cache)},
    )
    assert result.exit_code == 0, result.output
    local = build_dataset(source, tmp_path / "local", pipeline=TINY, workers=0)
    assert local.ok == 2
    theirs = read_catalog(tmp_path / "remote").set_index("id")
    ours = read_catalog(tmp_path / "local").set_index("id")
    assert sorted(theirs.index) == sorted(ours.index)
    for column in ("status", "source_path", "input_sha256", "label"):
        assert theirs[column].to_dict() == ours[column].to_dict()
    pd.testing.assert_series_equal(
        theirs["recon_rmse"], ours["recon_rmse"], atol=1e-4, check_names=False
    )
    manifest = json.loads((tmp_path / "remote" / "dataset.json").read_text())
    assert manifest["source"] == url
    # a rerun from the same URL reuses everything; the folder's own dataset refuses the URL
    again = build_dataset(
        url, tmp_path / "remote", pipeline=TINY, workers=0, source_cache=cache / "x"
    )
    assert (again.built, again.reused) == (0, 2)
    with pytest.raises(MkdataError, match="was built from"):
        build_dataset(url, tmp_path / "local", pipeline=TINY, workers=0, source_cache=cache / "y")

    # another node: the driver's mirror path does not exist there
    row = theirs.reset_index().iloc[0]
    task = {
        "source": str(tmp_path / "not-on-this-node"),
        "source_url": url,
        "source_cache": str(tmp_path / "node-cache"),
    }
    fetched = source_file(task, row["source_path"], row["input_sha256"])
    assert fetched.is_file() and str(fetched).startswith(str(tmp_path / "node-cache"))
    assert fetched.read_bytes() == (source / row["source_path"]).read_bytes()
    # replaced on the store after the scan: refused, naming the object
    fs.pipe_file(f"mkdata-test/sources/plain/{row['source_path']}", b"not the scanned image")
    with pytest.raises(MkdataError, match="changed on the store"):
        fetch_sample_file(
            url, row["source_path"], sha256=row["input_sha256"], cache=tmp_path / "fresh"
        )

    # object names that would leave the mirror are refused before any download
    fs.pipe_file("mkdata-test/sources/evil/a.png", b"x")
    fs.pipe_file("mkdata-test/sources/evil/sub/../../escape.png", b"x")
    names = fs.find("mkdata-test/sources/evil")
    if any(".." in n for n in names):  # the store kept the name as given
        with pytest.raises(ConfigError, match="not a plain path"):
            mirror_source("s3://mkdata-test/sources/evil", tmp_path / "evil")
        assert not (tmp_path / "escape.png").exists()
    with pytest.raises(ConfigError, match="not a plain path"):
        fetch_sample_file(url, "../escape.png", cache=tmp_path / "evil2")
    with pytest.raises(ConfigError, match="no files"):
        mirror_source("s3://mkdata-test/sources/none", tmp_path / "none")

    # two sources given one --source-cache: each gets its own mirror, neither deletes the other's
    fs.pipe_file("mkdata-test/sources/other/b.png", b"y")
    shared = tmp_path / "shared-cache"
    first = mirror_source(url, shared)
    second = mirror_source("s3://mkdata-test/sources/other", shared)
    assert first != second and first.parent == second.parent == shared
    assert sorted(p.name for p in second.iterdir() if not p.name.startswith(".")) == ["b.png"]
    assert (first / row["source_path"]).is_file()
