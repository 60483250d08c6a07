"""Sufficient statistics and M-step formulas against brute force (Eqs. 4.5–4.15, 3.26)."""

import numpy as np
import pytest
import torch
from sklearn.mixture._gaussian_mixture import _estimate_gaussian_parameters

from tests.conftest import random_curved_params
from torchcgmm.kernels import (
    blocks,
    curved_center,
    curved_curvatures,
    curved_log_prob,
    curved_map,
    curved_map_inverse,
    curved_moments,
    curved_variances,
    gaussian_parameters,
    hard_memberships,
    local_coordinates,
    quadratic_features,
    weighted_moments,
)
from torchcgmm.kernels.em import Passes


@pytest.fixture
def problem():
    g = torch.Generator().manual_seed(0)
    X = torch.randn(400, 3, generator=g, dtype=torch.float64) * 2 + 1
    resp = torch.softmax(torch.randn(400, 4, generator=g, dtype=torch.float64), dim=1)
    shift = X.mean(0)
    return X, X - shift, shift, resp


def test_feature_moments_equal_direct_moments(problem):
    _, X_shifted, _, resp = problem
    direct = weighted_moments(X_shifted, resp)
    fast = weighted_moments(X_shifted, resp, quadratic_features(X_shifted))
    for a, b in zip(direct, fast):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(direct.second, torch.einsum("nk,ni,nj->kij", resp, X_shifted, X_shifted))


@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_gaussian_parameters_match_scikit_learn(problem, covariance_type):
    X, X_shifted, shift, resp = problem
    counts, means, covariances = gaussian_parameters(weighted_moments(X_shifted, resp), shift, 1e-6, covariance_type)
    nk, mu, cov = _estimate_gaussian_parameters(X.numpy(), resp.numpy(), 1e-6, covariance_type)
    np.testing.assert_allclose(counts.numpy(), nk, rtol=1e-13)
    np.testing.assert_allclose(means.numpy(), mu, rtol=1e-12)
    np.testing.assert_allclose(covariances.numpy(), cov, rtol=1e-10)


def test_curved_moments_match_brute_force(problem):
    _, X_shifted, _, resp = problem
    centers, rotations, _, _ = random_curved_params(K=4, d=3, seed=1)
    moments = weighted_moments(X_shifted, resp)
    frame = curved_moments(Passes.of(X_shifted, resp), moments, centers, rotations)
    u = local_coordinates(X_shifted, centers, rotations)
    n = resp.sum(0)[:, None]
    torch.testing.assert_close(frame.mean, torch.einsum("nk,nkd->kd", resp, u) / n)
    torch.testing.assert_close(frame.second, torch.einsum("nk,nki,nkj->kij", resp, u, u) / n[:, :, None])
    u1sq = u[..., 0].square()
    torch.testing.assert_close(frame.cubic, torch.einsum("nk,nk,nkd->kd", resp, u1sq, u) / n)
    torch.testing.assert_close(frame.quartic, (resp * u1sq.square()).sum(0) / n[:, 0])


def test_curved_updates_match_their_definitions(problem):
    X, X_shifted, _, resp = problem
    centers, rotations, _, curvatures = random_curved_params(K=4, d=3, seed=2)
    moments = weighted_moments(X_shifted, resp)
    frame = curved_moments(Passes.of(X_shifted, resp), moments, centers, rotations)
    n = resp.sum(0)
    # Eq. 4.8: C := f⁻¹(E_r[f(x)]).
    z = curved_map(X_shifted, centers, rotations, curvatures)
    mean_z = torch.einsum("nk,nkd->kd", resp, z) / n[:, None]
    expected_center = torch.stack(
        [curved_map_inverse(mean_z[k][None, None], centers[k:k + 1], rotations[k:k + 1], curvatures[k:k + 1])[0, 0]
         for k in range(4)]
    )
    torch.testing.assert_close(curved_center(frame, centers, rotations, curvatures), expected_center)
    # Eqs. 4.9–4.10: S = diag(E_r[f fᵀ]) (+ reg) or its eigenvalues.
    second_z = torch.einsum("nk,nki,nkj->kij", resp, z, z) / n[:, None, None]
    torch.testing.assert_close(
        curved_variances(frame, curvatures, 0.0, "diagonal"), torch.diagonal(second_z, dim1=-2, dim2=-1)
    )
    torch.testing.assert_close(
        curved_variances(frame, curvatures, 0.0, "eigen"), torch.linalg.eigvalsh(second_z).flip(-1)
    )


def test_curvature_update_maximises_the_objective(problem):
    _, X_shifted, _, resp = problem
    centers, rotations, variances, curvatures = random_curved_params(K=4, d=3, seed=3)
    moments = weighted_moments(X_shifted, resp)
    frame = curved_moments(Passes.of(X_shifted, resp), moments, centers, rotations)
    best = curved_curvatures(frame, curvatures, reg_covar=0.0)
    assert bool((best[:, 0] == 0).all())

    def objective(a):
        return (resp * curved_log_prob(X_shifted, centers, rotations, variances, a)).sum()

    a = best.clone().requires_grad_(True)
    gradient, = torch.autograd.grad(objective(a), a)
    torch.testing.assert_close(gradient[:, 1:], torch.zeros_like(gradient[:, 1:]), atol=1e-8, rtol=0)
    for perturbation in (0.05, -0.05):
        moved = best.clone()
        moved[:, 1:] += perturbation
        assert objective(moved) < objective(best)


