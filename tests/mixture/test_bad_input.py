"""Every error path: bad data and bad parameters get a message that names the problem and the fix."""

import re
from numbers import Real

import numpy as np
import pytest
import scipy.sparse
import torch
from sklearn.exceptions import NotFittedError

from torchcgmm import CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture
from torchcgmm._validation import Interval

ESTIMATORS = [GaussianMixture, CurvedGaussianMixture, FuzzyGaussianMixture]
pytestmark = pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")


@pytest.fixture
def X():
    return np.random.default_rng(0).normal(size=(50, 3))


@pytest.fixture(params=ESTIMATORS, ids=lambda c: c.__name__)
def Estimator(request):
    return request.param


def test_nan_is_rejected_with_its_location(Estimator, X):
    X[4, 2] = np.nan
    with pytest.raises(ValueError, match=r"Input X contains NaN \(1 value, first at row 4, column 2\).*impute"):
        Estimator(2).fit(X)


def test_infinity_is_rejected(Estimator, X):
    X[1, 0] = np.inf
    with pytest.raises(ValueError, match=r"Input X contains infinity.*first at row 1, column 0"):
        Estimator(2).fit(X)


def test_nan_in_a_tensor_is_rejected(Estimator, X):
    T = torch.tensor(X)
    T[0, 0] = float("nan")
    with pytest.raises(ValueError, match="Input X contains NaN"):
        Estimator(2).fit(T)


def test_one_dimensional_input_says_how_to_reshape(Estimator):
    with pytest.raises(ValueError, match=re.escape("got a 1-D array of shape (10,)") + ".*reshape\\(-1, 1\\)"):
        Estimator(1).fit(np.arange(10.0))


def test_three_dimensional_input_says_how_to_stack(Estimator):
    with pytest.raises(ValueError, match=re.escape("got a 3-D array of shape (2, 5, 3)") + ".*reshape"):
        Estimator(1).fit(np.zeros((2, 5, 3)))


def test_fewer_samples_than_components(Estimator, X):
    with pytest.raises(ValueError, match="n_components = 5, n_samples = 3. Reduce n_components"):
        Estimator(5).fit(X[:3])


def test_a_single_sample_is_rejected(Estimator, X):
    with pytest.raises(ValueError, match="needs at least 2 samples.*n_samples = 1"):
        Estimator(1).fit(X[:1])


def test_empty_input_is_rejected(Estimator):
    with pytest.raises(ValueError, match=r"Found array with 0 sample\(s\)"):
        Estimator(1).fit(np.zeros((0, 3)))


def test_zero_variance_feature_without_regularisation_is_an_error(Estimator, X):
    X[:, 1] = 3.0
    with pytest.raises(ValueError, match=r"Feature\(s\) \[1\] of X have zero variance.*set reg_covar > 0"):
        Estimator(2, reg_covar=0.0).fit(X)


def test_zero_variance_feature_with_regularisation_warns(Estimator, X):
    X[:, 1] = 3.0
    with pytest.warns(UserWarning, match=r"Feature\(s\) \[1\] of X have zero variance.*VarianceThreshold"):
        Estimator(2, random_state=0).fit(X)


def test_collapsed_data_without_regularisation_names_the_fix(X):
    X = np.repeat(X[:2], 25, axis=0)  # two distinct points, three components
    with pytest.raises(ValueError, match="ill-defined empirical covariance.*increase reg_covar"):
        GaussianMixture(3, reg_covar=0.0, random_state=0).fit(X)


def test_a_changed_feature_count_at_predict_time(Estimator, X):
    model = Estimator(2, random_state=0, max_iter=5).fit(X)
    for method in ("predict", "predict_proba", "score_samples", "score", "bic", "aic"):
        with pytest.raises(ValueError, match="X has 2 features, but .* is expecting 3 features"):
            getattr(model, method)(X[:, :2])


def test_a_changed_feature_count_with_warm_start(Estimator, X):
    model = Estimator(2, random_state=0, max_iter=5, warm_start=True).fit(X)
    with pytest.raises(ValueError, match="warm_start=True continues the previous fit.*warm_start=False"):
        model.fit(X[:, :2])


@pytest.mark.parametrize("method", ["predict", "predict_proba", "score_samples", "score", "bic", "aic"])
def test_an_unfitted_estimator(Estimator, X, method):
    with pytest.raises(NotFittedError, match="is not fitted yet. Call 'fit'"):
        getattr(Estimator(2), method)(X)


def test_sampling_an_unfitted_estimator(Estimator):
    with pytest.raises(NotFittedError, match="is not fitted yet"):
        Estimator(2).sample(3)


