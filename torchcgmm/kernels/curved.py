"""The curved map, its inverse and the curved log-density (thesis Eqs. 3.3–3.8, 3.12–3.16).

Conventions (docs/concepts.md, "Conventions"): component ``k`` has centre ``C_k (d,)``, rotation ``R_k (d, d)`` whose
**rows** are its axes (row 0 the principal one), variances ``s_k (d,)`` (the diagonal of S_k) and
curvatures ``a_k (d,)`` with ``a_k[0] = 0``.

- local coordinates  ``u = R_k (x - C_k)``                     (Eq. 3.3)
- bend               ``A(u) = u + a ⊙ u_1²``                   (Eqs. 3.6, 3.12)
- unbend             ``A⁻¹(z) = z - a ⊙ z_1²``                 (Eqs. 3.15–3.16)
- curved map         ``f(x) = A(R(x - C))``, ``f⁻¹(z) = Rᵀ A⁻¹(z) + C``   (Eqs. 3.7, 3.11)
- density            ``log N_c(x) = -½ Σ_j z_j²/s_j - ½ Σ_j log s_j - (d/2) log 2π``  (Eq. 3.8)

``f`` is volume preserving (its Jacobian is ``R`` times a unit lower-triangular matrix), so
``N_c`` integrates to one with no correction term; with ``a = 0`` it is exactly
``N(x | C, Rᵀ diag(s) R)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from .blocks import block_buffer


class CurvedParameters(NamedTuple):
    """The per-component parameters of a curved mixture (all with leading dimension ``K``).

    Attributes
    ----------
    centers : (K, d)        C_k (relative to whatever shift the caller works about)
    rotations : (K, d, d)   R_k, rows are the axes, row 0 the principal (curved) one
    variances : (K, d)      diag(S_k)
    curvatures : (K, d)     a_k, column 0 is 0
    """

    centers: torch.Tensor
    rotations: torch.Tensor
    variances: torch.Tensor
    curvatures: torch.Tensor

    def in_units(self, unit: float) -> "CurvedParameters":
        """The same curved Gaussians for data measured in units of ``unit`` (``y = x / unit``):
        ``C / unit``, ``R``, ``s / unit²``, ``a · unit`` (an exact change of units)."""
        return CurvedParameters(self.centers / unit, self.rotations, self.variances / unit ** 2, self.curvatures * unit)


class LocalCoordinateMap(NamedTuple):
    """The affine map ``x ↦ (R_k (x - C_k))_k`` of :func:`local_coordinates`, for frames that stay
    fixed over many calls (``partial_fit`` between frame searches).

    Attributes
    ----------
    weight : (d, K d)   the rows of every ``R_k``, transposed
    offset : (K d,)     ``-R_k C_k``
    """

    weight: torch.Tensor
    offset: torch.Tensor


def local_coordinate_map(centers: torch.Tensor, rotations: torch.Tensor) -> LocalCoordinateMap:
    """:class:`LocalCoordinateMap` of frames ``centers (K, d)``, ``rotations (K, d, d)`` (rows are the axes)."""
    n_components, n_features, _ = rotations.shape
    projected_centers = torch.einsum("kij,kj->ki", rotations, centers).reshape(-1)
    return LocalCoordinateMap(rotations.reshape(n_components * n_features, n_features).T, -projected_centers)


def mapped_local_coordinates(X: torch.Tensor, coordinate_map: LocalCoordinateMap) -> torch.Tensor:
    """:func:`local_coordinates` by a :class:`LocalCoordinateMap`: ``(N, d) -> (N, K, d)``.

    NumPy rows with a map of ndarrays give an ndarray (``partial_fit``'s one-sample batches on the
    host, where torch's dispatch costs more than the product)."""
    if isinstance(X, np.ndarray):
        return (X @ coordinate_map.weight + coordinate_map.offset).reshape(X.shape[0], -1, X.shape[1])
    u = torch.addmm(coordinate_map.offset, X, coordinate_map.weight)  # one GEMM for all components
    return u.view(X.shape[0], -1, X.shape[1])


def local_coordinates(X: torch.Tensor, centers: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
    """Rotated coordinates ``u_nk = R_k (x_n - C_k)`` of every sample in every component frame.

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    centers : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
        Rows are the axes.

    Returns
    -------
    torch.Tensor of shape (N, K, d)
    """
    return mapped_local_coordinates(X, local_coordinate_map(centers, rotations))


def bend(u: torch.Tensor, curvatures: torch.Tensor) -> torch.Tensor:
    """The non-linear transfer ``A(u) = u + a ⊙ u_1²`` (Eq. 3.6).

    Parameters
    ----------
    u : torch.Tensor of shape (..., K, d)
    curvatures : torch.Tensor of shape (K, d)
        Column 0 is zero, so the first coordinate is left unchanged.

    Returns
    -------
    torch.Tensor of shape (..., K, d)
    """
    return torch.addcmul(u, curvatures, u[..., :1].square())


def unbend(z: torch.Tensor, curvatures: torch.Tensor) -> torch.Tensor:
    """The inverse transfer ``A⁻¹(z) = z - a ⊙ z_1²`` (Eq. 3.16).

    Parameters
    ----------
    z : torch.Tensor of shape (..., K, d)
    curvatures : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (..., K, d)
    """
    return torch.addcmul(z, curvatures, z[..., :1].square(), value=-1.0)


def curved_map(
    X: torch.Tensor, centers: torch.Tensor, rotations: torch.Tensor, curvatures: torch.Tensor
) -> torch.Tensor:
    """The auxiliary function ``f_k(x) = A_k(R_k(x - C_k))`` for all samples and components (Eq. 3.7).

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    centers : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    curvatures : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (N, K, d)
        The points in each component's curved space.
    """
    return bend(local_coordinates(X, centers, rotations), curvatures)


def curved_map_inverse(
    Z: torch.Tensor, centers: torch.Tensor, rotations: torch.Tensor, curvatures: torch.Tensor
) -> torch.Tensor:
    """The inverse ``f_k⁻¹(z) = R_kᵀ A_k⁻¹(z) + C_k`` (Eq. 3.11, with 3.16).

    Parameters
    ----------
    Z : torch.Tensor of shape (..., K, d)
        Points in each component's curved space.
    centers : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    curvatures : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (..., K, d)
        The points in the original space.
    """
    y = unbend(Z, curvatures)
    return torch.einsum("...ki,kij->...kj", y, rotations) + centers


def curved_mean_and_covariance(
    centers: torch.Tensor, rotations: torch.Tensor, variances: torch.Tensor, curvatures: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each curved component's exact mean and covariance (the moment-matched Gaussian).

    With ``z ~ N(0, diag(s))`` and ``u = A⁻¹(z) = z - a z_1²`` (Eq. 3.16), ``E[u] = -a s_1`` and
    ``Cov(u) = diag(s) + 2 s_1² a aᵀ`` (``E[z_1⁴] = 3 s_1²``, odd moments vanish); ``x = Rᵀ u + C``.

    Parameters
    ----------
    centers : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    variances : torch.Tensor of shape (K, d)
    curvatures : torch.Tensor of shape (K, d)

    Returns
    -------
    means : torch.Tensor of shape (K, d)
    covariances : torch.Tensor of shape (K, d, d)
    """
    first = variances[:, :1]
    local_mean = -curvatures * first
    local_covariance = torch.diag_embed(variances) + 2.0 * first[..., None] ** 2 * curvatures[:, :, None] * curvatures[:, None, :]
    means = centers + torch.einsum("kji,kj->ki", rotations, local_mean)
    covariances = rotations.mT @ local_covariance @ rotations
    return means, 0.5 * (covariances + covariances.mT)


def curved_log_prob(
    X: torch.Tensor,
    centers: torch.Tensor,
    rotations: torch.Tensor,
    variances: torch.Tensor,
    curvatures: torch.Tensor,
    features: torch.Tensor | None = None,
    shift: torch.Tensor | None = None,
) -> torch.Tensor:
    """Log-density ``log N_c(x_n | θ_k)`` of every sample under every curved component (Eq. 3.8).

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    centers : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    variances : torch.Tensor of shape (K, d)
        The diagonal of S_k; strictly positive.
    curvatures : torch.Tensor of shape (K, d)
    features : torch.Tensor of shape (N, d + d(d+1)/2), optional
        ``quadratic_features(X - shift)``: then the density is computed by
        :func:`curved_log_prob_expanded` (GEMMs with ``(N, K)`` outputs only).
    shift : torch.Tensor of shape (d,), optional
        The shift of ``features``.

    Returns
    -------
    torch.Tensor of shape (N, K)
    """
    if features is not None:
        return curved_log_prob_expanded(X, centers, rotations, variances, curvatures, features, shift)
    n_features = X.shape[1]
    inv_std = variances.rsqrt()
    # Whitened coordinates: û = u / √s comes from one GEMM with the rows of R_k scaled by 1/√s;
    # then z/√s = û + (a s_1 / √s) ⊙ û_1², so the whole density is two passes over (N, K, d).
    scaled_rotations = rotations * inv_std[:, :, None]
    whitened = local_coordinates(X, centers, scaled_rotations)
    scaled_curvatures = curvatures * inv_std * variances[:, :1]
    standardized = bend(whitened, scaled_curvatures)
    mahalanobis = torch.einsum("nkd,nkd->nk", standardized, standardized)
    log_det = variances.log().sum(dim=1)
    return -0.5 * (mahalanobis + log_det + n_features * math.log(2.0 * math.pi))


def curved_log_prob_local(u: torch.Tensor, variances: torch.Tensor, curvatures: torch.Tensor) -> torch.Tensor:
    """:func:`curved_log_prob` from the local coordinates ``u = R_k(x - C_k)`` (Eq. 3.8).

    Where the frames stay fixed over several E-steps (``partial_fit``'s rounds at fixed frames),
    ``u`` is computed once and every E-step is elementwise in it.

    Parameters
    ----------
    u : torch.Tensor or ndarray of shape (N, K, d)
        :func:`local_coordinates`.
    variances : torch.Tensor or ndarray of shape (K, d)
        Strictly positive.
    curvatures : torch.Tensor or ndarray of shape (K, d)
        In the namespace of ``u`` (NumPy: ``partial_fit``'s one-sample batches on the host).

    Returns
    -------
    torch.Tensor or ndarray of shape (N, K)
    """
    if isinstance(u, np.ndarray):
        z = u + curvatures * (u[..., :1] * u[..., :1])
        mahalanobis = (z * z / variances).sum(axis=-1)
        return -0.5 * (mahalanobis + np.log(variances).sum(axis=1) + u.shape[-1] * math.log(2.0 * math.pi))
    z = bend(u, curvatures)
    mahalanobis = (z.square() / variances).sum(dim=-1)
    return -0.5 * (mahalanobis + variances.log().sum(dim=1) + u.shape[-1] * math.log(2.0 * math.pi))


class ExpandedCoefficients(NamedTuple):
    """The small coefficient tensors of :func:`curved_log_prob_expanded` (leading dimension K or 2K).

    Attributes
    ----------
    weights : (K, d + d(d+1)/2)   of ``(x-C)ᵀ Rᵀ S⁻¹ R (x-C)`` on the quadratic features
    bias : (K, 1)                 ``-½ (offsets + Σ log s + d log 2π)``: the GEMM's constant, with
        ``alpha = -½`` on ``weights``
    directions : (2K, d)          the rows of ``û_1`` and ``-v`` on ``x - shift``
    projection_offsets : (2K, 1)  their values at ``x = shift`` (subtracted)
    bend_weight : (K, 1)          ``-½ Σ_j b_j²``
    """

    weights: torch.Tensor
    bias: torch.Tensor
    directions: torch.Tensor
    projection_offsets: torch.Tensor
    bend_weight: torch.Tensor


def _on_host(*tensors: torch.Tensor) -> bool:
    """Whether NumPy can stand in for torch: CPU tensors of a NumPy float dtype, recording no gradient."""
    return all(tensor.device.type == "cpu" and not tensor.requires_grad
               and tensor.dtype in (torch.float32, torch.float64) for tensor in tensors)


def expanded_coefficients(centers, rotations, variances, curvatures, shift) -> ExpandedCoefficients:
    """:class:`ExpandedCoefficients` of curved Gaussians about ``shift`` (see :func:`curved_log_prob_expanded`).

    Computed in NumPy for float32 and float64 CPU tensors that record no gradient (two dozen
    operations on arrays of ``K d²`` numbers, whose cost in torch is their dispatch), in torch
    otherwise; the same arithmetic either way.

    Parameters
    ----------
    centers : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    variances : torch.Tensor of shape (K, d)
    curvatures : torch.Tensor of shape (K, d)
    shift : torch.Tensor of shape (d,)

    Returns
    -------
    ExpandedCoefficients
        Tensors in the device and dtype of ``centers``.
    """
    host = _on_host(centers, rotations, variances, curvatures, shift)
    values = [value.detach().numpy() if host else value for value in (centers, rotations, variances, curvatures, shift)]
    centers, rotations, variances, curvatures, shift = values
    xp = np if host else torch
    centers_shifted = centers - shift
    n_components, n_features = centers_shifted.shape
    constant = (xp.log(variances).sum(axis=1) + n_features * math.log(2.0 * math.pi))
    flat_precision = xp.swapaxes(rotations, -1, -2) @ (rotations / variances[:, :, None])
    linear = (flat_precision @ centers_shifted[:, :, None])[..., 0]
    rows, cols = np.triu_indices(n_features)
    factor = np.where(rows == cols, 1.0, 2.0)  # off-diagonal products appear twice in xᵀ M x
    factor = factor.astype(flat_precision.dtype) if host else torch.as_tensor(factor, dtype=flat_precision.dtype,
                                                                               device=flat_precision.device)
    packed = flat_precision[:, rows, cols] * factor
    weights = xp.concatenate([-2.0 * linear, packed], axis=1)
    offsets = (linear * centers_shifted).sum(axis=1)
    # In whitened units, free of the data's scale: û_1 = u_1 / √s_1, ũ_j = u_j / √s_j and the
    # dimensionless b_j = a_j s_1 / √s_j give 2 u_1² Σ_j a_j u_j / s_j = 2 û_1² v with v = Σ_j b_j ũ_j,
    # and u_1⁴ Σ_j a_j² / s_j = û_1⁴ Σ_j b_j² (no u_1⁴ or a_j² / s_j that could overflow or vanish).
    inv_std = 1.0 / xp.sqrt(variances)
    bend = curvatures * inv_std * variances[:, :1]  # b (K, d)
    # û_1 = (R_0 / √s_1) · (x - C) and -v = -Σ_j (b_j / √s_j) R_j · (x - C).
    directions = xp.concatenate([rotations[:, 0, :] * inv_std[:, :1],
                                 -((bend * inv_std)[:, :, None] * rotations).sum(axis=1)], axis=0)
    projection_offsets = (directions * xp.concatenate([centers_shifted, centers_shifted], axis=0)).sum(axis=1)[:, None]
    bend_weight = -0.5 * (bend * bend).sum(axis=1)[:, None]
    bias = -0.5 * (offsets + constant)[:, None]
    result = (weights, bias, directions, projection_offsets, bend_weight)
    if host:
        result = (torch.from_numpy(np.ascontiguousarray(value)) for value in result)
    return ExpandedCoefficients(*result)


#: Largest number of (2K, rows) projections one block of :func:`curved_log_prob_expanded` holds.
PROJECTION_BLOCK_ELEMENTS = 1 << 19


def curved_log_prob_expanded(
    X: torch.Tensor,
    centers: torch.Tensor,
    rotations: torch.Tensor,
    variances: torch.Tensor,
    curvatures: torch.Tensor,
    features: torch.Tensor,
    shift: torch.Tensor,
) -> torch.Tensor:
    """``curved_log_prob`` by expansion of the quadratic form (Eq. 3.8), for speed.

    With ``u = R(x - C)`` and ``z = u + a u_1²``:
    ``Σ_j z_j²/s_j = (x-C)ᵀRᵀS⁻¹R(x-C) + 2 u_1² Σ_j a_j u_j/s_j + u_1⁴ Σ_j a_j²/s_j``; the first
    term is one GEMM on the quadratic features, the two projections another (in whitened units,
    so that no intermediate depends on the data's scale), and the rest three in-place passes
    over ``(N, K)``. Round-off: see :mod:`torchcgmm.kernels.quadratic`.

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    centers, rotations, variances, curvatures
        As in :func:`curved_log_prob`.
    features : torch.Tensor of shape (N, d + d(d+1)/2)
        ``quadratic_features(X - shift)``.
    shift : torch.Tensor of shape (d,)

    Returns
    -------
    torch.Tensor of shape (N, K)
        A view of component-major memory.
    """
    n_components, n_features = centers.shape
    coefficients = expanded_coefficients(centers, rotations, variances, curvatures, shift)
    # -½ (x-C)ᵀ Rᵀ S⁻¹ R (x-C) + constant, from one GEMM on the features (component-major).
    log_prob = torch.addmm(coefficients.bias, coefficients.weights, features.T, alpha=-0.5)
    directions, projection_offsets, bend_weight = (coefficients.directions, coefficients.projection_offsets,
                                                   coefficients.bend_weight)
    # In blocks of rows: every block's (2K, rows) projections go to one reused buffer
    # (kernels.blocks), but where gradients are recorded (out= records none).
    block = max(1, PROJECTION_BLOCK_ELEMENTS // (2 * n_components))
    differentiable = torch.is_grad_enabled() and (directions.requires_grad or features.requires_grad)
    for start in range(0, X.shape[0], block):
        rows = slice(start, start + block)
        # The features' first d columns are x - shift (feature-major: contiguous rows).
        if differentiable:
            projections = (directions @ features[rows].T[:n_features]).sub_(projection_offsets)
        else:
            n_rows = features[rows].shape[0]
            projections = torch.mm(directions, features[rows].T[:n_features],
                                   out=block_buffer(directions, 2 * n_components, n_rows, "curved projections"))
            projections.sub_(projection_offsets)
        u1_squared = projections[:n_components].square_()  # û_1²
        # -½ [2 û_1² v + û_1⁴ Σ b²] = û_1² (-v - ½ û_1² Σ b²)
        bend_term = projections[n_components:].addcmul_(u1_squared, bend_weight)
        log_prob[:, rows].addcmul_(u1_squared, bend_term)
    return log_prob.T
