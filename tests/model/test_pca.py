"""TexturePCA: known-answer low-rank data, out-of-core = in-memory, save/load, sampling."""

from __future__ import annotations

import numpy as np
import pytest

from mkdata.errors import ConfigError
from mkdata.model.pca import TexturePCA


def low_rank(n=120, rank=3, size=16, channels=3, seed=0):
    rng = np.random.default_rng(seed)
    basis = rng.standard_normal((rank, channels, size, size)).astype(np.float32)
    codes = rng.standard_normal((n, rank)) * np.array([3.0, 2.0, 1.0][:rank])
    return (0.5 + 0.05 * np.einsum("nk,kchw->nchw", codes, basis)).astype(np.float32)


@pytest.fixture()
def mask():
    m = np.zeros((16, 16), bool)
    m[2:14, 3:13] = True
    return m


def test_recovers_a_low_rank_family_exactly(mask):
    X = low_rank()
    pca = TexturePCA(5, mask).fit(X)
    assert pca.explained_variance_ratio_[:3].sum() == pytest.approx(1.0, abs=1e-5)
    assert (
        pca.explained_variance_ratio_[0]
        > pca.explained_variance_ratio_[1]
        > pca.explained_variance_ratio_[2]
    )
    errors = pca.reconstruction_rmse(X)
    assert errors[0] > errors[1] > errors[2] > 1e-3 and errors[3] < 1e-5
    assert pca.score(X) == pytest.approx(1.0, abs=1e-6)
    recon = pca.reconstruct(X)
    np.testing.assert_allclose(recon[:, :, mask], X[:, :, mask], atol=1e-4)
    assert np.all(recon[:, :, ~mask] == 0)


def test_out_of_core_batches_match_the_in_memory_fit(mask):
    X = low_rank(n=150)
    whole = TexturePCA(4, mask, batch_size=200).fit(X)
    streamed = TexturePCA(4, mask, batch_size=16).fit(iter([X[:37], X[37:90], X[90:]]))
    np.testing.assert_allclose(
        streamed.explained_variance_[:3], whole.explained_variance_[:3], rtol=1e-3
    )
    for k in range(3):  # the same subspace (components up to sign)
        assert abs(float((streamed.components_[k] * whole.components_[k]).sum())) == pytest.approx(
            1.0, abs=1e-3
        )


def test_save_load_round_trip_and_sampling_statistics(tmp_path, mask):
    from mkdata.model.pca import load_npz, save_npz

    X = low_rank()
    pca = TexturePCA(3, mask).fit(X)
    save_npz(tmp_path / "m.npz", pca.arrays(), {"kind": "test"})
    arrays, meta = load_npz(tmp_path / "m.npz")
    again = TexturePCA.from_arrays(arrays)
    assert meta["schema"] == "model-v1"
    np.testing.assert_array_equal(again.transform(X), pca.transform(X))
    samples = again.sample(4000, random_state=1)
    codes = again.transform(samples)
    np.testing.assert_allclose(codes.var(0), pca.explained_variance_, rtol=0.08)
    np.testing.assert_array_equal(again.sample(3, random_state=5), again.sample(3, random_state=5))


def test_too_few_samples_and_wrong_shapes_are_refused(mask):
    with pytest.raises(ConfigError, match="cannot give 10 components"):
        TexturePCA(10, mask).fit(low_rank(n=5))
    pca = TexturePCA(2, mask).fit(low_rank(n=20))
    with pytest.raises(ConfigError, match="mask"):
        pca.transform(np.zeros((1, 3, 8, 8), np.float32))
    with pytest.raises(ConfigError, match="channels"):
        pca.transform(np.zeros((1, 4, 16, 16), np.float32))


def test_codes_from_a_partly_observed_texture(mask):
    X = low_rank(n=120)
    pca = TexturePCA(3, mask).fit(X)
    truth = pca.transform(X[:1])[0]
    seen = np.zeros_like(mask)
    seen[:, :9] = True  # the left part of the face only
    codes = pca.transform_observed(X[0], seen, ridge=1e-9)
    np.testing.assert_allclose(codes, truth, rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(
        pca.inverse_transform(codes[None])[0][:, mask], X[0][:, mask], atol=1e-3
    )