def test_sampling_needs_a_positive_count(Estimator, X):
    model = Estimator(2, random_state=0, max_iter=5).fit(X)
    with pytest.raises(ValueError, match="Invalid value for 'n_samples': 0"):
        model.sample(0)


@pytest.mark.parametrize(
    "params, message",
    [
        ({"n_components": 0}, "The 'n_components' parameter of {name} must be an int in the range [1, inf). Got 0 instead."),
        ({"n_components": 2.5}, "The 'n_components' parameter of {name} must be an int in the range [1, inf). Got 2.5 instead."),
        ({"tol": -1.0}, "The 'tol' parameter of {name} must be a float in the range [0.0, inf). Got -1.0 instead."),
        ({"reg_covar": float("nan")}, "The 'reg_covar' parameter of {name} must be a float in the range [0.0, inf). Got nan instead."),
        ({"max_iter": -1}, "The 'max_iter' parameter of {name} must be an int in the range [0, inf). Got -1 instead."),
        ({"n_init": 0}, "The 'n_init' parameter of {name} must be an int in the range [1, inf). Got 0 instead."),
        ({"init_params": "grid"}, "The 'init_params' parameter of {name} must be a str among {{'k-means++', 'kmeans', 'random', 'random_from_data'}}. Got 'grid' instead."),
        ({"random_state": "seed"}, "The 'random_state' parameter of {name} must be None, an int, a numpy RandomState/Generator or a torch.Generator. Got 'seed' instead."),
        ({"warm_start": 1}, "The 'warm_start' parameter of {name} must be an instance of 'bool'. Got 1 instead."),
        ({"device": 3.5}, "The 'device' parameter of {name} must be None, a str naming a torch device"),
        ({"dtype": "int8"}, "The 'dtype' parameter of {name} must be None, 'float32', 'float64', torch.float32 or torch.float64. Got 'int8' instead."),
    ],
)
def test_invalid_common_parameters(Estimator, X, params, message):
    with pytest.raises(ValueError, match=re.escape(message.format(name=Estimator.__name__))):
        Estimator(**params).fit(X)


