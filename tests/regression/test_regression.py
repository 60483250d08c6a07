"""CGMR, GMR and GMM-GPR (Alg. 5, docs/concepts.md, "Regression") against oracles, analytic ridges and the sklearn API."""

import math
import re
import warnings

import numpy as np
import pytest
import torch
from scipy.optimize import minimize_scalar
from sklearn.exceptions import ConvergenceWarning
from sklearn.model_selection import GridSearchCV
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import FunctionTransformer

from tests.conftest import random_curved_params
from torchcgmm import CGMR, GMMGPR, GMR, CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture
from torchcgmm._arrays import tensor_attributes
from torchcgmm.kernels.regression import cgmr_predict, curved_ridge, curved_ridge_exact, gmr_predict
from torchcgmm.metrics import mean_squared_norm_error, neg_mean_squared_norm_error, root_mean_squared_norm_error

pytestmark = pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")


def _trajectories(n=6, steps=60, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, steps)
    return [np.column_stack([t, np.sin(3 * t) + 0.02 * rng.normal(size=steps),
                             np.cos(2 * t) ** 2 + 0.02 * rng.normal(size=steps)]) for _ in range(n)]


def _flat_cgmm(K=4, d=3, seed=1):
    model = CurvedGaussianMixture(K)
    centers, rotations, variances, curvatures = random_curved_params(K=K, d=d, seed=seed)
    model.weights_ = torch.tensor([0.1, 0.2, 0.3, 0.4][:K], dtype=torch.float64)
    model.weights_ = model.weights_ / model.weights_.sum()
    model.centers_, model.rotations_, model.variances_ = centers, rotations, variances
    model.curvatures_ = torch.zeros_like(curvatures)
    model.n_features_in_, model.converged_ = d, True
    return model


