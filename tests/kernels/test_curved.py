"""The curved map, its inverse and the curved density (Eqs. 3.6–3.16, 3.8)."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from tests.conftest import random_curved_params
from torchcgmm.kernels import (
    bend,
    curved_log_prob,
    curved_map,
    curved_map_inverse,
    curved_mean_and_covariance,
    quadratic_features,
    unbend,
)
from torchcgmm.kernels.curved import (
    curved_log_prob_expanded,
    curved_log_prob_local,
    local_coordinate_map,
    local_coordinates,
    mapped_local_coordinates,
)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), d=st.integers(1, 6), curvature=st.floats(0.0, 5.0))
def test_inverse_of_curved_map_is_identity(seed, d, curvature):
    centers, rotations, _, curvatures = random_curved_params(K=4, d=d, seed=seed, curvature=curvature)
    X = torch.randn(50, d, generator=torch.Generator().manual_seed(seed), dtype=torch.float64) * 4
    Z = curved_map(X, centers, rotations, curvatures)
    assert Z.shape == (50, 4, d)
    back = curved_map_inverse(Z, centers, rotations, curvatures)
    torch.testing.assert_close(back, X[:, None, :].expand_as(back), rtol=1e-10, atol=1e-9)


def test_bend_moves_only_the_non_principal_coordinates():
    u = torch.tensor([[[2.0, 1.0, -1.0]]], dtype=torch.float64)
    a = torch.tensor([[0.0, 0.5, -0.25]], dtype=torch.float64)
    torch.testing.assert_close(bend(u, a), torch.tensor([[[2.0, 3.0, -2.0]]], dtype=torch.float64))
    torch.testing.assert_close(unbend(bend(u, a), a), u)


def test_curved_map_is_volume_preserving():
    centers, rotations, _, curvatures = random_curved_params(K=1, d=3, seed=3, curvature=2.0)
    x = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)
    jacobian = torch.autograd.functional.jacobian(
        lambda v: curved_map(v[None], centers, rotations, curvatures)[0, 0], x
    )
    assert torch.linalg.det(jacobian).abs().item() == pytest.approx(1.0, abs=1e-12)


def test_zero_curvature_is_exactly_the_flat_gaussian():
    centers, rotations, variances, curvatures = random_curved_params(K=3, d=4, seed=1)
    curvatures.zero_()
    X = torch.randn(200, 4, dtype=torch.float64) * 3
    ours = curved_log_prob(X, centers, rotations, variances, curvatures)
    for k in range(3):
        covariance = rotations[k].T @ torch.diag(variances[k]) @ rotations[k]
        expected = multivariate_normal(centers[k].numpy(), covariance.numpy()).logpdf(X.numpy())
        np.testing.assert_allclose(ours[:, k].numpy(), expected, rtol=1e-12, atol=1e-10)


def test_curved_density_integrates_to_one_in_2d():
    # A strongly bent component (at 6σ along its axis the curve is 32 units off it); trapezoidal
    # rule on a 2401² grid over [-40, 40]². Tolerance 1e-5 covers the grid error; the mass
    # outside the box is below 1e-8.
    centers = torch.tensor([[0.5, -0.3]], dtype=torch.float64)
    angle = 0.4
    rotations = torch.tensor([[[math.cos(angle), math.sin(angle)], [-math.sin(angle), math.cos(angle)]]],
                             dtype=torch.float64)
    variances = torch.tensor([[1.0, 0.05]], dtype=torch.float64)
    curvatures = torch.tensor([[0.0, 0.9]], dtype=torch.float64)
    grid = torch.linspace(-40, 40, 2401, dtype=torch.float64)
    xx, yy = torch.meshgrid(grid, grid, indexing="ij")
    X = torch.stack([xx.reshape(-1), yy.reshape(-1)], dim=1)
    density = curved_log_prob(X, centers, rotations, variances, curvatures)[:, 0].exp().reshape(2401, 2401)
    mass = torch.trapezoid(torch.trapezoid(density, grid, dim=1), grid).item()
    assert mass == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("curvature", [0.0, 0.5, 3.0])
def test_expanded_density_equals_direct(curvature):
    centers, rotations, variances, curvatures = random_curved_params(K=5, d=3, seed=7, curvature=curvature)
    X = torch.randn(300, 3, dtype=torch.float64) * 3 + 1.0
    shift = X.mean(dim=0)
    direct = curved_log_prob(X, centers, rotations, variances, curvatures)
    expanded = curved_log_prob_expanded(
        X, centers, rotations, variances, curvatures, quadratic_features(X - shift), shift
    )
    torch.testing.assert_close(expanded, direct, rtol=1e-9, atol=1e-8)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_expanded_coefficients_are_the_same_on_the_host_and_in_torch(dtype):
    # CPU tensors that record no gradient take NumPy (its dispatch is cheaper); the rest torch.
    from torchcgmm.kernels.curved import expanded_coefficients

    params = [value.to(dtype) for value in random_curved_params(K=4, d=3, seed=3, curvature=0.5)]
    shift = torch.tensor([0.3, -1.0, 2.0], dtype=dtype)
    host = expanded_coefficients(*params, shift)
    tracked = [value.clone().requires_grad_(True) for value in params]
    in_torch = expanded_coefficients(*tracked, shift)
    assert all(value.requires_grad for value in in_torch) and not any(value.requires_grad for value in host)
    for name, value, oracle in zip(host._fields, host, in_torch):
        assert value.dtype == dtype and value.shape == oracle.shape, name
        # The same operations in two libraries (BLAS or not for the 3 × 3 products, sums in their
        # own order): measured at most 1.5 ε times each tensor's largest entry apart (seeds 0-4,
        # both dtypes; entries of order 1e-5-40); 32 ε leaves 20 times that.
        scale = float(oracle.detach().abs().max())
        torch.testing.assert_close(value, oracle.detach(), rtol=0, atol=32 * torch.finfo(dtype).eps * scale, msg=name)


@pytest.mark.parametrize("curvature", [0.0, 3.0])
def test_the_density_from_local_coordinates_equals_direct(curvature):
    centers, rotations, variances, curvatures = random_curved_params(K=5, d=3, seed=8, curvature=curvature)
    X = torch.randn(300, 3, dtype=torch.float64) * 3 + 1.0
    direct = curved_log_prob(X, centers, rotations, variances, curvatures)
    local = curved_log_prob_local(local_coordinates(X, centers, rotations), variances, curvatures)
    # Two routes (whitened before or after the bend) of a few roundings on values up to ~1e3.
    torch.testing.assert_close(local, direct, rtol=1e-10, atol=1e-10)


def test_local_coordinates_and_density_of_ndarrays_are_the_tensors():
    # partial_fit's one-sample batches at fixed frames run on the host: the map's product in
    # NumPy's BLAS (another summation order than torch's addmm may be taken elsewhere) and the
    # density's elementwise terms without torch's fused multiply-add. Measured over seeds 0-4:
    # coordinates (up to 19) equal, log densities (up to 6.3e4) 4.2e-16 apart at most, relative;
    # rtol 1e-12 leaves 2,400x (and a 4-term product summed in another order stays within 1e-15).
    centers, rotations, variances, curvatures = random_curved_params(K=5, d=4, seed=2, curvature=2.0)
    X = torch.randn(7, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 3
    coordinate_map = local_coordinate_map(centers, rotations)
    u = mapped_local_coordinates(X, coordinate_map)
    host_map = type(coordinate_map)(*(value.numpy() for value in coordinate_map))
    u_host = mapped_local_coordinates(X.numpy(), host_map)
    assert isinstance(u_host, np.ndarray) and u_host.shape == (7, 5, 4)
    np.testing.assert_allclose(u_host, u.numpy(), rtol=1e-12, atol=1e-12)
    density = curved_log_prob_local(u_host, variances.numpy(), curvatures.numpy())
    assert isinstance(density, np.ndarray)
    # The density's roundings are absolute in its largest terms (Mahalanobis sums up to 2e3, an ulp
    # 4.5e-13), so the smallest densities (2.5 here) get atol 1e-10 besides: about 50x a few ulps.
    np.testing.assert_allclose(density, curved_log_prob_local(u, variances, curvatures).numpy(), rtol=1e-12,
                               atol=1e-10)


@pytest.mark.parametrize("scale", [1e-100, 1e150])
def test_expanded_density_does_not_depend_on_the_units(scale):
    # In units × 1e150 a direct u_1⁴ Σ a²/s would be 1e600 · 1e-600: whitened, nothing leaves float64.
    centers, rotations, variances, curvatures = random_curved_params(K=5, d=3, seed=7, curvature=0.5)
    X = torch.randn(300, 3, dtype=torch.float64) * 3 + 1.0
    reference = curved_log_prob(X, centers, rotations, variances, curvatures)
    Y, shift = X * scale, X.mean(dim=0) * scale
    expanded = curved_log_prob_expanded(Y, centers * scale, rotations, variances * scale ** 2, curvatures / scale,
                                        quadratic_features(Y - shift), shift)
    torch.testing.assert_close(expanded + 3 * math.log(scale), reference, rtol=1e-9, atol=1e-8)


def test_density_follows_input_dtype_and_device(device):
    centers, rotations, variances, curvatures = (
        t.to(device=device, dtype=torch.float32) for t in random_curved_params(K=2, d=3, seed=2)
    )
    X = torch.randn(10, 3, device=device)
    out = curved_log_prob(X, centers, rotations, variances, curvatures)
    assert out.dtype == torch.float32 and out.device.type == device.type
    assert bool(torch.isfinite(out).all())


@pytest.mark.parametrize("d", [2, 3])
def test_the_mean_and_covariance_are_the_moments_of_the_curved_gaussian(d):
    # Oracle: Gauss-Hermite quadrature over z ~ N(0, diag(s)), exact here because x = f⁻¹(z) is a
    # polynomial of degree 2 in z (its covariance one of degree 4; 4 nodes integrate degree 7).
    centers, rotations, variances, curvatures = random_curved_params(K=3, d=d, seed=d)
    curvatures = curvatures * 3.0  # strongly bent: the bend adds E[u] = -a s_1 and 2 s_1² a aᵀ
    nodes, node_weights = np.polynomial.hermite_e.hermegauss(4)
    node_weights = node_weights / node_weights.sum()
    grid = np.stack(np.meshgrid(*[nodes] * d, indexing="ij"), axis=-1).reshape(-1, d)
    grid_weights = np.prod(np.stack(np.meshgrid(*[node_weights] * d, indexing="ij"), axis=-1).reshape(-1, d), axis=1)
    means, covariances = curved_mean_and_covariance(centers, rotations, variances, curvatures)
    for k in range(3):
        z = torch.as_tensor(grid) * variances[k].sqrt()
        x = curved_map_inverse(z[:, None], centers[k:k + 1], rotations[k:k + 1], curvatures[k:k + 1])[:, 0].numpy()
        mean = grid_weights @ x
        covariance = (grid_weights[:, None] * (x - mean)).T @ (x - mean)
        np.testing.assert_allclose(means[k].numpy(), mean, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(covariances[k].numpy(), covariance, rtol=1e-10, atol=1e-12)
    assert float((means - centers).abs().max()) > 1e-2  # the bend really moves the mean
