"""A real multi-node Ray cluster on this machine (``ray.cluster_utils.Cluster``: a head and two
worker nodes, each its own raylet) building into the S3 server of test_object_store: no node
writes to the driver's folder, the catalog equals a local build's, a node removed in the middle
of the build loses and duplicates nothing, and a rerun is a no-op."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import pandas as pd
import pytest

from tests.dataset.test_object_store import TINY, s3_server  # noqa: F401 (the fixture)


@pytest.fixture(scope="module")
def sources(tmp_path_factory, portraits):
    """Six distinct portraits (the two public-domain ones, mirrored and cropped)."""
    from PIL import Image, ImageOps

    folder = tmp_path_factory.mktemp("cluster-source")
    for name, path in portraits.items():
        image = Image.open(path).convert("RGB")
        w, h = image.size
        image.save(folder / f"{name}.png")
        ImageOps.mirror(image).save(folder / f"{name}-mirrored.png")
        image.crop((w // 20, h // 20, w - w // 20, h - h // 20)).save(folder / f"{name}-crop.png")
    return folder


@pytest.fixture()
def cluster():
    ray = pytest.importorskip("ray", reason="ray is an optional dependency (mkdata[ray])")
    from ray.cluster_utils import Cluster

    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 0, "object_store_memory": 128 * 1024 * 1024},
    )
    nodes = [cluster.add_node(num_cpus=1, object_store_memory=128 * 1024 * 1024) for _ in range(2)]
    cluster.wait_for_nodes()
    yield cluster, nodes
    ray.shutdown()
    cluster.shutdown()


def test_cluster_build_into_s3_survives_losing_a_node(s3_server, sources, cluster, tmp_path):  # noqa: F811
    import ray

    from mkdata.dataset import build_dataset, read_catalog
    from mkdata.dataset.store import ObjectStore

    head, (first, second) = cluster
    url = "s3://mkdata-test/datasets/cluster"
    removed = threading.Event()

    def on_row(row: dict) -> None:  # the first sample is in: take a worker node away
        if not removed.is_set():
            removed.set()
            head.remove_node(second, allow_graceful=False)

    summary = build_dataset(
        sources,
        url,
        pipeline=TINY,
        executor="ray",
        ray_address=head.address,
        workers=2,
        on_row=on_row,
    )
    assert removed.is_set()
    assert summary.ok == 6 and summary.failed == 0
    ray.shutdown()
    # nothing was written next to the driver: the dataset is only on the store
    assert not any(Path.cwd().glob("s3:*"))
    store = ObjectStore(url)
    frame = read_catalog(url)
    versions = {}
    for rel in store.list_files("samples"):
        sample, version = rel.split("/")[1:3]
        versions.setdefault(sample, set()).add(version)
    assert set(versions) == set(frame["id"])
    assert all(len(v) == 1 for v in versions.values())  # no duplicate, no orphan
    assert len(store.list_files("rows")) == 6
    # the same threads as the cluster's tasks (one each): the results are then the same to 1e-4
    local = build_dataset(sources, tmp_path / "local", pipeline=TINY, workers=0, threads=1)
    assert local.ok == 6
    ours = read_catalog(tmp_path / "local").set_index("id").sort_index()
    theirs = frame.set_index("id").sort_index()
    assert list(ours.index) == list(theirs.index)
    assert (ours["status"] == theirs["status"]).all()
    for column in ("recon_rmse", "recon_ssim", "mean_makeup"):
        pd.testing.assert_series_equal(theirs[column], ours[column], atol=1e-4, check_names=False)
    workers = set(theirs["worker"])
    assert len(workers) >= 1
    again = build_dataset(
        sources, url, pipeline=TINY, executor="ray", ray_address=head.address, workers=1
    )
    assert (again.built, again.reused) == (0, 6)
    shutil.rmtree(tmp_path / "local")