@pytest.mark.parametrize("weighting", ["laplace", "moments"])
def test_cgmr_with_zero_curvature_equals_gmr(weighting):
    cgmm = _flat_cgmm()
    gmm = GaussianMixture(4)
    gmm.weights_, gmm.means_ = cgmm.weights_, cgmm.centers_
    gmm.covariances_ = cgmm.rotations_.mT @ torch.diag_embed(cgmm.variances_) @ cgmm.rotations_
    gmm.n_features_in_, gmm.converged_ = 3, True
    T = np.random.default_rng(0).normal(scale=3, size=(80, 1))
    cgmr = CGMR(cgmm, prefit=True, weighting=weighting).fit(None)
    gmr = GMR(gmm, prefit=True).fit(None)
    mean_c, cov_c = cgmr.predict(T, return_cov=True)
    mean_g, cov_g = gmr.predict(T, return_cov=True)
    np.testing.assert_allclose(mean_c, mean_g, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cov_c, cov_g, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("input_dims", [(0,), (0, 2)])
def test_gmr_equals_the_gmr_package(input_dims):
    gmr_package = pytest.importorskip("gmr")
    gmm = GaussianMixture(3, random_state=0).fit(np.concatenate(_trajectories()))
    reference = gmr_package.GMM(3, priors=np.asarray(gmm.weights_), means=np.asarray(gmm.means_),
                                covariances=np.asarray(gmm.covariances_))
    T = np.random.default_rng(1).uniform(0, 1, size=(50, len(input_dims)))
    ours = GMR(gmm, prefit=True, input_dims=input_dims).fit(None).predict(T)
    np.testing.assert_allclose(ours, reference.predict(np.array(input_dims), T), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("solver", [curved_ridge, curved_ridge_exact])
def test_the_solver_finds_the_analytic_ridge_of_a_bent_component(solver):
    # z = (t, s + a t²): the ridge is s* = -a t².
    d = torch.float64
    C, R = torch.zeros(1, 2, dtype=d), torch.eye(2, dtype=d)[None]
    S, a = torch.tensor([[1.0, 0.05]], dtype=d), torch.tensor([[0.0, 0.7]], dtype=d)
    T = torch.linspace(-3, 3, 13, dtype=d)[:, None]
    ridge, hessian, cost, converged = solver(T, C, R, S, a, (0,))
    torch.testing.assert_close(ridge[:, 0, 0], -0.7 * T[:, 0].square(), rtol=0, atol=1e-10)
    torch.testing.assert_close(cost[:, 0], 0.5 * T[:, 0].square())
    torch.testing.assert_close(hessian[:, 0, 0, 0], torch.full((13,), 20.0, dtype=d))
    assert bool(converged.all())


@pytest.mark.parametrize("d, d_in", [(3, 1), (5, 2), (10, 1)])
def test_the_exact_ridge_is_never_worse_than_newton_and_has_zero_gradient(d, d_in):
    centers, rotations, variances, curvatures = random_curved_params(K=5, d=d, seed=d, curvature=1.0)
    T = torch.randn(100, d_in, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 2
    dims = tuple(range(d_in))
    s_newton, _, cost_newton, _ = curved_ridge(T, centers, rotations, variances, curvatures, dims, max_iter=200)
    s_exact, hessian, cost_exact, _ = curved_ridge_exact(T, centers, rotations, variances, curvatures, dims)
    assert bool((cost_exact <= cost_newton + 1e-9 * (1 + cost_newton.abs())).all())
    # The exact point is stationary and its Hessian is the autograd Hessian of the cost.
    s = s_exact[:3, :2].clone().requires_grad_(True)
    x = torch.cat([T[:3, None, :].expand(-1, 2, -1), s], dim=-1)
    y = torch.einsum("kij,qkj->qki", rotations[:2], x - centers[:2])
    z = y + curvatures[:2] * y[..., :1].square()
    cost = 0.5 * (z.square() / variances[:2]).sum()
    gradient, = torch.autograd.grad(cost, s, create_graph=True)
    assert gradient.abs().max().item() < 1e-6 * (1 + cost.item())


@pytest.mark.parametrize("solver", [curved_ridge, curved_ridge_exact])
def test_the_solver_matches_a_global_scalar_search_on_a_rotated_component(solver):
    d = torch.float64
    angle = 0.6
    R = torch.tensor([[[math.cos(angle), math.sin(angle)], [-math.sin(angle), math.cos(angle)]]], dtype=d)
    C, S = torch.tensor([[0.5, -1.0]], dtype=d), torch.tensor([[1.0, 0.05]], dtype=d)
    a = torch.tensor([[0.0, 0.7]], dtype=d)
    T = torch.linspace(-2, 2, 9, dtype=d)[:, None]
    ridge, _, cost, _ = solver(T, C, R, S, a, (0,))

    def objective(value, t):
        y = R[0] @ (torch.tensor([t, value], dtype=d) - C[0])
        return 0.5 * float(((y + a[0] * y[0] ** 2) ** 2 / S[0]).sum())

    for i, t in enumerate(T[:, 0].tolist()):
        best = min((minimize_scalar(objective, bracket=(b, b + 1), args=(t,)) for b in (-10, -3, 0, 3, 10)),
                   key=lambda r: r.fun)
        assert cost[i, 0].item() == pytest.approx(best.fun, rel=1e-8, abs=1e-10)


def test_far_queries_give_finite_output_and_unconverged_ones_are_reported():
    X = np.concatenate(_trajectories())
    model = CGMR(CurvedGaussianMixture(3, random_state=0)).fit(X)
    far = np.array([[-1e3], [0.5], [1e4]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)  # the exact solver always converges
        prediction = model.predict(far)
    assert np.isfinite(prediction).all()
    hurried = CGMR(model.mixture_, prefit=True, solver="newton", max_iter=1).fit(None)
    with pytest.warns(ConvergenceWarning, match=r"CGMR.predict: \d+ \(query, component\) ridge searches hit max_iter=1"):
        assert np.isfinite(hurried.predict(far)).all()


@pytest.mark.parametrize("weighting", ["laplace", "moments", "prior", "thesis"])
def test_cgmr_fits_curved_trajectories(weighting):
    demos = _trajectories()
    model = CGMR(CurvedGaussianMixture(4, random_state=0), weighting=weighting).fit(demos)
    t = demos[0][:, :1]
    error = root_mean_squared_norm_error(model.predict(t), np.stack(demos)[:, :, 1:])
    assert error < 0.1
    assert model.score(np.concatenate(demos)) > 0.9


def test_float32_and_float64_agree():
    demos = _trajectories()
    double = CGMR(CurvedGaussianMixture(3, random_state=0)).fit(demos)
    single = CGMR(CurvedGaussianMixture(3, random_state=0, dtype="float32")).fit(demos)
    T = torch.linspace(0, 1, 20)[:, None]
    out = single.predict(T)
    assert out.dtype == torch.float32
    np.testing.assert_allclose(out.numpy(), double.predict(T.double()).numpy(), atol=2e-2)


def test_inputs_stacked_from_a_3d_array_or_a_list_agree():
    demos = _trajectories()
    a = GMR(GaussianMixture(3, random_state=0)).fit(demos)
    b = GMR(GaussianMixture(3, random_state=0)).fit(np.stack(demos))
    T = np.linspace(0, 1, 5)[:, None]
    np.testing.assert_array_equal(a.predict(T), b.predict(T))


def test_pipeline_and_grid_search():
    demos = _trajectories()
    X = np.concatenate(demos)
    pipeline = Pipeline([("identity", FunctionTransformer()), ("cgmr", CGMR(CurvedGaussianMixture(2, random_state=0)))])
    pipeline.fit(X)
    assert pipeline.predict(np.linspace(0, 1, 7)[:, None]).shape == (7, 2)
    search = GridSearchCV(GMR(GaussianMixture(2, random_state=0)),
                          {"mixture__n_components": [1, 3]}, cv=3, scoring=neg_mean_squared_norm_error)
    search.fit(X)
    assert search.best_params_["mixture__n_components"] == 3
    r2 = GridSearchCV(CGMR(CurvedGaussianMixture(2, random_state=0, max_iter=20)), {"weighting": ["laplace", "prior"]}, cv=2)
    r2.fit(X)
    assert r2.best_score_ > 0.5


def test_gmm_gpr_baseline_runs_on_the_centres():
    demos = _trajectories()
    model = GMMGPR(GaussianMixture(6, random_state=0)).fit(demos)
    out = model.predict(np.linspace(0, 1, 10)[:, None])
    assert out.shape == (10, 2) and np.isfinite(out).all()


def test_bad_input_names_the_problem():
    X = np.concatenate(_trajectories())
    model = CGMR(CurvedGaussianMixture(2, random_state=0)).fit(X)
    with pytest.raises(ValueError, match="X has 2 features, but CGMR is expecting 1 features"):
        model.predict(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="prefit=True needs a fitted mixture"):
        CGMR(CurvedGaussianMixture(2), prefit=True).fit(X)
    # The data were ignored: a mixture of other width gave predictions of the wrong dimensions.
    with pytest.raises(ValueError, match=r"prefit=True: the mixture was fitted on 2 features but the data passed to "
                                         r"fit have 3 \(inputs and outputs together\)"):
        GMR(GaussianMixture(2, random_state=0).fit(np.asarray(X)[:, :2]), prefit=True).fit(X)
    with pytest.raises(TypeError, match="CGMR needs a CurvedGaussianMixture as mixture; got GaussianMixture"):
        CGMR(GaussianMixture(2)).fit(X)
    with pytest.raises(TypeError, match="GMR needs a GaussianMixture as mixture; got FuzzyGaussianMixture"):
        GMR(FuzzyGaussianMixture(2)).fit(X)
    with pytest.raises(ValueError, match=re.escape("input_dims=(5,) do not fit data with 3 features")):
        GMR(GaussianMixture(2), input_dims=(5,)).fit(X)
    with pytest.raises(ValueError, match="The 'weighting' parameter of CGMR must be a str among"):
        CGMR(weighting="uniform").fit(X)
    with pytest.raises(ValueError, match="The 'input_dims' parameter of GMR must be a non-empty tuple"):
        GMR(input_dims=()).fit(X)
    with pytest.raises(ValueError, match="Demonstrations have different widths"):
        GMR().fit([np.zeros((5, 3)), np.zeros((5, 2))])


def test_the_mean_squared_norm_error_is_eq_8_1():
    reproduction = np.zeros((4, 2))
    demos = np.ones((3, 4, 2))
    assert mean_squared_norm_error(reproduction, demos) == pytest.approx(2.0)
    assert root_mean_squared_norm_error(reproduction, demos) == pytest.approx(math.sqrt(2.0))
    with pytest.raises(ValueError, match="do not match the reproduction"):
        mean_squared_norm_error(reproduction, np.ones((3, 5, 2)))
    # A NaN went through as a NaN error; ragged demos gave NumPy's inhomogeneous-shape message.
    with pytest.raises(ValueError, match="NaN or infinity in reproduction: the error would be NaN"):
        mean_squared_norm_error(np.full((4, 2), np.nan), demos)
    with pytest.raises(ValueError, match="NaN or infinity in demonstrations"):
        root_mean_squared_norm_error(reproduction, np.where(np.arange(4)[:, None] == 2, np.inf, demos))
    with pytest.raises(ValueError, match=r"The items of demonstrations have different shapes \[\(3, 2\), \(4, 2\)\]: align"):
        mean_squared_norm_error(reproduction, [np.ones((4, 2)), np.ones((3, 2))])


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
def test_kernel_level_gmr_weights_sum_to_one():
    gmm = GaussianMixture(3, random_state=0).fit(np.concatenate(_trajectories()))
    T = torch.rand(10, 1, dtype=torch.float64)
    _, _, h = gmr_predict(T, gmm.weights_, gmm.means_, gmm.covariances_, (0,), None)
    torch.testing.assert_close(h.sum(1), torch.ones(10, dtype=torch.float64))
    cgmm = CurvedGaussianMixture(3, random_state=0).fit(np.concatenate(_trajectories()))
    _, _, h, converged = cgmr_predict(T, cgmm.weights_, cgmm.centers_, cgmm.rotations_, cgmm.variances_,
                                      cgmm.curvatures_, (0,), weighting="thesis")
    torch.testing.assert_close(h.sum(1), torch.ones(10, dtype=torch.float64))


def test_the_rank_two_log_determinant_matches_slogdet():
    from torchcgmm.kernels.regression import ridge_points

    centers, rotations, variances, curvatures = random_curved_params(K=4, d=6, seed=3, curvature=1.2)
    T = torch.randn(30, 2, dtype=torch.float64)
    points = ridge_points(T, centers, rotations, variances, curvatures, (0, 3))
    torch.testing.assert_close(points.log_det_hessian(), torch.linalg.slogdet(points.hessian())[1])


def test_the_ridge_mixture_without_the_points_is_the_mixture_of_the_points():
    from torchcgmm.kernels.regression import ridge_model, ridge_points

    centers, rotations, variances, curvatures = random_curved_params(K=4, d=6, seed=4, curvature=1.2)
    T = torch.randn(30, 2, dtype=torch.float64)
    points = ridge_points(T, centers, rotations, variances, curvatures, (0, 3))
    h = torch.softmax(torch.randn(30, 4, dtype=torch.float64), dim=1)
    # Two summation orders of K = 4 terms of order 1-10 (each within a few eps of the other, 1e-15
    # measured); the bound leaves room for their cancellation.
    torch.testing.assert_close(points.weighted_mean(h), torch.einsum("qk,qko->qo", h, points.points),
                               rtol=1e-10, atol=1e-10)
    # A model computed once gives the same points (it is the same arithmetic).
    model = ridge_model(centers, rotations, variances, curvatures, (0, 3))
    again = ridge_points(T, centers, rotations, variances, curvatures, (0, 3), model=model)
    assert torch.equal(again.points, points.points) and torch.equal(again.cost, points.cost)


def test_cgmr_recomputes_the_kept_ridge_model_when_the_mixture_changes():
    demos = _trajectories()
    X = np.concatenate(demos)
    t = demos[0][:, :1]
    cgmr = CGMR(CurvedGaussianMixture(3, random_state=0)).fit(demos)

    def fresh():
        import copy

        return CGMR(copy.deepcopy(cgmr.mixture_), prefit=True, standardize=False).fit(None)

    previous = cgmr.predict(t)
    batch = (X[:50] - cgmr.location_) / cgmr.scale_  # the mixture's standardised units
    with tensor_attributes():
        mixture = cgmr.mixture_
        assert mixture.variances_._version == 0
        mixture.variances_ = 2.0 * mixture.variances_  # another tensor of the same version
        changes = [lambda: mixture.curvatures_.mul_(0.5),  # in place: the same tensor, a new version
                   lambda: mixture.partial_fit(batch)]  # new tensors
    for change in [None, *changes]:
        if change is not None:
            with tensor_attributes():
                change()
        predicted = cgmr.predict(t)
        assert not np.allclose(predicted, previous)
        # The same arithmetic on the same machine, but the unit changes (NumPy here, torch inside):
        # equal to a few ulps of outputs of order 1.
        np.testing.assert_allclose(predicted, _in_data_units(cgmr, fresh(), t), rtol=1e-10, atol=1e-10)
        previous = predicted


def test_an_unpickled_or_copied_cgmr_keeps_its_ridge_model():
    import copy
    import pickle

    demos = _trajectories()
    t = demos[0][:, :1]
    cgmr = CGMR(CurvedGaussianMixture(3, random_state=0)).fit(demos)
    with tensor_attributes():
        assert cgmr._ridge_model() is cgmr._ridge_cache[2]
    for restored in (pickle.loads(pickle.dumps(cgmr)), copy.deepcopy(cgmr)):
        # Fails when the entry holds the copied tensors at the versions of the originals: then it is
        # recomputed, not kept, on every predict.
        with tensor_attributes():
            assert restored._ridge_model() is restored._ridge_cache[2]
        np.testing.assert_array_equal(restored.predict(t), cgmr.predict(t))


def _in_data_units(cgmr, standardised, t):
    """``standardised`` (a CGMR on the standardised mixture of ``cgmr``) predicting at ``t`` in
    ``cgmr``'s data units."""
    inputs, outputs = list(cgmr.input_dims_), [i for i in range(len(cgmr.location_)) if i not in cgmr.input_dims_]
    scaled = standardised.predict((t - cgmr.location_[inputs]) / cgmr.scale_[inputs])
    return scaled * cgmr.scale_[outputs] + cgmr.location_[outputs]


def test_standardisation_makes_cgmr_equivariant_to_column_scales():
    demos = _trajectories()
    scaled = [demo * np.array([1.0, 1000.0, 0.01]) for demo in demos]
    t = demos[0][:, :1]
    plain = CGMR(CurvedGaussianMixture(3, random_state=0)).fit(demos).predict(t)
    rescaled = CGMR(CurvedGaussianMixture(3, random_state=0)).fit(scaled).predict(t)
    # Scaling a column and standardising it back changes the data in their last bits, and the fit
    # (discrete choices among frames, k-means ties) may amplify that. What is guaranteed is agreement
    # on the outputs' own scale (measured here: 4e-10 on outputs of order 1; on another machine, 6e-8 before the moment
    # M-step), not to the last digit of small entries.
    np.testing.assert_allclose(rescaled / np.array([1000.0, 0.01]), plain, rtol=0, atol=1e-6 * np.abs(plain).max())
    raw = CGMR(CurvedGaussianMixture(3, random_state=0), standardize=False).fit(demos)
    assert raw.location_ is None and raw.predict(t).shape == plain.shape


def test_a_mixture_fitted_with_standardize_is_regressed_in_its_own_units():
    # CGMR composes the mixture's units with its own: fitting the mixture standardised (in CGMR, or
    # beforehand with prefit=True) predicts what CGMR's own standardisation does.
    demos = _trajectories()
    t = demos[0][:, :1]
    own = CGMR(CurvedGaussianMixture(3, random_state=0)).fit(demos).predict(t)
    inner = CGMR(CurvedGaussianMixture(3, random_state=0, standardize=True), standardize=False).fit(demos)
    both = CGMR(CurvedGaussianMixture(3, random_state=0, standardize=True)).fit(demos)
    mixture = CurvedGaussianMixture(3, random_state=0, standardize=True).fit(np.concatenate(demos))
    prefit = CGMR(mixture, prefit=True).fit(demos)
    # The two standardisations (NumPy's std, torch's weighted spread) differ in their last bits,
    # which EM may amplify: agreement on the outputs' scale (measured: 2e-8 on outputs of order 1).
    for model in (inner, both, prefit):
        np.testing.assert_allclose(model.predict(t), own, rtol=0, atol=1e-6 * np.abs(own).max())
    np.testing.assert_allclose(np.asarray(prefit.scale_), np.asarray(mixture.feature_scale_), rtol=1e-12)
    # Without the fold, the mixture's standardised parameters would be read in the data's units.
    assert not np.allclose(np.asarray(mixture.feature_scale_), 1.0)


@pytest.mark.parametrize("Regressor, Mixture", [(GMR, GaussianMixture), (CGMR, CurvedGaussianMixture)])
def test_queries_too_far_to_weigh_are_refused_with_their_row(Regressor, Mixture):
    t = np.linspace(0.0, 1.0, 100)
    X = np.column_stack([t, np.sin(3 * t) + 0.01 * np.random.default_rng(0).normal(size=100)])
    regressor = Regressor(Mixture(2, random_state=0)).fit(X)
    assert np.isfinite(regressor.predict([[1e3], [1e100]])).all()  # far, but the weights are still finite
    with pytest.raises(ValueError, match=r"predict: query row 1 \(T = \[.*e\+160\] in the fitted units\) is too far "
                                         r"outside the training inputs .* \(1 such rows\)"):
        regressor.predict([[0.5], [1e160]])


def test_cgmr_predictions_are_ordinary_tensors():
    # predict runs in inference mode: what it returns must take in-place updates like any tensor.
    t = np.linspace(0.0, 1.0, 120)
    X = np.column_stack([t, np.sin(3.0 * t), np.cos(2.0 * t)])
    regressor = CGMR(CurvedGaussianMixture(2, random_state=0), standardize=False).fit(torch.as_tensor(X))
    mean, covariance = regressor.predict(torch.linspace(0.1, 0.9, 5, dtype=torch.float64)[:, None], return_cov=True)
    assert not mean.is_inference() and not covariance.is_inference()
    mean.add_(1.0)
    covariance.mul_(2.0)


@pytest.mark.parametrize("regressor", [GMR, CGMR])
def test_the_regressor_form_equals_the_joint_form(regressor):
    """fit(X_inputs, y_outputs) is the joint fit on [X, y] with the inputs first; a 1-D y gives
    1-D predictions; in the joint form with one input (time), predict takes a 1-D T."""
    joint = np.concatenate(_trajectories())
    inputs, outputs = joint[:, :1], joint[:, 1:]
    T = np.linspace(0.05, 0.95, 9)
    joint_form = regressor().fit(joint)
    regressor_form = regressor().fit(inputs, outputs)
    np.testing.assert_array_equal(regressor_form.predict(T[:, None]), joint_form.predict(T[:, None]))
    np.testing.assert_array_equal(joint_form.predict(T), joint_form.predict(T[:, None]))  # 1-D T: 9 queries
    assert joint_form.predict([0.5]).shape == (1, outputs.shape[1])
    assert regressor_form.n_features_in_ == 1 and regressor_form.n_joint_features_ == joint.shape[1]
    single = regressor().fit(inputs, outputs[:, 0])
    assert single.predict(T[:, None]).shape == (9,)
    assert single.score(inputs, outputs[:, 0]) > 0.9
    with pytest.raises(ValueError, match=r"X has 2 features, but \w+ is expecting 1 features"):
        regressor_form.predict(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="X has 300 rows but y has 299"):
        regressor().fit(inputs[:300], outputs[:299])


def test_the_regressor_form_refuses_a_1d_query_even_with_one_input():
    """scikit-learn's contract: after fit(X, y) a 1-D X is an error, with one input column too;
    only the joint form with one input (time) reads a 1-D array as queries."""
    joint = np.concatenate(_trajectories())
    model = GMR().fit(joint[:, :1], joint[:, 1:])
    with pytest.raises(ValueError, match="2-D"):
        model.predict(np.linspace(0, 1, 5))
    assert GMR().fit(joint).predict(np.linspace(0, 1, 5)).shape == (5, 2)


def test_the_exact_ridge_is_equivariant_to_a_translation_far_from_the_origin():
    # Every query term is computed from t - C_in, so moving the model and the queries by 1e6 moves
    # the ridge points by the same and leaves their costs.
    centers, rotations, variances, curvatures = random_curved_params(K=4, d=5, seed=7, curvature=2.0)
    T = torch.randn(40, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 2
    shift = torch.full((5,), 1e6, dtype=torch.float64)
    near, _, cost_near, _ = curved_ridge_exact(T, centers, rotations, variances, curvatures, (0, 1))
    far, _, cost_far, _ = curved_ridge_exact(T + shift[:2], centers + shift, rotations, variances, curvatures, (0, 1))
    # What remains is the rounding of t + 1e6 itself (an ulp there is 1.2e-10): measured 2e-10 on
    # the points and 3e-10 relative on the costs, 30x inside these bounds.
    torch.testing.assert_close(far - shift[2:], near, rtol=0, atol=1e-8)
    torch.testing.assert_close(cost_far, cost_near, rtol=1e-8, atol=1e-9)


def _exact_component_posterior(T, weights, centers, rotations, variances, curvatures):
    """Oracle for one input column (0): p(k | t) ∝ π_k ∫ N(z_1; 0, s_1) N(t; m_k(z_1), v_k) dz_1,
    where t = C_t + r_1 z_1 + Σ_{j>1} r_j (z_j - a_j z_1²) given z_1 is Gaussian (a fine Riemann sum)."""
    r = rotations[:, :, 0]
    bend = (r[:, 1:] * curvatures[:, 1:]).sum(dim=1)
    spread = (r[:, 1:] ** 2 * variances[:, 1:]).sum(dim=1)
    z = torch.linspace(-12.0, 12.0, 48001, dtype=torch.float64)[None] * variances[:, :1].sqrt()  # (K, G)
    log_step = (z[:, 1] - z[:, 0]).log()
    t = T[:, :1, None]  # (Q, 1, 1)
    mean = centers[:, :1] + r[:, :1] * z - bend[:, None] * z ** 2
    log_joint = (-0.5 * z ** 2 / variances[:, :1] - 0.5 * variances[:, :1].log() - 0.5 * (t - mean) ** 2 / spread[:, None]
                 - 0.5 * spread[:, None].log())
    return torch.softmax(torch.logsumexp(log_joint, dim=-1) + log_step + weights.log(), dim=1)


def test_the_laplace_weights_are_the_component_posterior_given_the_input():
    # The Laplace weight approximates each component's marginal density of t; on fitted bent models
    # it is the exact posterior p(k | t) (measured: below 1e-3 at K = 3, 4, 6 over three data seeds),
    # while the moment-matched weight departs from it (0.03-0.06): "moments" smooths, it does not estimate better.
    demos = _trajectories(steps=80)
    model = CGMR(CurvedGaussianMixture(4, random_state=0)).fit(demos)
    with tensor_attributes():
        m = model.mixture_
        assert float(m.curvatures_.abs().max()) > 0.1  # really bent
        T = torch.linspace(-1.8, 1.8, 181, dtype=torch.float64)[:, None]
        params = (m.weights_, m.centers_, m.rotations_, m.variances_, m.curvatures_)
        exact = _exact_component_posterior(T, *params)
        laplace = cgmr_predict(T, *params, (0,), weighting="laplace")[2]
        moments = cgmr_predict(T, *params, (0,), weighting="moments")[2]
    assert float((laplace - exact).abs().max()) < 0.01
    assert float((moments - exact).abs().max()) > 0.02