@pytest.mark.parametrize(
    "params, message",
    [
        ({"algorithm": "gibbs"}, "The 'algorithm' parameter of CurvedGaussianMixture must be a str among {'em_opt', 'full_em'}. Got 'gibbs' instead."),
        ({"fuzziness": 1.0}, "The 'fuzziness' parameter of CurvedGaussianMixture must be None or a float in the range (1.0, inf). Got 1.0 instead."),
        ({"variance_update": "svd"}, "The 'variance_update' parameter of CurvedGaussianMixture must be a str among {'diagonal', 'eigen'}. Got 'svd' instead."),
        ({"frame_update": "pca"}, "The 'frame_update' parameter of CurvedGaussianMixture must be a str among {'profile', 'thesis'}. Got 'pca' instead."),
        ({"frame_steps": -1}, "The 'frame_steps' parameter of CurvedGaussianMixture must be an int in the range [0, inf). Got -1 instead."),
        ({"split_merge": -1}, "The 'split_merge' parameter of CurvedGaussianMixture must be an int in the range [0, inf) or a str among {'auto'}. Got -1 instead."),
        ({"split_merge": "yes"}, "The 'split_merge' parameter of CurvedGaussianMixture must be an int in the range [0, inf) or a str among {'auto'}. Got 'yes' instead."),
        ({"frame_search_interval": 0}, "The 'frame_search_interval' parameter of CurvedGaussianMixture must be an int in the range [1, inf). Got 0 instead."),
        ({"frame_statistics": "exact"}, "The 'frame_statistics' parameter of CurvedGaussianMixture must be a str among {'auto', 'moments', 'samples', 'subsample'}. Got 'exact' instead."),
        ({"incremental_update": "alg4"}, "The 'incremental_update' parameter of CurvedGaussianMixture must be a str among {'centered', 'em', 'thesis'}. Got 'alg4' instead."),
        ({"n_iter_no_change": 0}, "The 'n_iter_no_change' parameter of CurvedGaussianMixture must be None or an int in the range [1, inf). Got 0 instead."),
        ({"monotone": "yes"}, "The 'monotone' parameter of CurvedGaussianMixture must be an instance of 'bool'. Got 'yes' instead."),
        ({"standardize": "yes"}, "The 'standardize' parameter of CurvedGaussianMixture must be an instance of 'bool'. Got 'yes' instead."),
        ({"init_covariance": "eye"}, "The 'init_covariance' parameter of CurvedGaussianMixture must be a str among {'cluster', 'global'}. Got 'eye' instead."),
    ],
)
def test_invalid_curved_parameters(X, params, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        CurvedGaussianMixture(**params).fit(X)


@pytest.mark.parametrize(
    "params, message",
    [
        ({"fuzziness": 0.5}, "The 'fuzziness' parameter of FuzzyGaussianMixture must be None or a float in the range (1.0, inf). Got 0.5 instead."),
        ({"curvature_threshold": -1.0}, "The 'curvature_threshold' parameter of FuzzyGaussianMixture must be a float in the range [0.0, inf). Got -1.0 instead."),
    ],
)
def test_invalid_fuzzy_parameters(X, params, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        FuzzyGaussianMixture(**params).fit(X)


def test_invalid_gaussian_parameters(X):
    with pytest.raises(ValueError, match=re.escape("The 'covariance_type' parameter of GaussianMixture must be a str among "
                                                   "{'diag', 'full', 'spherical', 'tied'}. Got 'banded' instead.")):
        GaussianMixture(covariance_type="banded").fit(X)


def test_bad_initial_parameters(X):
    # scikit-learn's wording first (its own test files match it), then the parameter to fix.
    with pytest.raises(ValueError, match=re.escape("The parameter 'means' should have the shape of (2, 3), but got (2, 2): "
                                                   "pass means_init of shape (2, 3).")):
        GaussianMixture(2, means_init=np.zeros((2, 2))).fit(X)
    with pytest.raises(ValueError, match=re.escape("The parameter 'weights' should be normalized, but got sum(weights) = "
                                                   "1.10000: weights_init must sum to 1")):
        GaussianMixture(2, weights_init=np.array([0.5, 0.6])).fit(X)
    with pytest.raises(ValueError, match=re.escape("The parameter 'weights' should be in the range [0, 1], but got min "
                                                   "value -0.50000, max value 1.50000: weights_init must be non-negative")):
        GaussianMixture(2, weights_init=np.array([-0.5, 1.5])).fit(X)
    with pytest.raises(ValueError, match="'full precision' should be symmetric, positive-definite: precisions_init must"):
        GaussianMixture(2, precisions_init=-np.ones((2, 3, 3))).fit(X)


@pytest.mark.parametrize(
    "weights, message",
    [
        (np.ones(49), r"sample_weight must have shape \(50,\) to match X; got shape \(49,\)"),
        (-np.ones(50), "Negative values in sample_weight are not allowed"),
        (np.full(50, np.nan), "sample_weight contains NaN or infinity"),
        (np.zeros(50), "sample_weight is zero for every sample"),
    ],
)
def test_bad_sample_weight(Estimator, X, weights, message):
    with pytest.raises(ValueError, match=message):
        Estimator(2).fit(X, sample_weight=weights)


def test_unavailable_cuda_device_names_the_alternative(Estimator, X):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    with pytest.raises(ValueError, match="CUDA is not available on this machine; use device='cpu'"):
        Estimator(2, device="cuda").fit(X)


def test_sparse_and_complex_input(Estimator, X):
    with pytest.raises(TypeError, match="Sparse data was passed"):
        Estimator(2).fit(scipy.sparse.csr_matrix(X))
    with pytest.raises(ValueError, match="Complex data not supported"):
        Estimator(2).fit(torch.tensor(X, dtype=torch.complex128))


def test_frame_statistics_that_cannot_apply_are_refused():
    X = np.random.default_rng(0).normal(size=(60, 2))
    with pytest.raises(ValueError, match=re.escape(
            "frame_statistics='moments' applies to the profile frame update, but frame_update='thesis'. "
            "Set frame_update='profile' or frame_statistics='auto'.")):
        CurvedGaussianMixture(2, frame_update="thesis", frame_statistics="moments").fit(X)
    wide = np.random.default_rng(0).normal(size=(60, 31))
    with pytest.raises(ValueError, match=re.escape(
            "frame_statistics='moments' needs C(d+4, 4) = 52,360 moments per component for d = 31 features")):
        CurvedGaussianMixture(1, frame_statistics="moments").fit(wide)


@pytest.mark.parametrize("Estimator", [GaussianMixture, CurvedGaussianMixture])
@pytest.mark.parametrize("shift, scale, what", [(1.0, 1e306, "its weighted sum overflows float64"),
                                                (0.0, 1e160, "the squares of its deviations overflow float64")])
def test_data_whose_statistics_overflow_name_the_cause(Estimator, X, shift, scale, what):
    # 50 samples of about 1e306 sum beyond float64's 1.8e308; deviations of 1e160 square beyond it.
    with pytest.raises(ValueError, match=rf"X has values up to .*e\+\d+: {what}\. Divide X by a power of ten"):
        Estimator(2, random_state=0).fit((X + 10.0 * shift) * scale)


def test_half_precision_queries_get_float32_log_densities(X):
    model = GaussianMixture(2, random_state=0).fit(X)
    far = torch.as_tensor(X * 100.0, dtype=torch.float16)  # log-densities far below float16's −65504
    scores = model.score_samples(far)
    assert scores.dtype == torch.float32 and bool(torch.isfinite(scores).all())


@pytest.mark.parametrize("convert", [lambda X: X.astype(np.float32), lambda X: np.asfortranarray(X),
                                     lambda X: X.astype(">f8"), lambda X: (X * 100).astype(np.int64),
                                     lambda X: X.tolist()],
                         ids=["float32", "fortran-order", "big-endian", "integers", "nested-list"])
def test_every_numeric_input_fits_as_its_float64_values(Estimator, X, convert):
    # A plain native numeric ndarray skips scikit-learn's check_array (what a one-sample partial_fit
    # spends most of its validation on); every other input still goes through it. Both give the
    # same model as the float64 copy of the values. Floating results come in the input's floating
    # dtype, as scikit-learn keeps float32 (the float64 values rounded once).
    given = convert(X)
    expected = Estimator(2, random_state=0).fit(np.asarray(given, dtype=np.float64))
    model = Estimator(2, random_state=0).fit(given)
    np.testing.assert_array_equal(model.weights_, expected.weights_)
    output = np.float32 if np.asarray(given).dtype == np.float32 else np.float64
    for method in ("score_samples", "predict_proba"):
        result = getattr(model, method)(given)
        assert result.dtype == output
        np.testing.assert_array_equal(result, getattr(expected, method)(np.asarray(given, dtype=np.float64)).astype(output))


def test_a_subclass_with_its_own_parameter_is_validated_by_its_own_constructor(X):
    # validate_parameters reads each class's constructor parameters once (not per call).
    class Damped(GaussianMixture):
        _parameter_constraints = {"n_components": GaussianMixture._parameter_constraints["n_components"],
                                  "damping": [Interval(Real, 0, 1, "both")]}

        def __init__(self, n_components=1, damping=0.5):
            super().__init__(n_components)
            self.damping = damping

    Damped(2).fit(X)
    with pytest.raises(ValueError, match=r"The 'damping' parameter of Damped must be a float in the range \[0, 1\]"):
        Damped(2, damping=2.0).fit(X)
    model = GaussianMixture(2).fit(X)
    model.n_components = 0  # set after construction: the next call still checks it
    with pytest.raises(ValueError, match=r"The 'n_components' parameter of GaussianMixture must be an int"):
        model.partial_fit(X)


def test_partial_fit_checks_its_parameters_again_once_one_changes(Estimator, X):
    # A stream's partial_fit calls skip the parameter check while every parameter is the object
    # the last call checked (it cost 34-46 us of a one-sample call's 1 ms); a new value, by
    # set_params or by assignment, is checked on the next call, and fit always checks.
    checks = []

    class Counting:
        def is_satisfied_by(self, value):
            checks.append(value)
            return True

    class Counted(Estimator):
        _parameter_constraints = {**Estimator._parameter_constraints, "tol": [Counting()]}

    model = Counted(2, random_state=0).fit(X)
    fitted = len(checks)
    model.partial_fit(X[:5])
    model.partial_fit(X[5:10])
    assert len(checks) == fitted + 1  # the second call found the same objects
    model.set_params(tol=1e-4)
    model.partial_fit(X[:5])
    assert len(checks) == fitted + 2
    model.fit(X)
    assert len(checks) == fitted + 3
    model.partial_fit(X[:5])
    model.set_params(reg_covar=-1.0)
    with pytest.raises(ValueError, match=r"The 'reg_covar' parameter of Counted must be a float in the range \[0.0, inf\)"):
        model.partial_fit(X[:5])
    model.reg_covar = 1e-6
    model.partial_fit(X[:5])
    model.n_components = 0
    with pytest.raises(ValueError, match=r"The 'n_components' parameter of Counted must be an int"):
        model.partial_fit(X[:5])


def test_a_constraint_on_no_constructor_parameter_names_it(X):
    class Misdeclared(GaussianMixture):
        _parameter_constraints = {"n_component": GaussianMixture._parameter_constraints["n_components"]}

    with pytest.raises(KeyError, match=r"Misdeclared._parameter_constraints names 'n_component', which is not a constructor"):
        Misdeclared(2).fit(X)


def test_column_names_of_mixed_types_are_refused_before_the_fit(Estimator, X):
    import pandas as pd

    with pytest.raises(TypeError, match=r"Feature names are only supported if all input features have string names"):
        Estimator(2).fit(pd.DataFrame(X, columns=["a", 1, "c"]))
