"""The Ray executor gives the catalog of a local build."""

from __future__ import annotations

import numpy as np
import pytest

from mkdata.dataset import build_dataset, read_catalog

from .conftest import TINY, make_source

COMPARED = [
    "recon_rmse",
    "recon_ssim",
    "coarse_rmse",
    "mean_makeup",
    "observed_fraction",
    "detection_score",
]


def _compare(a, b):
    assert list(a["id"]) == list(b["id"])
    assert list(a["status"]) == list(b["status"])
    for column in COMPARED:
        np.testing.assert_allclose(
            a[column].to_numpy(float), b[column].to_numpy(float), atol=1e-5, err_msg=column
        )
    ok = (a["status"] == "ok").to_numpy()
    np.testing.assert_allclose(np.stack(a["sh"][ok]), np.stack(b["sh"][ok]), atol=1e-5)


@pytest.mark.slow
def test_ray_and_local_builds_agree(tmp_path, portraits, monkeypatch):
    """Without --ray-address the build starts a Ray of its own, even where RAY_ADDRESS names a
    cluster (here one nobody runs: joining it would fail)."""
    pytest.importorskip("ray")
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:9")
    src = make_source(tmp_path / "src", portraits, extras=False)
    local = build_dataset(src, tmp_path / "local", pipeline=TINY, workers=2, limit=2)
    ray = build_dataset(src, tmp_path / "ray", pipeline=TINY, workers=2, executor="ray", limit=2)
    assert (local.ok, ray.ok) == (2, 2)
    a, b = read_catalog(tmp_path / "local"), read_catalog(tmp_path / "ray")
    _compare(a, b)


@pytest.mark.realdata
@pytest.mark.slow
def test_real_samples_with_both_executors(tmp_path, shared_data):
    pytest.importorskip("ray")
    src = shared_data / "ladn-sample"
    local = build_dataset(src, tmp_path / "local", pipeline=TINY, workers=2, limit=2)
    ray = build_dataset(src, tmp_path / "ray", pipeline=TINY, workers=2, executor="ray", limit=2)
    assert local.ok == ray.ok == 2
    _compare(read_catalog(tmp_path / "local"), read_catalog(tmp_path / "ray"))


def test_a_ray_address_nothing_answers_at_is_one_line_before_the_dataset_exists(
    tmp_path, portraits, monkeypatch
):
    """ray.init waits without end for an address nobody listens on: the build refuses it at once
    and makes no dataset."""
    import socket
    import time

    from mkdata.errors import ConfigError

    pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    src = make_source(tmp_path / "src", portraits, extras=False)
    with socket.socket() as probe:  # a port that was free a moment ago: nothing listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    for address, reason in (
        (f"ray://127.0.0.1:{port}", "no Ray cluster answers at 127.0.0.1"),
        ("nonsense", "nonsense"),
        # (a Ray that another run left behind may be named and found silent)
        ("auto", "no Ray cluster (runs on this machine and RAY_ADDRESS names none|answers at)"),
    ):
        start = time.perf_counter()
        with pytest.raises(ConfigError, match=reason) as caught:
            build_dataset(src, tmp_path / "ds", pipeline=TINY, executor="ray", ray_address=address)
        assert time.perf_counter() - start < 30
        assert "\n" not in str(caught.value) and address in str(caught.value)
        assert not (tmp_path / "ds").exists()
