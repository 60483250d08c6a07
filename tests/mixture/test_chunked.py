"""Out-of-core fit: chunks give the same EM iterations as the in-memory fit; bad sources are named."""

import numpy as np
import pytest

from torchcgmm import CurvedGaussianMixture, GaussianMixture
from torchcgmm.datasets import chunks


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    return np.concatenate([c + rng.standard_normal((1500, 4)) for c in rng.normal(scale=4, size=(4, 4))])


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("options", [{}, {"init_params": "k-means++"}, {"covariance_type": "diag"}, {"n_init": 2},
                                     {"tol": 0.0, "max_iter": 6}])
def test_chunked_fit_equals_the_in_memory_fit(data, options):
    options = {"random_state": 0, "max_iter": 30, **options}
    memory = GaussianMixture(4, **options).fit(data)
    chunked = GaussianMixture(4, **options).fit(chunks(data, 700))
    assert chunked.n_iter_ == memory.n_iter_
    # The first bound of a k-means++ start is ~ -4e6 (one point per component): relative rounding.
    np.testing.assert_allclose(chunked.lower_bounds_, memory.lower_bounds_, rtol=1e-9, atol=1e-10)
    for name in ("weights_", "means_", "covariances_", "precisions_cholesky_", "posterior_sums_"):
        np.testing.assert_allclose(getattr(chunked, name).numpy(), getattr(memory, name).numpy(), rtol=0, atol=1e-9,
                                   err_msg=name)
    assert chunked.n_samples_seen_ == len(data)


def test_npy_file_by_memory_map_and_a_list_of_chunks(tmp_path, data):
    np.save(tmp_path / "points.npy", data)
    from_file = GaussianMixture(4, random_state=0).fit(chunks(tmp_path / "points.npy", 999))
    from_list = GaussianMixture(4, random_state=0).fit([data[:2000], data[2000:]])
    memory = GaussianMixture(4, random_state=0).fit(data)
    np.testing.assert_allclose(from_file.means_.numpy(), memory.means_.numpy(), atol=1e-9)
    np.testing.assert_allclose(from_list.means_.numpy(), memory.means_.numpy(), atol=1e-9)
    assert len(chunks(tmp_path / "points.npy", 999)) == 7


def test_bad_chunk_sources(tmp_path, data):
    with pytest.raises(TypeError, match="re-iterable"):
        GaussianMixture(2).fit(chunk for chunk in [data[:100], data[100:]])
    with pytest.raises(ValueError, match="chunk 1"):
        GaussianMixture(2).fit([data[:100], data[100:200, :3]])
    bad = data[100:200].copy()
    bad[5, 2] = np.nan
    with pytest.raises(ValueError, match=r"chunk 1 contains NaN"):
        GaussianMixture(2).fit([data[:100], bad])
    with pytest.raises(ValueError, match="does not take sample_weight"):
        GaussianMixture(2).fit([data[:100], data[100:]], sample_weight=np.ones(200))
    with pytest.raises(ValueError, match="not available out of core"):
        GaussianMixture(2, init_params="random").fit([data[:100], data[100:]])
    with pytest.raises(NotImplementedError, match="CurvedGaussianMixture cannot fit from chunks"):
        CurvedGaussianMixture(2).fit(chunks(data, 100))
    with pytest.raises(ValueError, match="not a .npy file"):
        chunks(tmp_path / "missing.npy")
    with pytest.raises(ValueError, match="chunk_size must be a positive int"):
        chunks(data, 0)
    with pytest.raises(ValueError, match="yielded no chunks"):
        GaussianMixture(2).fit(chunks(data[:0], 10))
