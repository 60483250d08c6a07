"""Flat Gaussian log-densities and the quadratic-feature path (Eq. 3.1)."""

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal
from sklearn.mixture._gaussian_mixture import _estimate_log_gaussian_prob

from torchcgmm.kernels import (
    gaussian_log_prob,
    pack_symmetric,
    precisions_cholesky_from_covariances,
    quadratic_features,
    quadratic_forms,
    unpack_symmetric,
)


def _random_covariances(K, d, seed):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(K, d, d, generator=g, dtype=torch.float64)
    return A @ A.mT + 0.5 * torch.eye(d, dtype=torch.float64)


@pytest.mark.parametrize("use_features", [False, True])
def test_full_log_prob_matches_scipy(use_features):
    K, d = 4, 3
    covariances = _random_covariances(K, d, 0)
    means = torch.randn(K, d, dtype=torch.float64) * 4
    X = torch.randn(500, d, dtype=torch.float64) * 3
    P = precisions_cholesky_from_covariances(covariances)
    shift = X.mean(0)
    features = quadratic_features(X - shift) if use_features else None
    ours = gaussian_log_prob(X, means, P, "full", features, shift)
    for k in range(K):
        expected = multivariate_normal(means[k].numpy(), covariances[k].numpy()).logpdf(X.numpy())
        np.testing.assert_allclose(ours[:, k].numpy(), expected, rtol=1e-10)


def test_diag_log_prob_matches_scikit_learn():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(300, 4))
    means = rng.normal(size=(3, 4))
    precisions_cholesky = 1.0 / np.sqrt(rng.uniform(0.2, 2.0, size=(3, 4)))
    expected = _estimate_log_gaussian_prob(X, means, precisions_cholesky, "diag")
    ours = gaussian_log_prob(torch.tensor(X), torch.tensor(means), torch.tensor(precisions_cholesky), "diag")
    np.testing.assert_allclose(ours.numpy(), expected, rtol=1e-12)


def test_singular_covariance_raises_with_the_fix():
    covariances = torch.zeros(1, 2, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match="ill-defined empirical covariance.*increase reg_covar"):
        precisions_cholesky_from_covariances(covariances)


def test_pack_and_unpack_symmetric_round_trip():
    M = _random_covariances(3, 4, 2)
    rows, cols = torch.triu_indices(4, 4)
    torch.testing.assert_close(unpack_symmetric(M[:, rows, cols], 4), M)
    x = torch.randn(10, 4, dtype=torch.float64)
    phi = quadratic_features(x)[:, 4:]
    torch.testing.assert_close(phi @ pack_symmetric(M).T, torch.einsum("ni,kij,nj->nk", x, M, x))


def test_quadratic_forms_match_brute_force_and_are_non_negative():
    M = _random_covariances(3, 3, 4)
    centers = torch.randn(3, 3, dtype=torch.float64)
    X = torch.randn(100, 3, dtype=torch.float64)
    forms = quadratic_forms(quadratic_features(X), M, centers)
    diff = X[:, None, :] - centers[None]
    torch.testing.assert_close(forms, torch.einsum("nki,kij,nkj->nk", diff, M, diff))
    assert bool((forms >= 0).all())
