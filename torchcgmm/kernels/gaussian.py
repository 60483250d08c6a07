"""Flat Gaussian log-densities via Cholesky factors of the precisions (thesis Eq. 3.1).

The parametrisation is scikit-learn's: ``precisions_cholesky[k]`` is the upper-triangular ``P_k``
with ``P_k P_kᵀ = Σ_k⁻¹`` (full) or the vector ``1/σ_k`` (diag), so that the squared Mahalanobis
distance is ``‖(x - μ_k) P_k‖²``.
"""

from __future__ import annotations

import math

import torch

from .quadratic import quadratic_coefficients

ILL_DEFINED_COVARIANCE = (
    "Fitting the mixture model failed because some components have ill-defined empirical "
    "covariance (for instance caused by singleton or collapsed samples). Try to decrease the "
    "number of components, increase reg_covar, or scale the input data."
)


#: The covariance types whose covariances are (batches of) matrices; the others hold variances.
MATRIX_TYPES = ("full", "tied")


def expanded_precisions_cholesky(precisions_cholesky: torch.Tensor, covariance_type: str, n_components: int,
                                 n_features: int) -> tuple[torch.Tensor, str]:
    """Every component's own precision factor, ``(K, d, d)`` ("full") or ``(K, d)`` ("diag"), and
    which of the two: a ``"tied"`` factor ``(d, d)`` and ``"spherical"`` ones ``(K,)`` broadcast
    (views, no copy)."""
    if covariance_type == "tied":
        return precisions_cholesky.expand(n_components, n_features, n_features), "full"
    if covariance_type == "spherical":
        return precisions_cholesky[:, None].expand(n_components, n_features), "diag"
    return precisions_cholesky, covariance_type


def precisions_cholesky_from_covariances(covariances: torch.Tensor, covariance_type: str = "full"):
    """Cholesky factors of the precision matrices.

    Parameters
    ----------
    covariances : torch.Tensor of shape (K, d, d) "full", (d, d) "tied", (K, d) "diag" or (K,) "spherical"
    covariance_type : {"full", "tied", "diag", "spherical"}

    Returns
    -------
    torch.Tensor of the same shape (upper triangular matrices, or ``1/√σ²``)

    Raises
    ------
    ValueError
        When a covariance is not positive definite, with the fix (increase ``reg_covar``...).
    """
    if covariance_type not in MATRIX_TYPES:
        if bool((covariances <= 0).any()):
            raise ValueError(ILL_DEFINED_COVARIANCE)
        return covariances.rsqrt()
    cov_cholesky, info = torch.linalg.cholesky_ex(covariances)
    if bool((info != 0).any()):
        raise ValueError(ILL_DEFINED_COVARIANCE)
    identity = torch.eye(covariances.shape[-1], dtype=covariances.dtype, device=covariances.device)
    inverse_cholesky = torch.linalg.solve_triangular(
        cov_cholesky, identity.expand_as(cov_cholesky), upper=False
    )
    return inverse_cholesky.mT


def precisions_cholesky_from_precisions(precisions: torch.Tensor, covariance_type: str = "full"):
    """Cholesky factors ``P`` (upper, ``P Pᵀ = Λ``) of given precision matrices.

    Parameters
    ----------
    precisions : torch.Tensor of shape (K, d, d) "full", (d, d) "tied", (K, d) "diag" or (K,) "spherical"

    Returns
    -------
    torch.Tensor of the same shape
    """
    if covariance_type not in MATRIX_TYPES:
        return precisions.sqrt()
    # The upper factor, as the M-step's (and scikit-learn's since #26415): with J the exchange matrix,
    # J Λ J = L Lᵀ (L lower) gives Λ = (J L J)(J L J)ᵀ and J L J is upper triangular.
    flipped = precisions.flip(-2, -1)
    cholesky, info = torch.linalg.cholesky_ex(flipped)
    if bool((info != 0).any()):
        raise ValueError(f"'{covariance_type} precision' should be symmetric, positive-definite: precisions_init must "
                         "be symmetric positive-definite matrices.")
    return cholesky.flip(-2, -1)


