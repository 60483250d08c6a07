"""The split screen of the split-and-merge moves (kernels/split.py)."""

import math

import numpy as np
import pytest
import torch
from sklearn.mixture import GaussianMixture as SklearnGaussianMixture

from torchcgmm.kernels.split import SCREEN_ITERATIONS, axis_split_gains, bimodal_split_gains, eigen_coordinates


def _standardised(values):
    values = torch.as_tensor(values, dtype=torch.float64)
    return (values - values.mean(dim=-1, keepdim=True)) / values.std(dim=-1, unbiased=False, keepdim=True)


def test_the_bimodal_gain_is_the_two_gaussian_fit_against_one():
    # Oracle: scikit-learn's two-component GaussianMixture, run to convergence, on the same
    # standardised projections (two clusters 4σ apart, 600 and 400 points).
    rng = np.random.default_rng(0)
    t = _standardised(np.concatenate([rng.normal(0.0, 1.0, 600), rng.normal(4.0, 1.0, 400)]))
    weights = torch.ones(1, 1000, dtype=torch.float64)
    gain = float(bimodal_split_gains(t[None], weights, n_iter=200)[0])
    oracle = SklearnGaussianMixture(2, tol=1e-12, max_iter=2000, reg_covar=0.0, random_state=0).fit(t.numpy()[:, None])
    one = -0.5 * float((t ** 2).sum()) - 1000 * 0.5 * math.log(2.0 * math.pi)
    expected = float(oracle.score(t.numpy()[:, None])) * 1000 - one
    # Both converged to the same optimum: measured 2.7e-10 nats apart on a gain of 175.8 nats.
    assert gain == pytest.approx(expected, rel=1e-7)
    # The screen's 30 steps from the split at 0 are there too here (1e-9 nats short, measured).
    default = float(bimodal_split_gains(t[None], weights)[0])
    assert default == pytest.approx(expected, rel=1e-3) and SCREEN_ITERATIONS == 30


def test_padding_rows_count_for_nothing():
    rng = np.random.default_rng(1)
    t = _standardised(np.concatenate([rng.normal(0.0, 1.0, 300), rng.normal(5.0, 1.0, 300)]))
    padded = torch.cat([t, torch.full((400,), 1e6, dtype=torch.float64)])[None]
    weights = torch.cat([torch.ones(600), torch.zeros(400)]).to(torch.float64)[None]
    alone = bimodal_split_gains(t[None], torch.ones(1, 600, dtype=torch.float64))
    # Measured bit-equal here; 1e-12 leaves another machine's summation order (zeros added in
    # other groupings, ~1e-15 per sum over 30 steps) a factor of 100 or more.
    torch.testing.assert_close(bimodal_split_gains(padded, weights), alone, rtol=1e-12, atol=0)


def test_gaussian_samples_stay_below_the_screen_threshold_and_two_clusters_pass_it():
    from torchcgmm.mixture._base import SPLIT_SCREEN_GAIN

    generator = torch.Generator().manual_seed(0)
    for n_rows, n_features in ((1000, 3), (1000, 10), (60, 10)):
        X = torch.randn(100, n_rows, n_features, dtype=torch.float64, generator=generator)
        X = X * torch.linspace(0.5, 2.0, n_features, dtype=torch.float64)
        weights = torch.ones(100, n_rows, dtype=torch.float64)
        gains = axis_split_gains(eigen_coordinates(X, weights), weights)
        # Measured: the largest of 100 draws 4.0 (1000 × 3), 5.4 (1000 × 10), 6.9 (60 × 10).
        assert float(gains.max()) < SPLIT_SCREEN_GAIN, (n_rows, n_features)
    X = torch.randn(20, 1000, 3, dtype=torch.float64, generator=generator)
    X[:, :500, 1] += 4.0  # two clusters 4σ apart along a thin axis
    weights = torch.ones(20, 1000, dtype=torch.float64)
    assert float(axis_split_gains(eigen_coordinates(X, weights), weights).min()) > 10 * SPLIT_SCREEN_GAIN


def test_a_bent_cluster_is_bimodal_on_its_chord_but_not_in_its_unbent_coordinates():
    # A U-shaped cluster: its covariance axes see two arms; its own coordinates z = u + a u_1²
    # (a = -0.6 undoes the bend) see a Gaussian.
    generator = torch.Generator().manual_seed(2)
    u = torch.randn(1, 1000, dtype=torch.float64, generator=generator) * 1.5
    noise = torch.randn(1, 1000, 2, dtype=torch.float64, generator=generator) * 0.1
    X = torch.stack([u, 0.6 * u ** 2 + noise[..., 0], noise[..., 1]], dim=-1)
    weights = torch.ones(1, 1000, dtype=torch.float64)
    unbent = X.clone()
    unbent[..., 1] -= 0.6 * X[..., 0] ** 2
    assert float(axis_split_gains(eigen_coordinates(X, weights), weights)[0]) > 50.0
    assert float(axis_split_gains(unbent, weights)[0]) < 5.0
