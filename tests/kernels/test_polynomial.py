"""The batched cubic roots (kernels/polynomial.py) against numpy.roots."""

import numpy as np
import pytest
import torch

from torchcgmm.kernels.polynomial import cubic_outer_roots, cubic_real_roots


def _random_cubics(n=400, seed=0):
    """Cubics with one and with three real roots, coefficients over six orders of magnitude."""
    rng = np.random.default_rng(seed)
    roots = rng.normal(size=(n, 3)) * np.exp(rng.uniform(-3, 3, size=(n, 1)))
    three = np.stack([np.poly(r) for r in roots[: n // 2]])  # three distinct real roots
    complex_pair = roots[n // 2:, 1] + 1j * np.abs(roots[n // 2:, 2])
    one = np.stack([np.real(np.poly([r, z, np.conj(z)])) for r, z in zip(roots[n // 2:, 0], complex_pair)])
    leading = np.exp(rng.uniform(-2, 2, size=(n, 1)))
    return np.concatenate([three, one]) * leading


def _real_roots(coefficients):
    found = np.roots(coefficients)
    return np.sort(found[np.abs(found.imag) <= 1e-9 * (1 + np.abs(found))].real)


def test_every_real_root_is_among_the_candidates():
    cubics = _random_cubics()
    candidates = cubic_real_roots(*torch.as_tensor(cubics.T)).numpy()
    for coefficients, found in zip(cubics, candidates):
        for root in _real_roots(coefficients):
            assert np.min(np.abs(found - root)) <= 1e-9 * (1 + abs(root))


def test_the_outer_roots_are_the_largest_and_the_smallest_real_root():
    cubics = _random_cubics(seed=1)
    largest, smallest = cubic_outer_roots(*torch.as_tensor(cubics.T)).numpy()
    for coefficients, high, low in zip(cubics, largest, smallest):
        roots = _real_roots(coefficients)
        assert high == pytest.approx(roots[-1], rel=1e-9, abs=1e-9)
        assert low == pytest.approx(roots[0], rel=1e-9, abs=1e-9)


def test_the_outer_roots_broadcast_coefficients_constant_along_a_batch_axis():
    c3, c2 = torch.tensor([1.0, 2.0], dtype=torch.float64), torch.tensor([0.5, -1.0], dtype=torch.float64)
    c1 = torch.randn(7, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    c0 = torch.randn(7, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    roots = cubic_outer_roots(c3, c2, c1, c0)
    assert roots.shape == (2, 7, 2)
    value = ((c3 * roots + c2) * roots + c1) * roots + c0
    assert value.abs().max().item() < 1e-10


def test_one_real_root_is_accurate_before_polishing():
    # x³ + p x + q with q ≫ p: Cardano's two cube roots nearly cancel unless the second comes from
    # uv = -p/3 (with two independent cube roots the residual was 5e-6 relative).
    p = torch.tensor([1e-3, 1e-6, 1.0, 1e-9], dtype=torch.float64)
    q = torch.tensor([1e3, 1e6, 1e8, 1.0], dtype=torch.float64)
    one, zero = torch.ones_like(p), torch.zeros_like(p)
    for roots in (cubic_real_roots(one, zero, p, q, polish=0)[:, 0], cubic_outer_roots(one, zero, p, q, polish=0)[0]):
        residual = (roots ** 3 + p * roots + q).abs() / (roots.abs() ** 3 + (p * roots).abs() + q.abs())
        assert residual.max().item() < 1e-14


def test_a_negligible_cubic_term_falls_back_to_the_linear_root():
    c3 = torch.tensor([0.0, 1e-300], dtype=torch.float64)
    c1, c0 = torch.tensor([2.0, 4.0], dtype=torch.float64), torch.tensor([-1.0, 2.0], dtype=torch.float64)
    expected = torch.tensor([0.5, -0.5], dtype=torch.float64)
    for roots in (cubic_real_roots(c3, torch.zeros_like(c3), c1, c0).T, cubic_outer_roots(c3, torch.zeros_like(c3), c1, c0)):
        torch.testing.assert_close(roots, expected.expand_as(roots))
