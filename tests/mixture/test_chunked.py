"""Out-of-core fit: chunks give the same EM iterations as the in-memory fit; bad sources are named."""

import numpy as np
import pytest

from torchcgmm import CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture
from torchcgmm.datasets import chunks

# These tests compare fitted attributes with torch: they read them as tensors (tests/mixture/test_namespace.py
# checks the NumPy view of a NumPy fit).
pytestmark = pytest.mark.usefixtures("tensor_view")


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
    np.testing.assert_allclose(np.asarray(from_file.means_), np.asarray(memory.means_), atol=1e-9)
    np.testing.assert_allclose(np.asarray(from_list.means_), np.asarray(memory.means_), atol=1e-9)
    assert len(chunks(tmp_path / "points.npy", 999)) == 7


def test_a_chunked_refit_drops_the_column_names_of_an_earlier_dataframe_fit(data):
    import pandas as pd

    model = GaussianMixture(4, random_state=0).fit(pd.DataFrame(data, columns=list("abcd")))
    assert list(model.feature_names_in_) == list("abcd")
    model.fit(chunks(data, 700))
    assert not hasattr(model, "feature_names_in_")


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
    with pytest.raises(NotImplementedError, match="supports algorithm='full_em'"):
        CurvedGaussianMixture(2, algorithm="em_opt").fit(chunks(data, 100))
    with pytest.raises(NotImplementedError, match="does not make split_merge moves .* set split_merge=0 or 'auto' "
                                                  r"\(no moves out of core\) or fit in memory"):
        CurvedGaussianMixture(2, split_merge=1).fit(chunks(data, 100))
    assert CurvedGaussianMixture(2, random_state=0).fit(chunks(data, 100)).n_iter_ > 0  # "auto": no moves here
    from torchcgmm import FuzzyGaussianMixture

    with pytest.raises(NotImplementedError, match="FuzzyGaussianMixture cannot fit from chunks"):
        FuzzyGaussianMixture(2).fit(chunks(data, 100))
    with pytest.raises(ValueError, match="not a .npy file"):
        chunks(tmp_path / "missing.npy")
    with pytest.raises(ValueError, match="chunk_size must be a positive int"):
        chunks(data, 0)
    with pytest.raises(ValueError, match="yielded no chunks"):
        GaussianMixture(2).fit(chunks(data[:0], 10))


CURVED_CASES = {
    "profile": {},
    "thesis": {"frame_update": "thesis"},
    "thesis-global-monotone": {"frame_update": "thesis", "init_covariance": "global", "monotone": True},
    "fuzzy": {"fuzziness": 1.2},
    "k-means++": {"init_params": "k-means++"},
}


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("name", list(CURVED_CASES))
def test_chunked_cgmm_equals_the_in_memory_fit(bent, name):
    X, _ = bent
    memory = CurvedGaussianMixture(3, random_state=0, max_iter=25, **CURVED_CASES[name]).fit(X)
    chunked = CurvedGaussianMixture(3, random_state=0, max_iter=25, **CURVED_CASES[name]).fit(chunks(X, 250))
    assert chunked.n_iter_ == memory.n_iter_
    # The statistics agree to summation order (relative 1e-12); the frame search's choice among its
    # candidates can amplify that to ~1e-8 relative on the bounds (measured 3e-9), never more.
    np.testing.assert_allclose(chunked.lower_bounds_, memory.lower_bounds_, rtol=1e-7, atol=1e-9)
    # The statistics of one pass agree to summation order (relative 1e-16), and 25 EM iterations
    # amplify that (measured: 1e-10 after the first M-step, up to 7e-8 on the parameters and 2e-7
    # relative on the kept moment sums after 25, before and after the Newton frame search): the
    # bound is 10x the measured amplification, far below any statistical difference.
    for attribute in memory._parameter_names:
        np.testing.assert_allclose(getattr(chunked, attribute).numpy(), getattr(memory, attribute).numpy(), rtol=0,
                                   atol=1e-6, err_msg=attribute)
    for attribute in memory._statistic_names:
        np.testing.assert_allclose(getattr(chunked, attribute).numpy(), getattr(memory, attribute).numpy(), rtol=2e-6,
                                   atol=1e-6, err_msg=attribute)
    # It continues incrementally like the in-memory model.
    chunked.partial_fit(X[:50])
    memory.partial_fit(X[:50])
    np.testing.assert_allclose(np.asarray(chunked.centers_), np.asarray(memory.centers_), atol=1e-6)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_chunked_cgmm_one_chunk_is_the_in_memory_fit(bent):
    # One chunk is the in-memory case, through the same code; only the monomial features differ in
    # layout (kept between iterations in memory, built block by block from chunks), so the GEMMs
    # may sum in another order: bit-equal on one machine, 1e-16 relative apart on another, which
    # the frame search's finite differences amplify (measured ≤ 1e-8 on the parameters after three
    # iterations, at one chunk and at several).
    X, _ = bent
    rng = np.random.default_rng(0)
    big = np.concatenate([X + rng.normal(scale=0.05, size=X.shape) for _ in range(10)])
    memory = CurvedGaussianMixture(3, random_state=0, max_iter=3).fit(big)
    one_chunk = CurvedGaussianMixture(3, random_state=0, max_iter=3).fit(chunks(big, len(big)))
    several = CurvedGaussianMixture(3, random_state=0, max_iter=3).fit(chunks(big, 2000))
    for attribute in memory._parameter_names:
        for fitted in (one_chunk, several):
            np.testing.assert_allclose(getattr(fitted, attribute).numpy(), getattr(memory, attribute).numpy(),
                                       rtol=1e-6, atol=1e-6, err_msg=attribute)


@pytest.mark.parametrize("Estimator", [GaussianMixture, CurvedGaussianMixture, FuzzyGaussianMixture])
def test_partial_fit_streams_chunks_as_one_call_each(bent, Estimator):
    # partial_fit(chunks) raised a TypeError on the object array of chunks before.
    X = bent[0]
    streamed = Estimator(3, random_state=0).partial_fit(chunks(X[:300], 300)).partial_fit(chunks(X[300:], 200))
    called = Estimator(3, random_state=0).partial_fit(X[:300])  # the first call fits (FGMM: no chunked fit)
    for start in range(300, len(X), 200):
        called.partial_fit(X[start:start + 200])
    for name in called._parameter_names:
        np.testing.assert_array_equal(getattr(streamed, name).numpy(), getattr(called, name).numpy(), err_msg=name)
    assert streamed.n_samples_seen_ == called.n_samples_seen_ == len(X)
    with pytest.raises(ValueError, match=rf"{Estimator.__name__}.partial_fit on chunks does not take sample_weight; "
                                         "call partial_fit on each chunk with its own weights"):
        streamed.partial_fit([X[:10], X[10:20]], sample_weight=np.ones(20))
