"""torchcgmm.GaussianMixture against scikit-learn (the oracle) and its own contract."""

import warnings

import numpy as np
import pytest
import torch
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture as SklearnGaussianMixture

from torchcgmm import GaussianMixture


def _inits(X, K, covariance_type, seed=0):
    reference = SklearnGaussianMixture(K, covariance_type=covariance_type, max_iter=2, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        reference.fit(X)
    return dict(weights_init=reference.weights_, means_init=reference.means_ + 0.3,
                precisions_init=reference.precisions_)


@pytest.mark.parametrize("covariance_type", ["full", "tied", "diag", "spherical"])
def test_per_iteration_log_likelihood_matches_scikit_learn(blobs, covariance_type):
    inits = _inits(blobs, 3, covariance_type)
    kwargs = dict(covariance_type=covariance_type, max_iter=25, tol=0.0, **inits)
    ours = GaussianMixture(3, **kwargs)
    theirs = SklearnGaussianMixture(3, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        ours.fit(blobs)
        theirs.fit(blobs)
    np.testing.assert_allclose(ours.lower_bounds_, theirs.lower_bounds_, rtol=1e-8)
    # The parameters after 5 iterations, while the log-likelihood still rises: later, where it is flat
    # to 1e-15 but the parameters still creep ("tied": 1e-7 per iteration), ours are the best
    # iterate's and scikit-learn's the last one's.
    kwargs["max_iter"] = 5
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        ours = GaussianMixture(3, **kwargs).fit(blobs)
        theirs = SklearnGaussianMixture(3, **kwargs).fit(blobs)
    np.testing.assert_allclose(np.asarray(ours.means_), theirs.means_, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(ours.covariances_), theirs.covariances_, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(ours.score_samples(blobs), theirs.score_samples(blobs), rtol=1e-9)
    np.testing.assert_allclose(ours.predict_proba(blobs), theirs.predict_proba(blobs), atol=1e-8)
    assert ours.bic(blobs) == pytest.approx(theirs.bic(blobs), rel=1e-9)
    assert ours.aic(blobs) == pytest.approx(theirs.aic(blobs), rel=1e-9)


def test_log_likelihood_never_decreases(bent):
    X, _ = bent
    gmm = GaussianMixture(4, random_state=0, tol=0.0, max_iter=60)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gmm.fit(X)
    assert bool(np.all(np.diff(gmm.lower_bounds_) >= -1e-12))
    assert gmm.lower_bound_ == pytest.approx(gmm.score(X), rel=1e-12)


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
def test_same_seed_gives_an_identical_fit(blobs):
    a = GaussianMixture(3, random_state=5, n_init=2).fit(blobs)
    b = GaussianMixture(3, random_state=5, n_init=2).fit(blobs)
    assert torch.equal(a.means_, b.means_) and torch.equal(a.covariances_, b.covariances_)


@pytest.mark.parametrize("init_params", ["kmeans", "k-means++", "random", "random_from_data"])
def test_every_initialisation_fits(blobs, init_params):
    gmm = GaussianMixture(3, init_params=init_params, random_state=0, max_iter=300).fit(blobs)
    assert gmm.converged_ and gmm.score(blobs) > -5.0


def test_integer_sample_weights_equal_repeated_samples(blobs):
    weights = np.random.default_rng(0).integers(0, 4, size=len(blobs))
    inits = _inits(blobs, 3, "full")
    weighted = GaussianMixture(3, max_iter=20, tol=0, **inits)
    repeated = GaussianMixture(3, max_iter=20, tol=0, **inits)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        weighted.fit(blobs, sample_weight=weights)
        repeated.fit(np.repeat(blobs, weights, axis=0))
    np.testing.assert_allclose(np.asarray(weighted.means_), np.asarray(repeated.means_), rtol=1e-9)
    np.testing.assert_allclose(weighted.lower_bounds_, repeated.lower_bounds_, rtol=1e-10)


def test_warm_start_continues_from_the_previous_fit(blobs):
    gmm = GaussianMixture(3, random_state=0, max_iter=3, tol=0, warm_start=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gmm.fit(blobs)
        first = gmm.lower_bound_
        gmm.fit(blobs)
    assert gmm.lower_bounds_[0] == pytest.approx(first, rel=1e-12)


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
def test_sampling_reproduces_the_mixture(blobs):
    gmm = GaussianMixture(3, random_state=0).fit(blobs)
    X, labels = gmm.sample(30000)
    assert X.shape == (30000, 3) and labels.shape == (30000,)
    assert bool(np.all(np.diff(labels) >= 0))
    for k in range(3):
        np.testing.assert_allclose(X[labels == k].mean(0), gmm.means_[k].numpy(), atol=0.05)
        np.testing.assert_allclose(np.cov(X[labels == k].T), gmm.covariances_[k].numpy(), atol=0.06)


def test_outputs_follow_the_input_type(blobs):
    gmm = GaussianMixture(3, random_state=0).fit(blobs)
    assert isinstance(gmm.predict(blobs), np.ndarray)
    as_tensor = torch.tensor(blobs, dtype=torch.float32)
    out = gmm.score_samples(as_tensor)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32
    assert gmm.predict(as_tensor).dtype == torch.int64


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
def test_float32_agrees_with_float64(blobs):
    double = GaussianMixture(3, random_state=0).fit(blobs)
    single = GaussianMixture(3, random_state=0, dtype="float32").fit(blobs)
    assert single.means_.dtype == torch.float32
    # Same seed, same path; float32 round-off only (tolerance 1e-4 on the mean log-likelihood).
    assert single.score(blobs) == pytest.approx(double.score(blobs), rel=1e-4)


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
def test_to_moves_the_fitted_tensors(blobs):
    gmm = GaussianMixture(3, random_state=0).fit(blobs).to(dtype=torch.float32)
    assert all(getattr(gmm, name).dtype == torch.float32 for name in gmm._parameter_names)
    assert np.isfinite(gmm.score(blobs))


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_fit_matches_cpu(blobs):
    cpu = GaussianMixture(3, random_state=0).fit(blobs)
    gpu = GaussianMixture(3, random_state=0, device="cuda", dtype="float64").fit(blobs)
    assert gpu.means_.device.type == "cuda"
    assert gpu.score(blobs) == pytest.approx(cpu.score(blobs), rel=1e-8)


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
@pytest.mark.parametrize("covariance_type", ["full", "tied", "diag", "spherical"])
def test_precisions_and_their_upper_factor_follow_scikit_learn(blobs, covariance_type):
    inits = _inits(blobs, 3, covariance_type)
    kwargs = dict(covariance_type=covariance_type, max_iter=1, **inits)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        ours, theirs = GaussianMixture(3, **kwargs), SklearnGaussianMixture(3, **kwargs)
        ours.fit(blobs)
        theirs.fit(blobs)
    np.testing.assert_allclose(np.asarray(ours.precisions_), theirs.precisions_, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(np.asarray(ours.precisions_cholesky_), theirs.precisions_cholesky_, rtol=1e-7, atol=1e-9)
    assert ours.covariances_.shape == theirs.covariances_.shape == ours.precisions_.shape
    if covariance_type == "full":
        factor = ours.precisions_cholesky_
        assert torch.equal(factor, torch.triu(factor))  # upper, as the M-step's
        np.testing.assert_allclose((ours.precisions_ @ ours.covariances_).numpy(), np.broadcast_to(np.eye(blobs.shape[1]), ours.covariances_.shape),
                                   atol=1e-8)


def test_the_upper_factor_of_precisions_init(blobs):
    from torchcgmm.kernels.gaussian import precisions_cholesky_from_precisions

    precisions = torch.as_tensor(_inits(blobs, 3, "full")["precisions_init"])
    factor = precisions_cholesky_from_precisions(precisions)
    assert torch.equal(factor, torch.triu(factor))
    torch.testing.assert_close(factor @ factor.mT, precisions)



def test_verbose_reports_progress_through_logging(blobs, caplog):
    import logging

    with caplog.at_level(logging.INFO, logger="torchcgmm.mixture"), warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        GaussianMixture(2, verbose=2, verbose_interval=1, max_iter=3, tol=0.0, random_state=0).fit(blobs)
    messages = [record.getMessage() for record in caplog.records]
    assert messages[0].startswith("GaussianMixture: initialisation done")
    assert sum("Iteration" in m for m in messages) == 3
    assert messages[-1].startswith("GaussianMixture: initialisation did not converge after 3 iterations")
    with pytest.raises(ValueError, match="The 'verbose_interval' parameter of GaussianMixture must be an int"):
        GaussianMixture(verbose_interval=0).fit(blobs)


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
@pytest.mark.parametrize("covariance_type", ["tied", "spherical"])
def test_shared_and_isotropic_covariances_keep_their_shape_everywhere(blobs, tmp_path, covariance_type):
    from torchcgmm import GMR, load, save

    K, d = 3, blobs.shape[1]
    shape = (d, d) if covariance_type == "tied" else (K,)
    model = GaussianMixture(K, covariance_type=covariance_type, random_state=0).fit(blobs)
    assert tuple(model.covariances_.shape) == tuple(model.precisions_cholesky_.shape) == shape
    assert model._n_parameters() == SklearnGaussianMixture(K, covariance_type=covariance_type).fit(blobs)._n_parameters()
    # Sampling draws from the fitted mixture: the samples' log-likelihood is the model's own.
    samples, _ = model.sample(20000)
    assert model.score(samples) == pytest.approx(model.score(blobs), abs=0.05)
    # partial_fit on the training data again is (nearly) a fixed point and keeps the shapes.
    before = model.score(blobs)
    model.partial_fit(blobs)
    assert tuple(model.covariances_.shape) == shape and model.score(blobs) == pytest.approx(before, abs=1e-3)
    path = save(model, tmp_path / "model.pt")
    np.testing.assert_allclose(load(path).score_samples(blobs), model.score_samples(blobs), rtol=1e-12)
    # The out-of-core fit computes the same iterations.
    chunked = GaussianMixture(K, covariance_type=covariance_type, random_state=0).fit([blobs[:100], blobs[100:]])
    np.testing.assert_allclose(np.asarray(chunked.covariances_), GaussianMixture(
        K, covariance_type=covariance_type, random_state=0).fit(blobs).covariances_.numpy(), rtol=1e-9, atol=1e-12)
    # GMR conditions every component on its (shared or isotropic) covariance.
    t = blobs[:5, :1]
    regression = GMR(GaussianMixture(K, covariance_type=covariance_type, random_state=0), standardize=False).fit(blobs)
    full = GaussianMixture(K, covariance_type="full", random_state=0).fit(blobs)
    full.covariances_ = regression.mixture_._full_covariances().clone()
    full.means_, full.weights_ = regression.mixture_.means_, regression.mixture_.weights_
    np.testing.assert_allclose(regression.predict(t), GMR(full, prefit=True).fit(None).predict(t), rtol=1e-12)


def test_precisions_init_of_the_wrong_shape_names_the_shape(blobs):
    with pytest.raises(ValueError, match=r"'tied precision' should have the shape of \(3, 3\), but got \(3, 2\): pass precisions_init"):
        GaussianMixture(3, covariance_type="tied", precisions_init=np.ones((3, 2))).fit(blobs)
    with pytest.raises(ValueError, match="'spherical precision' should be positive: every entry of precisions_init"):
        GaussianMixture(3, covariance_type="spherical", precisions_init=np.array([1.0, -1.0, 1.0])).fit(blobs)
