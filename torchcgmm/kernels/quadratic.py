"""Quadratic sufficient-statistic features ``T(x) = [x, vech(x xᵀ)]``.

The Gaussian is an exponential family with sufficient statistics ``x`` and ``x xᵀ``. With the
features ``T(X) (N, d + d(d+1)/2)`` computed once per fit (about a common shift):

- every quadratic form ``(x - c_k)ᵀ M_k (x - c_k)`` for all samples and components is one GEMM
  ``T(X) @ W (N, K)`` (the E-step, Eq. 3.1 / 3.8), and
- every weighted moment ``Σ_i r_ik x_i``, ``Σ_i r_ik x_i x_iᵀ`` is one GEMM ``rᵀ T(X)`` (the M-step,
  Eqs. 4.14–4.15),

with nothing of size ``(N, K, d)`` and about half the flops of the direct form. The expansion
trades a little round-off (relative error ≈ ε·‖x - c‖²/σ²: harmless in float64 with the data
centred, ~1e-6 in float32) for that speed; the direct kernels remain the reference.
"""

from __future__ import annotations

import torch


def _upper_indices(n_features: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.triu_indices(n_features, n_features, device=device).unbind(0)


def n_quadratic(n_features: int) -> int:
    """Number of distinct products ``x_i x_j, i ≤ j``: ``d (d + 1) / 2``."""
    return n_features * (n_features + 1) // 2


def quadratic_features(X_shifted: torch.Tensor) -> torch.Tensor:
    """Sufficient-statistic features ``[x, vech(x xᵀ)]`` of every sample.

    Parameters
    ----------
    X_shifted : torch.Tensor of shape (N, d)
        The data about a common shift.

    Returns
    -------
    torch.Tensor of shape (N, d + d(d+1)/2)
        Columns ``d:`` hold ``x_i x_j`` for ``i ≤ j`` in row-major upper-triangular order. Stored
        feature-major (each column contiguous, a transposed view), which makes the M-step's
        ``rᵀ T(X)`` faster and the E-step's ``T(X) W`` no slower (docs/design_measurements.md).
    """
    rows, cols = _upper_indices(X_shifted.shape[1], X_shifted.device)
    columns = X_shifted.T
    return torch.cat([columns, columns[rows] * columns[cols]], dim=0).T


def pack_symmetric(matrices: torch.Tensor) -> torch.Tensor:
    """Coefficients ``w`` with ``vech(x xᵀ) · w = xᵀ M x`` (off-diagonal entries doubled).

    Parameters
    ----------
    matrices : torch.Tensor of shape (K, d, d), symmetric

    Returns
    -------
    torch.Tensor of shape (K, d(d+1)/2)
    """
    rows, cols = _upper_indices(matrices.shape[-1], matrices.device)
    factor = torch.where(rows == cols, 1.0, 2.0).to(matrices.dtype)
    return matrices[:, rows, cols] * factor


def unpack_symmetric(packed: torch.Tensor, n_features: int) -> torch.Tensor:
    """Symmetric matrices from their upper triangles (no doubling; the inverse of ``vech``).

    Parameters
    ----------
    packed : torch.Tensor of shape (K, d(d+1)/2)
    n_features : int

    Returns
    -------
    torch.Tensor of shape (K, d, d)
    """
    rows, cols = _upper_indices(n_features, packed.device)
    out = packed.new_zeros(packed.shape[0], n_features, n_features)
    out[:, rows, cols] = packed
    out[:, cols, rows] = packed
    return out


def quadratic_coefficients(matrices: torch.Tensor, centers_shifted: torch.Tensor):
    """GEMM coefficients of ``q_k(x) = (x - c_k)ᵀ M_k (x - c_k)`` on the features.

    Parameters
    ----------
    matrices : torch.Tensor of shape (K, d, d), symmetric
    centers_shifted : torch.Tensor of shape (K, d)
        Centres relative to the shift of the features.

    Returns
    -------
    weights : torch.Tensor of shape (d + d(d+1)/2, K)
    offsets : torch.Tensor of shape (K,)
        So that ``q = T(X) @ weights + offsets``.
    """
    linear = torch.einsum("kij,kj->ki", matrices, centers_shifted)
    weights = torch.cat([-2.0 * linear, pack_symmetric(matrices)], dim=1).T
    offsets = (linear * centers_shifted).sum(dim=1)
    return weights, offsets


def quadratic_forms(features: torch.Tensor, matrices: torch.Tensor, centers_shifted: torch.Tensor) -> torch.Tensor:
    """``(x_n - c_k)ᵀ M_k (x_n - c_k)`` for all samples and components, clamped at 0.

    Parameters
    ----------
    features : torch.Tensor of shape (N, d + d(d+1)/2)
        ``quadratic_features(X - shift)``.
    matrices : torch.Tensor of shape (K, d, d), positive semi-definite
    centers_shifted : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (N, K)
        A view of component-major ``(K, N)`` memory: the GEMM is fastest that way round, and
        reductions over components and the M-step's ``respᵀ T(X)`` then read contiguous rows.
    """
    weights, offsets = quadratic_coefficients(matrices, centers_shifted)
    forms = weights.T @ features.T
    return forms.add_(offsets[:, None]).clamp_min_(0.0).T


def use_quadratic_features(n_features: int, n_components: int) -> bool:
    """Whether the feature path beats the direct ``(N, K, d)`` path in memory.

    The features take ``N (d + d(d+1)/2)`` numbers once; the direct path ``N K d`` per step.
    """
    return n_quadratic(n_features) <= 4 * n_components * n_features
