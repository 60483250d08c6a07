"""Kernels of the FGMM baseline (Ju & Liu 2012) as reconstructed in docs/concepts.md, "The FGMM baseline".

A curved ("active curve axis") component lives in its PCA frame ``y = Q(x - T)`` and carries a
parabola ``γ(z) = (z, c_2 z² + b_2, …, c_d z² + b_d)``. A point is described by the arc length
``l_1`` from the vertex to its projection ``γ(z*)`` and its distance ``l_2 = ‖y - γ(z*)‖``; the
component's log-density is
``-l_1²/(2Σ_1) - l_2²/(2Σ_2) - ½ log Σ_1 - ((d-1)/2) log Σ_2 - (d/2) log 2π``.

The projection's stationarity condition ``(y - γ(z)) · γ'(z) = 0`` is the cubic
``2 A z³ + B z - y_1 = 0`` with ``A = Σ_j c_j²`` and ``B = 1 + 2 Σ_j c_j (b_j - y_j)``
(docs/concepts.md, "The FGMM baseline", generalised to d > 2); it is solved in closed form for every (sample, component) pair
and the nearest of its real roots is kept.

Reconstructed, not transcribed: the papers' full text was not available. The normal-space
variance ``Σ_2`` is shared by the ``d - 1`` normal directions when ``d > 2``, and the density is
written in the (l_1, l_2) coordinates without the Jacobian of that change of variables, so it
integrates to one only for a flat parabola (as in the original).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from .polynomial import cubic_real_roots


class FuzzyParameters(NamedTuple):
    """The per-component parameters of the FGMM (all with leading dimension ``K``).

    Attributes
    ----------
    means : (K, d)          T_k, the centre of the PCA frame
    rotations : (K, d, d)   Q_k, rows are the axes
    variances : (K, d)      along the arc length and across the curve (or the PCA eigenvalues)
    coefficients : (K, d)   c_k of the parabolas y_j = c_j y_1² + b_j (column 0 unused)
    offsets : (K, d)        b_k
    curved : (K,) bool      whether component k uses the curve coordinates
    """

    means: torch.Tensor
    rotations: torch.Tensor
    variances: torch.Tensor
    coefficients: torch.Tensor
    offsets: torch.Tensor
    curved: torch.Tensor


def parabola_points(z: torch.Tensor, coefficients: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Points ``γ(z) = (z, c_j z² + b_j)`` on each component's parabola.

    Parameters
    ----------
    z : torch.Tensor of shape (N, K, ...)
        Parameters; trailing axes (e.g. candidate roots) are allowed.
    coefficients, offsets : torch.Tensor of shape (K, d)
        ``c`` and ``b``; column 0 is ignored (the parameter axis).

    Returns
    -------
    torch.Tensor of shape (N, K, ..., d)
    """
    shape = (coefficients.shape[0],) + (1,) * (z.dim() - 2) + (coefficients.shape[1],)
    points = coefficients.reshape(shape) * z[..., None].square() + offsets.reshape(shape)
    return torch.cat([z[..., None], points[..., 1:]], dim=-1)