def test_vanishing_denominator_keeps_previous_curvature():
    X_shifted = torch.zeros(10, 2, dtype=torch.float64)  # every u_1 = 0: Σ r u_1⁴ = 0 (0/0 in Eq. 4.13)
    resp = torch.ones(10, 1, dtype=torch.float64)
    rotations = torch.eye(2, dtype=torch.float64)[None]
    centers = torch.zeros(1, 2, dtype=torch.float64)
    previous = torch.tensor([[0.0, 0.7]], dtype=torch.float64)
    frame = curved_moments(Passes.of(X_shifted, resp), weighted_moments(X_shifted, resp), centers, rotations)
    torch.testing.assert_close(curved_curvatures(frame, previous, reg_covar=1e-6), previous)


def test_hard_memberships_are_weighted_one_hot():
    resp = torch.tensor([[0.2, 0.8], [0.6, 0.4], [0.5, 0.5]], dtype=torch.float64)
    labels, one_hot = hard_memberships(resp, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    assert labels.tolist() == [1, 0, 0]
    torch.testing.assert_close(one_hot, torch.tensor([[0, 1], [2, 0], [3, 0]], dtype=torch.float64))


@pytest.mark.parametrize("n_rows", [100, 2048, 5000, 33333])
def test_weighted_column_sums_equal_the_plain_product(n_rows):
    # Row-major and feature-major columns (the quadratic features' layout), with a remainder batch.
    generator = torch.Generator().manual_seed(n_rows)
    weights = torch.rand(16, n_rows, dtype=torch.float64, generator=generator)
    features = torch.randn(12, n_rows, dtype=torch.float64, generator=generator).T  # stride (1, n)
    for columns in (features[:, :10], features[:, :10].contiguous()):
        expected = weights @ columns
        # Summation order differs: bounded against the sums of the terms' magnitudes.
        scale = (weights.abs() @ columns.abs()).max()
        assert (blocks.weighted_column_sums(weights, columns) - expected).abs().max() <= 1e-12 * scale


def test_row_dots_equal_vecdot():
    generator = torch.Generator().manual_seed(0)
    a, b = (torch.randn(16, 3000, dtype=torch.float64, generator=generator) for _ in range(2))
    scale = (a.abs() * b.abs()).sum(dim=1).max()  # summation order differs
    assert (blocks.row_dots(a, b) - torch.linalg.vecdot(a, b)).abs().max() <= 1e-12 * scale


def test_block_buffer_is_reused_per_role_and_grows():
    like = torch.zeros(1, dtype=torch.float64)
    first = blocks.block_buffer(like, 4, 10, "test role")
    again = blocks.block_buffer(like, 4, 8, "test role")
    assert again.data_ptr() == first.data_ptr() and again.shape == (4, 8) and again.is_contiguous()
    other = blocks.block_buffer(like, 4, 8, "another test role")
    assert other.data_ptr() != first.data_ptr()
    grown = blocks.block_buffer(like, 4, 1000, "test role")
    assert grown.shape == (4, 1000) and grown.is_contiguous()
    assert blocks.block_buffer(like.float(), 4, 8, "test role").dtype == torch.float32


def test_the_incremental_curvature_update_is_bounded_as_the_batch_one():
    # Alg. 4's Eq. 5.10 on a component of one repeated point: its λ = Σ ψ u_1⁴ is at rounding level
    # (1e-60 here), so -γ/λ read 1e40. Bounded in units of the new regularised principal spread.
    from torchcgmm.kernels.curved import CurvedParameters
    from torchcgmm.kernels.em import MAX_BEND
    from torchcgmm.kernels.incremental import IncrementalState, incremental_step

    f64 = dict(dtype=torch.float64)
    params = CurvedParameters(torch.zeros(1, 2, **f64), torch.eye(2, **f64)[None], torch.full((1, 2), 1e-6, **f64),
                              torch.zeros(1, 2, **f64))
    state = IncrementalState(torch.tensor([10.0], **f64), torch.zeros(1, 2, 2, **f64),
                             torch.tensor([[0.0, 1e-20]], **f64), torch.tensor([1e-60], **f64))
    X = torch.zeros(3, 2, **f64)  # the point again: u = 0 adds nothing to γ or λ
    _, new, _ = incremental_step(X, torch.ones(3, **f64), torch.ones(1, **f64), params, state, reg_covar=1e-6)
    assert float(new.curvatures[0, 1]) == pytest.approx(-MAX_BEND / float(new.variances[0, 0]) ** 0.5)
    assert float(new.variances[0, 0]) == pytest.approx(1e-6)
