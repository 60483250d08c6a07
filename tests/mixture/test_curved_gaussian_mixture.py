"""torchcgmm.CurvedGaussianMixture: reductions, guarantees and behaviour on curved data."""

import math
import warnings

import numpy as np
import pytest
import torch
from scipy.stats import kstest
from sklearn.exceptions import ConvergenceWarning

from tests.conftest import TRUE_BENT
from torchcgmm import CurvedGaussianMixture, GaussianMixture
from torchcgmm.kernels import curved_map
from torchcgmm.mixture import MixedScaleWarning

# These tests compare fitted attributes with torch: they read them as tensors (tests/mixture/test_namespace.py
# checks the NumPy view of a NumPy fit).
pytestmark = pytest.mark.usefixtures("tensor_view")


def _fit(X, **kwargs):
    kwargs.setdefault("random_state", 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return CurvedGaussianMixture(**kwargs).fit(X)


def _set_truth(model):
    for name in ("weights", "centers", "rotations", "variances", "curvatures"):
        setattr(model, name + "_", torch.tensor(TRUE_BENT[name], dtype=torch.float64))
    return model


def test_zero_curvature_scores_exactly_like_the_flat_mixture(blobs):
    cgmm = _fit(blobs, n_components=3)
    cgmm.curvatures_ = torch.zeros_like(cgmm.curvatures_)
    gmm = GaussianMixture(3).fit(blobs)  # only for a fitted object to overwrite
    gmm.weights_ = cgmm.weights_
    gmm.means_ = cgmm.centers_
    gmm.covariances_ = cgmm.rotations_.mT @ torch.diag_embed(cgmm.variances_) @ cgmm.rotations_
    gmm.precisions_cholesky_ = torch.linalg.inv(torch.linalg.cholesky(gmm.covariances_)).mT
    np.testing.assert_allclose(cgmm.score_samples(blobs), gmm.score_samples(blobs), rtol=1e-10)


@pytest.mark.parametrize("algorithm", ["full_em", "em_opt"])
@pytest.mark.parametrize("frame_update", ["profile", "thesis"])
def test_returns_its_best_iterate(bent, algorithm, frame_update):
    X, _ = bent
    cgmm = _fit(X, n_components=3, algorithm=algorithm, frame_update=frame_update, max_iter=60)
    assert cgmm.lower_bound_ == pytest.approx(cgmm.score(X), rel=1e-10)
    assert cgmm.lower_bound_ >= max(cgmm.lower_bounds_) - 1e-12
    for name in cgmm._parameter_names:
        assert bool(torch.isfinite(getattr(cgmm, name)).all()), name


def test_beats_the_flat_mixture_in_bic_on_bent_clusters(bent):
    X, _ = bent
    gmm_bic = GaussianMixture(3, random_state=0, n_init=3).fit(X).bic(X)
    cgmm = _fit(X, n_components=3)
    # Generating parameters: BIC 3659; a GMM: ≈ 6730. Require a gain of > 2 nats per sample.
    assert gmm_bic - cgmm.bic(X) > 2.0 * len(X)
    np.testing.assert_allclose(np.sort(np.abs(cgmm.curvatures_[:, 1].numpy())), [0.6, 0.6, 0.6], atol=0.1)


def test_profile_update_never_lowers_the_likelihood(bent):
    X, _ = bent
    cgmm = _fit(X, n_components=3, tol=0.0, max_iter=40, n_iter_no_change=None)
    assert bool(np.all(np.diff(cgmm.lower_bounds_) >= -1e-9))


def test_monotone_thesis_update_never_lowers_the_likelihood(bent):
    X, _ = bent
    cgmm = _fit(X, n_components=3, frame_update="thesis", monotone=True, tol=0.0, max_iter=40,
                n_iter_no_change=None)
    assert bool(np.all(np.diff(cgmm.lower_bounds_) >= -1e-6))


def test_generating_parameters_are_a_fixed_point_of_the_profile_update(bent):
    X, _ = bent
    model = _set_truth(_fit(X, n_components=3, max_iter=0))
    start = model.score(X)
    model.set_params(warm_start=True, max_iter=20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(X)
    assert model.score(X) >= start
    np.testing.assert_allclose(np.asarray(model.curvatures_), TRUE_BENT["curvatures"], atol=0.05)


def test_same_seed_gives_an_identical_fit(bent):
    X, _ = bent
    a, b = _fit(X, n_components=3, random_state=4), _fit(X, n_components=3, random_state=4)
    for name in a._parameter_names:
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_fuzziness_two_equals_the_posterior(bent):
    X, _ = bent
    posterior = _fit(X, n_components=3, max_iter=30)
    fuzzy = _fit(X, n_components=3, max_iter=30, fuzziness=2.0)
    np.testing.assert_allclose(fuzzy.lower_bounds_, posterior.lower_bounds_, rtol=1e-9)


def test_fuzziness_close_to_one_stays_finite(bent):
    X, _ = bent
    cgmm = _fit(X, n_components=4, fuzziness=1.01, max_iter=50)
    assert np.isfinite(cgmm.lower_bound_)
    for name in cgmm._parameter_names:
        assert bool(torch.isfinite(getattr(cgmm, name)).all()), name


def test_em_opt_first_half_is_flat(bent):
    X, _ = bent

    class Recording(CurvedGaussianMixture):
        def _m_step(self, data, resp, state):
            super()._m_step(data, resp, state)
            self.trace.append(self.curvatures_.abs().max().item())

    cgmm = Recording(3, algorithm="em_opt", max_iter=10, tol=0.0, n_iter_no_change=None, random_state=0)
    cgmm.trace = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        cgmm.fit(X)
    assert cgmm.trace[:5] == [0.0] * 5
    assert min(cgmm.trace[5:]) > 0.0


def test_float32_agrees_with_float64(bent):
    X, _ = bent
    double = _fit(X, n_components=3)
    single = _fit(X, n_components=3, dtype="float32")
    assert single.centers_.dtype == torch.float32
    # Same seed; float32 round-off in the frame optimisation. Tolerance: 1% of the mean LL.
    assert single.score(X) == pytest.approx(double.score(X), rel=1e-2)


def test_samples_are_exact_through_the_inverse_map(bent):
    X, _ = bent
    model = _set_truth(_fit(X, n_components=3, max_iter=0))
    samples, labels = model.sample(20000)
    for k in range(3):
        z = curved_map(torch.tensor(samples[labels == k]), model.centers_[k:k + 1], model.rotations_[k:k + 1],
                       model.curvatures_[k:k + 1])[:, 0]
        standardized = z / model.variances_[k].sqrt()
        for j in range(2):
            assert kstest(standardized[:, j].numpy(), "norm").pvalue > 1e-3


def test_bic_and_aic_use_the_documented_parameter_counts(bent):
    X, _ = bent
    cgmm = _fit(X, n_components=3, max_iter=5)
    K, d = 3, 2
    n_free = (K - 1) + K * d + K * d * (d + 1) // 2 + K * (d - 1)
    assert cgmm.bic(X) == pytest.approx(-2 * cgmm.score(X) * len(X) + n_free * np.log(len(X)))
    assert cgmm.aic(X) == pytest.approx(-2 * cgmm.score(X) * len(X) + 2 * n_free)


def test_tensor_input_gives_tensor_output(bent, device):
    X = torch.tensor(bent[0], device=device)
    cgmm = _fit(X, n_components=3, max_iter=10)
    assert cgmm.centers_.device.type == device.type
    labels = cgmm.predict(X)
    assert isinstance(labels, torch.Tensor) and labels.device.type == device.type
    samples, _ = cgmm.sample(5)
    assert isinstance(samples, torch.Tensor)


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_float32_fit_matches_cpu(bent):
    X, _ = bent
    cpu = _fit(X, n_components=3)
    gpu = _fit(X, n_components=3, device="cuda", dtype="float32")
    assert gpu.centers_.device.type == "cuda"
    assert gpu.score(X) == pytest.approx(cpu.score(X), rel=1e-2)


def test_initial_covariances_global_or_per_cluster(bent):
    X, _ = bent
    thesis = _fit(X, n_components=3, init_covariance="global", max_iter=0)
    assert bool((thesis.rotations_ == thesis.rotations_[0]).all())
    torch.testing.assert_close(thesis.weights_, torch.full((3,), 1 / 3, dtype=torch.float64))
    cluster = _fit(X, n_components=3, max_iter=0)
    assert not bool((cluster.rotations_ == cluster.rotations_[0]).all())
    # Per-cluster starting Gaussians score the data better than copies of the global one.
    assert cluster.score(X) > thesis.score(X)


@pytest.mark.parametrize("seed", range(4))
def test_the_frame_search_on_moments_and_on_samples_reach_the_same_optimum(bent, seed):
    # The Newton search on moments (the default within its budget), on samples, and the previous
    # L-BFGS search on a subsample, on the bundled bent clusters: the same optimum from every seed
    # (BIC 3638; a GMM: ≈ 6730).
    X, _ = bent
    moments = _fit(X, n_components=3, random_state=seed, frame_statistics="moments")
    samples = _fit(X, n_components=3, random_state=seed, frame_statistics="samples")
    subsample = _fit(X, n_components=3, random_state=seed, frame_statistics="subsample")
    assert max(moments.bic(X), samples.bic(X), subsample.bic(X)) < 3700
    assert moments.score(X) == pytest.approx(samples.score(X), abs=2e-3)
    assert moments.score(X) == pytest.approx(subsample.score(X), abs=2e-3)


def test_columns_of_different_spread_get_a_warning_naming_the_fix(bent):
    # A curved Gaussian is not invariant to scaling one column: x 5 on column 0 already costs the
    # bent clusters most of what the CGMM gains over a GMM (docs/design_measurements.md).
    X, _ = bent
    for factor, ratio in ((5.0, "4.35"), (1e6, "8.69e\\+05")):
        with pytest.warns(MixedScaleWarning, match=rf"differ in spread by a factor of {ratio}.*Set standardize=True"):
            _fit(X * np.array([factor, 1.0]), n_components=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        _fit(X, n_components=3)  # spreads 1.2x apart
        _fit(X * np.array([1e6, 1.0]), n_components=3, standardize=True)


def _standard_units(X):
    """The weighted mean and spread that ``standardize=True`` computes (unit weights)."""
    X = torch.as_tensor(X)
    mean = X.sum(dim=0) / X.shape[0]
    return mean, ((X - mean).square().sum(dim=0) / X.shape[0]).sqrt()


@pytest.mark.parametrize("factor", [1.0, 100.0, 1e6])
def test_standardize_fits_the_standardised_data_and_reports_densities_of_the_data(bent, factor):
    X, _ = bent
    X = X * np.array([factor, 1.0])
    model = _fit(X, n_components=3, standardize=True)
    mean, scale = _standard_units(X)
    Z = ((torch.as_tensor(X) - mean) / scale).numpy()
    inner = _fit(Z, n_components=3)
    jacobian = -float(scale.log().sum())
    torch.testing.assert_close(model.feature_mean_, mean, rtol=1e-12, atol=0.0)
    torch.testing.assert_close(model.feature_scale_, scale, rtol=1e-12, atol=0.0)
    for name in model._parameter_names:  # the same EM on the same standardised data
        torch.testing.assert_close(getattr(model, name), getattr(inner, name), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(model.score_samples(X), inner.score_samples(Z) + jacobian, rtol=1e-10)
    assert model.lower_bound_ == pytest.approx(inner.lower_bound_ + jacobian, rel=1e-10)
    assert model.lower_bound_ == pytest.approx(model.score(X), rel=1e-9)
    np.testing.assert_allclose(model.predict_proba(X), inner.predict_proba(Z), atol=1e-10)
    assert model.bic(X) == pytest.approx(inner.bic(Z) - 2.0 * len(X) * jacobian, rel=1e-10)
    samples, labels = model.sample(500)
    inner_samples, inner_labels = inner.sample(500)
    np.testing.assert_array_equal(labels, inner_labels)
    torch.testing.assert_close(torch.as_tensor(samples), torch.as_tensor(inner_samples) * scale + mean, rtol=1e-9,
                               atol=1e-9 * factor)


def test_standardize_makes_the_fit_independent_of_each_column_s_units(bent):
    # Without it, column 0 x 100 leaves the CGMM at a flat GMM's level; with it, 1.7 nats per sample above
    # (measured here: standardised - flat = 1.73, standardised - plain = 1.95).
    X, _ = bent
    scaled = X * np.array([100.0, 1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MixedScaleWarning)
        plain = _fit(scaled, n_components=3).score(scaled)
    standardised = _fit(scaled, n_components=3, standardize=True).score(scaled)
    reference = _fit(X, n_components=3, standardize=True).score(X) - math.log(100.0)
    flat = GaussianMixture(3, random_state=0).fit(scaled).score(scaled)
    # The two inputs standardise to data that differ in their last bits, which the frame search may
    # amplify (as between chunked and in-memory fits): rel=1e-7, the chunked CGMM tests' bound.
    assert standardised == pytest.approx(reference, rel=1e-7)
    assert standardised > flat + 1.0 and standardised > plain + 1.0


def test_standardize_out_of_core_and_partial_fit_use_the_units_of_fit(bent):
    from torchcgmm.datasets import chunks

    X, _ = bent
    X = X * np.array([100.0, 1.0])
    memory = _fit(X, n_components=3, standardize=True)
    chunked = _fit(chunks(X, 250), n_components=3, standardize=True)
    torch.testing.assert_close(chunked.feature_scale_, memory.feature_scale_, rtol=1e-12, atol=0.0)
    assert chunked.score(X) == pytest.approx(memory.score(X), rel=1e-7)  # as tests/mixture/test_chunked.py
    # partial_fit standardises the new data with fit's units, which stay fixed.
    mean, scale = _standard_units(X[:600])
    online = _fit(X[:600], n_components=3, standardize=True)
    inner = _fit(((torch.as_tensor(X[:600]) - mean) / scale).numpy(), n_components=3)
    online.partial_fit(X[600:])
    inner.partial_fit(((torch.as_tensor(X[600:]) - mean) / scale).numpy())
    torch.testing.assert_close(online.feature_scale_, scale, rtol=1e-12, atol=0.0)
    for name in online._parameter_names:
        torch.testing.assert_close(getattr(online, name), getattr(inner, name), rtol=1e-8, atol=1e-10)
    # warm_start continues in the first fit's units.
    warm = _fit(X[:600], n_components=3, standardize=True, warm_start=True, max_iter=5)
    first = warm.feature_scale_.clone()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        warm.fit(X)
    torch.testing.assert_close(warm.feature_scale_, first, rtol=0.0, atol=0.0)


def test_without_standardize_the_units_are_the_identity_and_change_nothing(bent):
    X, _ = bent
    model = _fit(X, n_components=3)
    assert bool((model.feature_mean_ == 0).all()) and bool((model.feature_scale_ == 1).all())
    assert model._log_jacobian() == 0.0


@pytest.mark.parametrize("source", ["memory", "chunks"])
@pytest.mark.parametrize("frame_statistics", ["moments", "samples"])
@pytest.mark.parametrize("scale", [1e-100, 1e150])
def test_the_fit_does_not_depend_on_the_data_s_units(bent, source, frame_statistics, scale):
    # A change of units is exact for a curved Gaussian. Data × 1e150 used to put u_1⁴ at 1e600 in
    # the E-step and the sample-based M-step (the fit stayed flat: 1.9 nats per sample lower).
    from torchcgmm.datasets import chunks

    X, _ = bent
    reference = _fit(X, n_components=3, random_state=0, frame_statistics=frame_statistics)
    scaled = X * scale
    model = CurvedGaussianMixture(3, random_state=0, frame_statistics=frame_statistics, reg_covar=1e-6 * scale ** 2)
    model.fit(scaled if source == "memory" else chunks(scaled, 250))
    # Summation in other units: rounding only (measured 1e-12), amplified by the EM iterations.
    assert model.score(scaled) + 2 * np.log(scale) == pytest.approx(reference.score(X), abs=1e-6)
    np.testing.assert_allclose(np.asarray(model.centers_) / scale, np.asarray(reference.centers_), atol=1e-6)
    np.testing.assert_allclose(np.asarray(model.curvatures_) * scale, np.asarray(reference.curvatures_), atol=1e-5)
    for name in model._parameter_names + model._statistic_names:
        assert bool(torch.isfinite(getattr(model, name)).all()), name


def test_a_reg_covar_that_dominates_the_data_s_variance_gets_a_warning_naming_the_fix(bent):
    from torchcgmm.datasets import chunks

    X, _ = bent
    message = (r"The data's variance \(8.78e-12 per feature, on average\) is less than 100 times reg_covar=1e-06, "
               r"which is added to every covariance: the regularisation dominates what CurvedGaussianMixture "
               r"learns\. Scale the data \(e\.g\. sklearn\.preprocessing\.StandardScaler\) or lower reg_covar\.")
    with pytest.warns(UserWarning, match=message):
        _fit(X * 1e-6, n_components=3, max_iter=2)
    with pytest.warns(UserWarning, match=message):
        _fit(chunks(X * 1e-6, 300), n_components=3, max_iter=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _fit(X * 1e-6, n_components=3, max_iter=2, reg_covar=1e-16)  # the fix: no warning


def _record_keywords(monkeypatch, module, name, **defaults):
    """The values of some keyword arguments (``name=default``) of every call of ``module.name``, in order
    (one value per call for one keyword, a tuple for several)."""
    calls, function = [], getattr(module, name)

    def recording(*args, **kwargs):
        values = tuple(kwargs.get(keyword, default) for keyword, default in defaults.items())
        calls.append(values[0] if len(values) == 1 else values)
        return function(*args, **kwargs)

    monkeypatch.setattr(module, name, recording)
    return calls


def _record_axis_screens(monkeypatch):
    """The ``screen_axes`` flag of every Newton frame search, in order."""
    import torchcgmm.kernels.curved_em as curved_em

    return _record_keywords(monkeypatch, curved_em, "search_frames", screen_axes=True)


@pytest.mark.parametrize("n_samples, expected", [
    (9000, [True, False, False, False, True, False, False, False, True]),  # screened on a subsample
    (3000, [True] * 9),                                                     # on all rows: every M-step
])
def test_the_axis_screen_runs_at_intervals_only_where_it_is_a_subsample(monkeypatch, n_samples, expected):
    from torchcgmm.kernels.frame_statistics import PROPOSAL_SAMPLES
    from torchcgmm.mixture._curved_gaussian_mixture import AXIS_SCREEN_INTERVAL

    assert AXIS_SCREEN_INTERVAL == 4 and PROPOSAL_SAMPLES == 8192
    X = np.random.default_rng(0).normal(size=(n_samples, 3)) * [1.5, 1.0, 0.8]
    flags = _record_axis_screens(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        # Every M-step searches (on this Gaussian data the frames settle, and the search would pause).
        CurvedGaussianMixture(2, frame_statistics="samples", frame_search_interval=1, max_iter=9, tol=0.0,
                              n_iter_no_change=None, random_state=0).fit(X)
    assert flags == expected


def test_a_fit_on_a_subsampled_screen_screens_the_axes_again_before_it_declares_convergence(monkeypatch):
    import torchcgmm.mixture._curved_gaussian_mixture as module

    X = np.random.default_rng(1).normal(size=(9000, 3)) * [1.5, 1.0, 0.8]
    monkeypatch.setattr(module, "AXIS_SCREEN_INTERVAL", 50)  # no scheduled screen after the first
    flags = _record_axis_screens(monkeypatch)
    model = CurvedGaussianMixture(2, frame_statistics="samples", frame_search_interval=1, tol=1e-3,
                                  random_state=0).fit(X)
    assert model.converged_
    assert flags[0] and len(flags) >= 3
    assert True in flags[-2:] and True in flags[1:]  # a screen in one of the last two M-steps


def _record_frame_searches(monkeypatch, frame_statistics="samples"):
    """The ``search`` flag of every M-step of the full EM on the samples (or the moments), in order."""
    import torchcgmm.mixture._curved_gaussian_mixture as module

    step = "full_em_m_step" if frame_statistics == "samples" else "moment_m_step"
    return _record_keywords(monkeypatch, module, step, search=True)


def _round_blobs(n=20_000, seed=0):
    rng = np.random.default_rng(seed)
    centers = 12.0 * np.eye(3)  # the columns spread alike
    return centers[rng.integers(0, 3, size=n)] + rng.normal(size=(n, 3))


@pytest.mark.parametrize("frame_statistics", ["samples", "moments"])
def test_settled_frames_are_searched_every_interval_and_curved_ones_in_every_m_step(monkeypatch, bent,
                                                                                     frame_statistics):
    assert CurvedGaussianMixture().frame_search_interval == 4
    flags = _record_frame_searches(monkeypatch, frame_statistics)
    lower_bounds = []

    class Log:
        def log_em_iteration(self, estimator, iteration, value):
            lower_bounds.append(value)

        def log_partial_fit(self, *args, **kwargs):
            pass

    options = dict(frame_statistics=frame_statistics, max_iter=10, tol=0.0, n_iter_no_change=None, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        CurvedGaussianMixture(3, logger=Log(), **options).fit(_round_blobs())
    # Round blobs: every step is within the frame's noise, so the search pauses for three M-steps.
    # On the moments it pauses below a tenth of the noise (MOMENT_SETTLED_SHARE): the first
    # searches' largest gain shares measured 0.29, 0.29, 2.2, then 0.040 (0.0 at the 8th M-step).
    if frame_statistics == "samples":
        assert flags == [True, False, False, False, True, False, False, False, True, False]
    else:
        assert flags == [True, True, True, True, False, False, False, True, False, False]
    # The M-steps that keep the principal axes never lower the log-likelihood (measured: the
    # smallest change -5e-15 per sample, the rounding of a mean of 2e4 terms of a few nats;
    # 1e-10 leaves 1e4).
    assert all(b >= a - 1e-10 for a, b in zip(lower_bounds, lower_bounds[1:])), np.diff(lower_bounds)
    flags.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        CurvedGaussianMixture(3, **options).fit(bent[0])
    assert flags[:6] == [True] * 6  # bent clusters: the steps are worth it, every M-step searches


@pytest.mark.parametrize("frame_statistics", ["samples", "moments"])
def test_a_fit_whose_search_paused_searches_again_before_it_declares_convergence(monkeypatch, frame_statistics):
    flags = _record_frame_searches(monkeypatch, frame_statistics)
    # No scheduled search after the first pause (on the moments, which pause below a tenth of the
    # noise, from the 5th M-step: a smaller tol lets the fit run that far).
    tol = 1e-3 if frame_statistics == "samples" else 1e-6
    model = CurvedGaussianMixture(3, frame_statistics=frame_statistics, frame_search_interval=50, tol=tol,
                                  random_state=0).fit(_round_blobs())
    assert model.converged_
    assert flags[0] and not all(flags) and True in flags[-2:]  # a search in one of the last two M-steps


def test_the_search_before_convergence_also_screens_the_axes(monkeypatch):
    # A change below tol after paused M-steps asks for one more search; that search screens the
    # axis proposals too, so one extra M-step answers both checks (before, a second M-step
    # screened them: 7 M-steps instead of 5 on the benchmark's blobs).
    import torchcgmm.mixture._curved_gaussian_mixture as module

    calls = _record_keywords(monkeypatch, module, "full_em_m_step", search=True, screen_axes=True)
    model = CurvedGaussianMixture(3, frame_statistics="samples", tol=1e-6, random_state=0).fit(_round_blobs())
    assert model.converged_
    assert calls == [(True, True), (False, False), (False, False), (True, True), (False, False)]


def _strongly_bent_cluster(seed=0, n_features=10, n_samples=3000):
    """One curved Gaussian bent along every thin axis as ``make_gaussian_data(curved=True)`` draws
    it (``|a_j|`` in [0.3, 0.8], ``σ_1`` = 2.25, thin spreads 0.4): ``‖a‖ σ_1`` near 3.7, so the
    chord holds a few percent of the bend's variance. Returns the samples and their true mean
    log-density."""
    from scipy.stats import special_ortho_group

    from torchcgmm.datasets import sample_curved_mixture
    from torchcgmm.kernels.curved import curved_log_prob

    rng = np.random.default_rng(seed)
    rotations = special_ortho_group.rvs(n_features, random_state=seed)[None]
    variances = np.array([[2.25 ** 2] + [0.4 ** 2] * (n_features - 1)])
    curvatures = np.zeros((1, n_features))
    curvatures[0, 1:] = rng.uniform(0.3, 0.8, n_features - 1) * rng.choice([-1.0, 1.0], n_features - 1)
    centers = np.zeros((1, n_features))
    X, _ = sample_curved_mixture([1.0], centers, rotations, variances, curvatures, n_samples, seed)
    truth = curved_log_prob(*(torch.as_tensor(v) for v in (X, centers, rotations, variances, curvatures)))
    return X, rotations[0, 0], float(truth.mean())


@pytest.mark.filterwarnings("ignore::torchcgmm.mixture.MixedScaleWarning")  # the bend spreads the columns
@pytest.mark.parametrize("frame_statistics", ["moments", "samples"])
def test_a_strongly_bent_cluster_is_fitted_curved_at_its_true_likelihood(frame_statistics):
    # Its chord (the true curved axis) holds 3 % of the bend's variance: the axis screen of a
    # quarter never proposed it, and the fit stayed flat, 3.4 nats per sample below the truth.
    # With the chord proposed, the Newton steps towards the bend fell at every fraction (the
    # objective is thousands of times steeper there than the spreads' units assume) and the
    # search stalled 0.5 nats short; the damped steps carry it on. Measured: 0.003 (moments)
    # above and 0.027 (samples) below the truth, so 0.1 below it is a margin for another
    # machine's path through the same optimum, far from either failure.
    X, chord, truth = _strongly_bent_cluster()
    model = CurvedGaussianMixture(1, frame_statistics=frame_statistics, random_state=0).fit(X)
    assert abs(float(np.asarray(model.rotations_)[0, 0] @ chord)) > 0.99
    assert model.score(X) > truth - 0.1


def test_split_merge_moves_undo_a_partition_that_em_keeps():
    # make_gaussian_data's strongly bent clusters at d = 3: k-means leaves a component holding two
    # clusters and one holding little, and EM stays there (-7.092 per sample). One move splits the
    # first and drops the second: -6.163 (measured), so +0.5 is a margin, not a tolerance.
    from torchcgmm.datasets import make_gaussian_data

    X, _ = make_gaussian_data(3, 6, 3000, curved=True, random_state=5)
    plain = CurvedGaussianMixture(6, random_state=0, split_merge=0).fit(X)
    moved = CurvedGaussianMixture(6, random_state=0, split_merge=3).fit(X)
    assert moved.score(X) > plain.score(X) + 0.5
    # The moves' EM iterations count, and the bound is the final parameters' log-likelihood.
    assert moved.n_iter_ > plain.n_iter_ and len(moved.lower_bounds_) == moved.n_iter_
    assert moved.lower_bound_ == pytest.approx(moved.score(X), abs=1e-6)


def test_a_merge_frees_the_slot_where_removing_a_component_would_cost_more(monkeypatch):
    # make_gaussian_data(2, 5, 2000, curved=True, random_state=1): k-means cuts a cluster in two,
    # and removing either half costs more than the split gains (the other half cannot explain it);
    # merging the two halves costs little. Measured: -5.338 with no moves, -5.338 with removals
    # only (no move pays), -4.104 with merges.
    import torchcgmm.mixture._base as base
    from torchcgmm.datasets import make_gaussian_data

    X, _ = make_gaussian_data(2, 5, 2000, curved=True, random_state=1)
    merges = []
    cheapest = base.BaseMixture._cheapest_merge

    def recorded(self, *args):
        merges.append(cheapest(self, *args))
        return merges[-1]

    monkeypatch.setattr(base.BaseMixture, "_cheapest_merge", recorded)
    plain = CurvedGaussianMixture(5, random_state=0, split_merge=0).fit(X)
    moved = CurvedGaussianMixture(5, random_state=0, split_merge=3).fit(X)
    assert merges and merges[0] is not None and moved.score(X) > plain.score(X) + 0.5
    monkeypatch.setattr(base.BaseMixture, "_cheapest_merge", lambda self, *args: None)
    removals_only = CurvedGaussianMixture(5, random_state=0, split_merge=3).fit(X)
    assert moved.score(X) > removals_only.score(X) + 0.5


def test_split_merge_auto_moves_on_large_fits_only(monkeypatch):
    # split_merge="auto" (the default): up to SPLIT_AUTO_MOVES moves from SPLIT_AUTO_SAMPLES rows on,
    # none below; the same data as above (3000 rows) with the threshold lowered make the moves.
    import torchcgmm.mixture._base as base
    from torchcgmm.datasets import make_gaussian_data

    assert CurvedGaussianMixture().split_merge == "auto"
    assert (base.SPLIT_AUTO_MOVES, base.SPLIT_AUTO_SAMPLES) == (5, 50_000)
    X, _ = make_gaussian_data(3, 6, 3000, curved=True, random_state=5)
    default = CurvedGaussianMixture(6, random_state=0).fit(X)
    plain = CurvedGaussianMixture(6, random_state=0, split_merge=0).fit(X)
    for name in plain._parameter_names:
        assert torch.equal(torch.as_tensor(getattr(default, name)), torch.as_tensor(getattr(plain, name))), name
    monkeypatch.setattr(base, "SPLIT_AUTO_SAMPLES", 3000)
    auto = CurvedGaussianMixture(6, random_state=0).fit(X)
    moved = CurvedGaussianMixture(6, random_state=0, split_merge=5).fit(X)
    assert auto.score(X) == moved.score(X) and auto.score(X) > plain.score(X) + 0.5


def test_the_split_screen_flags_the_merged_components_whatever_the_weights_scale():
    # The d = 3 generator's partition error (above): the screen flags the components holding two
    # clusters and none of the bent ones it fits, and reads sample weights in units of their mean.
    from torchcgmm.datasets import make_gaussian_data
    from torchcgmm.kernels.memberships import log_posterior

    X, labels = make_gaussian_data(3, 6, 3000, curved=True, random_state=5)
    Xt = torch.as_tensor(X)
    model = CurvedGaussianMixture(6, random_state=0, split_merge=0).fit(Xt)  # tensors in, tensors kept
    resp = log_posterior(model._estimate_weighted_log_prob(Xt))[0].exp()
    hard = resp.argmax(dim=1).numpy()
    flagged = {}
    for scale in (1.0, 100.0):
        weight = torch.full((len(X),), scale, dtype=torch.float64)
        flagged[scale] = model._split_candidates(Xt, weight, resp, list(range(6)))
    assert flagged[1.0] == flagged[100.0] and flagged[1.0]
    for component in range(6):  # flagged exactly where the component's rows come from two true clusters
        shares = np.bincount(labels[hard == component], minlength=6) / max(1, int((hard == component).sum()))
        assert (component in flagged[1.0]) == bool(np.sort(shares)[-2] > 0.2), (component, shares)


@pytest.mark.parametrize("random_state", [1, 2])
def test_split_merge_keeps_only_moves_that_raise_the_likelihood(random_state):
    # A move is kept only where EM after it beats the fit before it by more than tol; otherwise
    # the fit before it is returned, parameter for parameter (random_state=1: the first move is
    # rejected; 2: one is kept, measured -7.521 -> -6.867).
    from torchcgmm.datasets import make_gaussian_data

    X, _ = make_gaussian_data(3, 6, 3000, curved=True, random_state=5)
    plain = CurvedGaussianMixture(6, random_state=random_state, split_merge=0).fit(X)
    moved = CurvedGaussianMixture(6, random_state=random_state, split_merge=3).fit(X)
    if moved.n_iter_ == plain.n_iter_:
        for name in plain._parameter_names:
            assert torch.equal(torch.as_tensor(getattr(moved, name)), torch.as_tensor(getattr(plain, name))), name
    else:
        assert moved.score(X) > plain.score(X) + plain.tol



def test_one_feature_fits_on_samples_as_on_moments():
    # d = 1 has no minor axes: a settled frame's closed form (search=False) has nothing to solve;
    # on samples it raised a shape error from an empty batched product.
    X = np.random.default_rng(0).normal(size=(60, 1))
    on_samples = CurvedGaussianMixture(3, frame_statistics="samples", random_state=0).fit(X)
    on_moments = CurvedGaussianMixture(3, frame_statistics="moments", random_state=0).fit(X)
    assert on_samples.score(X) == pytest.approx(on_moments.score(X), rel=1e-9)