def project_onto_parabola(y: torch.Tensor, coefficients: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Parameter ``z*`` of the point of each parabola nearest to each sample.

    Parameters
    ----------
    y : torch.Tensor of shape (N, K, d)
        Samples in each component's PCA frame.
    coefficients, offsets : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (N, K)
        The real root of ``2 A z³ + B z - y_1 = 0`` nearest to the sample (``y_1 / B`` when A = 0).
    """
    c, b = coefficients[:, 1:], offsets[:, 1:]
    A = c.square().sum(dim=1)  # (K,)
    B = 1.0 + 2.0 * (c * (b - y[..., 1:])).sum(dim=-1)  # (N, K)
    y1 = y[..., 0]
    candidates = cubic_real_roots(2.0 * A, torch.zeros_like(B), B, -y1)  # (N, K, 3)
    distances = (y[..., None, :] - parabola_points(candidates, coefficients, offsets)).square().sum(dim=-1)
    return torch.gather(candidates, -1, distances.argmin(dim=-1, keepdim=True)).squeeze(-1)


def parabola_arc_length(z: torch.Tensor, coefficients: torch.Tensor) -> torch.Tensor:
    """Signed arc length of each parabola from its vertex to ``γ(z)``.

    With ``κ = 2 ‖c‖``: ``L(z) = ½ [z √(1 + κ² z²) + asinh(κ z) / κ]`` (``L = z`` when c = 0).

    Parameters
    ----------
    z : torch.Tensor of shape (N, K)
    coefficients : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (N, K)
    """
    kappa = 2.0 * coefficients[:, 1:].square().sum(dim=1).sqrt()
    small = kappa < 1e-12
    safe = torch.where(small, torch.ones_like(kappa), kappa)
    curved = 0.5 * (z * (1.0 + (safe * z).square()).sqrt() + torch.asinh(safe * z) / safe)
    return torch.where(small, z, curved)


def parabola_length_inverse(length: torch.Tensor, coefficients: torch.Tensor, n_steps: int = 30) -> torch.Tensor:
    """Parameter ``z`` whose arc length from the vertex is ``length`` (Newton on ``L``).

    Parameters
    ----------
    length : torch.Tensor of shape (N, K)
    coefficients : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (N, K)
    """
    kappa_squared = 4.0 * coefficients[:, 1:].square().sum(dim=1)
    z = length.clone()
    for _ in range(n_steps):
        z = z - (parabola_arc_length(z, coefficients) - length) / (1.0 + kappa_squared * z.square()).sqrt()
    return z


def fit_parabolas(y: torch.Tensor, weights: torch.Tensor):
    """Weighted least-squares parabola ``y_j ≈ c_j y_1² + b_j`` per component (rows [y_1², 1]).

    Parameters
    ----------
    y : torch.Tensor of shape (N, K, d)
        Samples in each component's PCA frame.
    weights : torch.Tensor of shape (N, K)
        E.g. the hard set ``ψ ≥ 0.5`` (docs/concepts.md, "The FGMM baseline").

    Returns
    -------
    coefficients, offsets : torch.Tensor of shape (K, d)
        Column 0 is zero. A component with a singular system (fewer than two distinct y_1²)
        gets a flat parabola through the weighted mean.
    """
    s = y[..., 0].square()
    w = weights
    m00 = (w * s.square()).sum(0)
    m01 = (w * s).sum(0)
    m11 = w.sum(0)
    r0 = torch.einsum("nk,nk,nkd->kd", w, s, y)
    r1 = torch.einsum("nk,nkd->kd", w, y)
    determinant = m00 * m11 - m01.square()
    scale = (m00 * m11).clamp_min(torch.finfo(y.dtype).tiny)
    regular = determinant > 1e-12 * scale
    safe = torch.where(regular, determinant, torch.ones_like(determinant))
    coefficients = (m11[:, None] * r0 - m01[:, None] * r1) / safe[:, None]
    offsets = (m00[:, None] * r1 - m01[:, None] * r0) / safe[:, None]
    mean = r1 / m11.clamp_min(torch.finfo(y.dtype).tiny)[:, None]
    coefficients = torch.where(regular[:, None], coefficients, torch.zeros_like(coefficients))
    offsets = torch.where(regular[:, None], offsets, mean)
    coefficients[:, 0] = 0.0
    offsets[:, 0] = 0.0
    return coefficients, offsets


def curve_coordinates(y: torch.Tensor, coefficients: torch.Tensor, offsets: torch.Tensor):
    """Arc length ``l_1`` and distance ``l_2`` of every sample for every component.

    Parameters
    ----------
    y : torch.Tensor of shape (N, K, d)
    coefficients, offsets : torch.Tensor of shape (K, d)

    Returns
    -------
    arc_length, distance : torch.Tensor of shape (N, K)
    """
    z = project_onto_parabola(y, coefficients, offsets)
    arc_length = parabola_arc_length(z, coefficients)
    distance = (y - parabola_points(z, coefficients, offsets)).square().sum(dim=-1).sqrt()
    return arc_length, distance


def fgmm_log_prob(
    X: torch.Tensor,
    means: torch.Tensor,
    rotations: torch.Tensor,
    variances: torch.Tensor,
    coefficients: torch.Tensor,
    offsets: torch.Tensor,
    curved: torch.Tensor,
) -> torch.Tensor:
    """Log-density of every sample under every FGMM component.

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    means : torch.Tensor of shape (K, d)
        ``T``.
    rotations : torch.Tensor of shape (K, d, d)
        ``Q``, rows are axes.
    variances : torch.Tensor of shape (K, d)
        Flat components: the PCA variances; curved ones: ``(Σ_1, Σ_2, …, Σ_2)``.
    coefficients, offsets : torch.Tensor of shape (K, d)
    curved : torch.Tensor of shape (K,), bool

    Returns
    -------
    torch.Tensor of shape (N, K)
    """
    n_features = X.shape[1]
    y = torch.einsum("kij,nkj->nki", rotations, X[:, None, :] - means)
    flat = -0.5 * ((y.square() / variances).sum(dim=-1) + variances.log().sum(dim=-1))
    if bool(curved.any()) and n_features > 1:
        arc_length, distance = curve_coordinates(y, coefficients, offsets)
        along, across = variances[:, 0], variances[:, 1]
        bent = -0.5 * (
            arc_length.square() / along + distance.square() / across + along.log() + (n_features - 1) * across.log()
        )
        flat = torch.where(curved, bent, flat)
    return flat - 0.5 * n_features * math.log(2.0 * math.pi)
