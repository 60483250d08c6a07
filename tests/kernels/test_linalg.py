"""Eigen-decomposition with order and sign continuity (docs/concepts.md, "Estimation")."""

import torch

from torchcgmm.kernels import align_signs, continuous_rotations, match_axes, sorted_eigh


def _covariances(seed=0, K=4, d=3):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(K, d, d, generator=g, dtype=torch.float64)
    return A @ A.mT + 0.1 * torch.eye(d, dtype=torch.float64)


def test_sorted_eigh_reconstructs_and_orders():
    covariances = _covariances()
    eigenvalues, rotations = sorted_eigh(covariances)
    assert bool((eigenvalues[:, :-1] >= eigenvalues[:, 1:]).all())
    torch.testing.assert_close(rotations.mT @ torch.diag_embed(eigenvalues) @ rotations, covariances)
    torch.testing.assert_close(rotations @ rotations.mT, torch.eye(3, dtype=torch.float64).expand(4, 3, 3))
    largest = rotations.abs().argmax(dim=-1, keepdim=True)
    assert bool((torch.gather(rotations, -1, largest) > 0).all())


def test_align_signs_follows_the_previous_rows():
    _, rotations = sorted_eigh(_covariances())
    previous = rotations * torch.tensor([-1.0, 1.0, -1.0], dtype=torch.float64)[None, :, None]
    torch.testing.assert_close(align_signs(rotations, previous), previous)


def test_match_axes_undoes_a_permutation_and_sign_flips():
    eigenvalues, rotations = sorted_eigh(_covariances(1))
    permutation = torch.tensor([2, 0, 1])
    shuffled = -rotations[:, permutation]
    matched, values = match_axes(shuffled, rotations, eigenvalues[:, permutation])
    torch.testing.assert_close(matched, rotations)
    torch.testing.assert_close(values, eigenvalues)


def test_order_continuity_keeps_the_curved_axis_when_eigenvalues_cross():
    # The previous frame's principal axis is x; the new covariance is larger along y (a strongly
    # bent cluster): the principal row must stay x, with its eigenvalue.
    previous = torch.eye(2, dtype=torch.float64)[None]
    covariance = torch.diag(torch.tensor([1.44, 1.49], dtype=torch.float64))[None]
    values, rotations = continuous_rotations(covariance, previous)
    torch.testing.assert_close(rotations, previous)
    torch.testing.assert_close(values, torch.tensor([[1.44, 1.49]], dtype=torch.float64))
    values, rotations = continuous_rotations(covariance, previous, match=False)
    assert values[0, 0] > values[0, 1]


def test_keep_mask_returns_previous_rotation():
    covariances = _covariances(2, K=2)
    previous = torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    _, rotations = continuous_rotations(covariances, previous, keep=torch.tensor([True, False]))
    torch.testing.assert_close(rotations[0], previous[0])
    assert not torch.allclose(rotations[1], previous[1])
