"""torchcgmm.FuzzyGaussianMixture (the reconstructed FGMM baseline)."""

import warnings

import numpy as np
import pytest
import torch
from sklearn.exceptions import ConvergenceWarning

from tests.conftest import TRUE_BENT
from torchcgmm import FuzzyGaussianMixture, GaussianMixture
from torchcgmm.datasets import sample_curved_mixture


def _fit(X, **kwargs):
    kwargs.setdefault("random_state", 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return FuzzyGaussianMixture(**kwargs).fit(X)


def test_a_bent_cluster_becomes_a_curved_component():
    X, _ = sample_curved_mixture([1.0], TRUE_BENT["centers"][:1], TRUE_BENT["rotations"][:1],
                                 [[1.0, 0.01]], [[0.0, 0.5]], 1500, 0)
    fgmm = _fit(X, n_components=1)
    assert bool(fgmm.curved_[0])
    assert abs(fgmm.coefficients_[0, 1].item()) == pytest.approx(0.5, rel=0.15)
    assert fgmm.bic(X) < GaussianMixture(1).fit(X).bic(X)


def test_gaussian_blobs_stay_flat_and_score_like_a_gmm(blobs):
    fgmm = _fit(blobs, n_components=3, curvature_threshold=0.5)
    gmm = GaussianMixture(3, random_state=0).fit(blobs)
    assert not bool(fgmm.curved_.any())
    assert fgmm.score(blobs) == pytest.approx(gmm.score(blobs), rel=1e-6)


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
def test_no_nan_reaches_a_fitted_attribute(bent):
    X, _ = bent
    fgmm = _fit(X, n_components=6, fuzziness=1.05)
    for name in fgmm._parameter_names:
        assert bool(torch.isfinite(getattr(fgmm, name).to(torch.float64)).all()), name
    assert fgmm.lower_bound_ == pytest.approx(fgmm.score(X), rel=1e-10)


def test_parameter_count_and_sampling(bent):
    X, _ = bent
    fgmm = _fit(X, n_components=3)
    K, d, n_curved = 3, 2, int(fgmm.curved_.sum())
    n_free = (K - 1) + (K - n_curved) * (d + 3) + n_curved * (d + 1 + 2 + 2 * (d - 1))
    assert fgmm.bic(X) == pytest.approx(-2 * fgmm.score(X) * len(X) + n_free * np.log(len(X)))
    samples, labels = fgmm.sample(2000)
    assert samples.shape == (2000, 2) and np.isfinite(samples).all()
    # Samples come from where the model puts its mass: their mean log-density is close to the data's.
    assert fgmm.score(samples) == pytest.approx(fgmm.score(X), abs=0.5)
