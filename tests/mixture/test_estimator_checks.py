"""scikit-learn's estimator contract, check by check, for every estimator."""

from sklearn.utils.estimator_checks import parametrize_with_checks

from torchcgmm import CGMR, GMMGPR, GMR, CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture


# No expected failures: every check of scikit-learn's suite passes as is.
@parametrize_with_checks(
    [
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
)
def test_scikit_learn_estimator_contract(estimator, check):
    check(estimator)