def covariances_from_precisions_cholesky(precisions_cholesky: torch.Tensor, covariance_type: str):
    """Covariances ``Σ = (P Pᵀ)⁻¹`` from precision Cholesky factors.

    Parameters
    ----------
    precisions_cholesky : torch.Tensor of shape (K, d, d), (d, d), (K, d) or (K,) (see
        :func:`precisions_cholesky_from_covariances`)

    Returns
    -------
    torch.Tensor of the same shape
    """
    if covariance_type not in MATRIX_TYPES:
        return precisions_cholesky.square().reciprocal()
    return torch.linalg.inv(precisions_cholesky @ precisions_cholesky.mT)


def gaussian_log_prob(
    X: torch.Tensor,
    means: torch.Tensor,
    precisions_cholesky: torch.Tensor,
    covariance_type: str = "full",
    features: torch.Tensor | None = None,
    shift: torch.Tensor | None = None,
) -> torch.Tensor:
    """Log-density ``log N(x_n | μ_k, Σ_k)`` of every sample under every component (Eq. 3.1).

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    means : torch.Tensor of shape (K, d)
    precisions_cholesky : torch.Tensor of shape (K, d, d) "full", (d, d) "tied", (K, d) "diag" or (K,) "spherical"
    covariance_type : {"full", "tied", "diag", "spherical"}
    features : torch.Tensor of shape (N, d + d(d+1)/2), optional
        ``quadratic_features(X - shift)``: the full-covariance Mahalanobis distances then come
        from one GEMM with an ``(N, K)`` output (see :mod:`torchcgmm.kernels.quadratic`).
    shift : torch.Tensor of shape (d,), optional

    Returns
    -------
    torch.Tensor of shape (N, K)
    """
    n_samples, n_features = X.shape
    n_components = means.shape[0]
    precisions_cholesky, covariance_type = expanded_precisions_cholesky(precisions_cholesky, covariance_type,
                                                                         n_components, n_features)
    if covariance_type == "diag":
        precisions = precisions_cholesky.square()
        log_det = precisions_cholesky.log().sum(dim=1)
        # scikit-learn's expansion, kept for identical round-off.
        mahalanobis = (
            (means.square() * precisions).sum(dim=1)
            - 2.0 * (X @ (means * precisions).T)
            + X.square() @ precisions.T
        )
    elif features is not None:
        log_det = torch.diagonal(precisions_cholesky, dim1=-2, dim2=-1).log().sum(dim=1)
        precisions = precisions_cholesky @ precisions_cholesky.mT
        constant = log_det - 0.5 * n_features * math.log(2.0 * math.pi)
        # -½ max(q, 0) + constant with q = wᵀ T(x) + o (quadratic_forms), as one GEMM that scales
        # and offsets its own output, then min(·, constant): no pass over (N, K) for each term.
        weights, offsets = quadratic_coefficients(precisions, means - shift)
        log_prob = torch.addmm((constant - 0.5 * offsets)[:, None], weights.T, features.T, alpha=-0.5)
        return torch.minimum(log_prob, constant[:, None], out=log_prob).T
    else:
        log_det = torch.diagonal(precisions_cholesky, dim1=-2, dim2=-1).log().sum(dim=1)
        # y_nk = x_n P_k - μ_k P_k for all k in one GEMM: (N, d) @ (d, K*d).
        stacked = precisions_cholesky.permute(1, 0, 2).reshape(n_features, n_components * n_features)
        offsets = torch.einsum("ki,kij->kj", means, precisions_cholesky).reshape(-1)
        y = torch.addmm(-offsets, X, stacked).reshape(n_samples, n_components, n_features)
        mahalanobis = torch.einsum("nkd,nkd->nk", y, y)
    return -0.5 * (n_features * math.log(2.0 * math.pi) + mahalanobis) + log_det
