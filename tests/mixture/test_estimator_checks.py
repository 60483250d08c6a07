"""scikit-learn's estimator contract, check by check, for every estimator."""

import numpy as np
import pandas as pd
import pytest
from sklearn.base import clone
from sklearn.utils.estimator_checks import check_dataframe_column_names_consistency, parametrize_with_checks

from torchcgmm import CGMR, GMMGPR, GMR, CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture

ESTIMATORS = [
    GaussianMixture(random_state=0),
    GaussianMixture(covariance_type="diag", random_state=0),
    GaussianMixture(covariance_type="tied", random_state=0),
    GaussianMixture(covariance_type="spherical", random_state=0),
    CurvedGaussianMixture(random_state=0),
    CurvedGaussianMixture(algorithm="em_opt", fuzziness=1.2, frame_update="thesis", random_state=0),
    FuzzyGaussianMixture(random_state=0),
    FuzzyGaussianMixture(fuzziness=1.2, curvature_threshold=0.0, random_state=0),
    # Two components: the k-means++ draws treat an integer sample weight as that many repeated
    # rows, in any order (kernels.init.canonical_order), so check_sample_weight_equivalence holds.
    GaussianMixture(2, random_state=0),
    GaussianMixture(2, covariance_type="tied", random_state=0),
    CurvedGaussianMixture(2, random_state=0),
    FuzzyGaussianMixture(2, random_state=0),
    # The regressors, in scikit-learn's regressor form fit(X_inputs, y_outputs) / predict(X).
    GMR(),
    CGMR(),
    GMMGPR(),
]


# No expected failures: every check of scikit-learn's suite passes as is.
@parametrize_with_checks(ESTIMATORS)
def test_scikit_learn_estimator_contract(estimator, check):
    check(estimator)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("estimator", ESTIMATORS, ids=lambda e: type(e).__name__)
def test_dataframe_column_names_follow_scikit_learns_contract(estimator):
    # scikit-learn runs this check on its own estimators only (parametrize_with_checks does not
    # yield it): fit on a DataFrame keeps feature_names_in_, and every method (partial_fit's
    # second call too) refuses columns renamed, reordered or missing, in scikit-learn's words.
    check_dataframe_column_names_consistency(type(estimator).__name__, estimator)


@pytest.mark.parametrize("estimator", ESTIMATORS[:1] + ESTIMATORS[4:5] + ESTIMATORS[-2:-1],
                         ids=lambda e: type(e).__name__)
def test_names_on_one_side_only_warn_and_a_refit_without_names_drops_them(estimator):
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 2))
    frame = pd.DataFrame(X, columns=["x", "y"])
    regressor = hasattr(estimator, "input_dims")
    model = clone(estimator).fit(frame[["x"]], X[:, 1]) if regressor else clone(estimator).fit(frame)
    np.testing.assert_array_equal(model.feature_names_in_, ["x"] if regressor else ["x", "y"])
    query = X[:5, :1] if regressor else X[:5]
    with pytest.warns(UserWarning, match=f"X does not have valid feature names, but {type(model).__name__} was "
                                         "fitted with feature names"):
        model.predict(query)
    model = model.fit(X[:, :1], X[:, 1]) if regressor else model.fit(X)
    assert not hasattr(model, "feature_names_in_")
    with pytest.warns(UserWarning, match=f"X has feature names, but {type(model).__name__} was fitted without"):
        model.predict(frame[["x"]].iloc[:5] if regressor else frame.iloc[:5])
    if regressor:  # joint data (fit(X) with input_dims) name no inputs: a refit on them drops fit(X, y)'s names
        model.fit(frame[["x"]], X[:, 1]).fit(X)
        assert not hasattr(model, "feature_names_in_")
