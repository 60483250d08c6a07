"""Incremental estimation without the history (thesis Alg. 4, Eqs. 5.1–5.10; docs/concepts.md, "Incremental learning").

A CGMM keeps, per component, besides θ_k = (π_k, C_k, R_k, S_k, a_k):

- ``ω_k = Σ_i ψ_ik`` (5.1), the summed memberships;
- ``Σ_k = Σ_i ψ_ik f_k(x_i) f_k(x_i)ᵀ / ω_k`` (5.4), the curved-space second moment;
- ``γ_k = Σ_i ψ_ik u_i1² u_i`` (5.8) and ``λ_k = Σ_i ψ_ik u_i1⁴`` (5.9), the curvature statistics.

That is ``O(K d²)`` numbers whatever the number of samples seen. For a batch of new samples
(``B = 1`` is the thesis's sequential algorithm, exactly), with R_k fixed:

1. memberships ψ of the batch under the current model;                              (4.17)
2. ``π_k ∝ ω_k + Σ_b ψ_bk``;                                                          (5.2)
3. ``C'_k = f_k⁻¹(Σ_b ψ_bk f_k(x_b) / (ω_k + Σ_b ψ_bk))`` (the history's term is 0);   (5.3)
4. ``Σ'_k = [ω_k (Σ_k + f_k(C'_k) f_k(C'_k)ᵀ) + Σ_b ψ_bk f'_k(x_b) f'_k(x_b)ᵀ] / (ω_k + Σ_b ψ_bk)``
   with ``f'_k(x) = f_k(x) - f_k(C'_k)``;                                             (5.5–5.6)
5. ``S'_k`` from ``Σ'_k`` (diagonal or eigenvalues, plus ``reg_covar``);               (5.7)
6. ``γ_k += Σ_b ψ_bk y_b1² y_b``, ``λ_k += Σ_b ψ_bk y_b1⁴`` with ``y = R_k(x - C'_k)``;  (5.8–5.9)
7. ``a'_k = -γ_k / λ_k``;                                                             (5.10)
8. ``ω_k += Σ_b ψ_bk``.

A mini-batch applies the same approximations to sums over the batch (vectorised, for speed);
it is not the sequential algorithm for B > 1, because memberships are computed once per batch.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from ._namespace import copy, namespace
from .curved import CurvedParameters, bend, local_coordinates, unbend
from .em import MAX_BEND, CurvedMoments, curved_space_covariance, scatter_about, weighted_moments
from .linalg import sorted_eigh
from .memberships import memberships


class IncrementalState(NamedTuple):
    """Per-component statistics of Alg. 4.

    Attributes
    ----------
    memberships : (K,)       ω_k
    covariances : (K, d, d)  Σ_k, the curved-space second moment
    numerators : (K, d)      γ_k (column 0 unused, zero)
    denominators : (K,)      λ_k
    means : (K, d)           m_k = E_ψ[f_k(x)], the history's curved-space mean; Alg. 4 takes it as 0
        ("the first term in the numerator is 0"), which holds at a fixed point of the thesis's batch
        update but not at the profile-likelihood optimum.
    """

    memberships: torch.Tensor
    covariances: torch.Tensor
    numerators: torch.Tensor
    denominators: torch.Tensor
    means: torch.Tensor | None = None  # E[f_k(x)], (K, d): the thesis assumes 0 (centered update only)


def state_from_moments(counts: torch.Tensor, frame: CurvedMoments, curvatures: torch.Tensor) -> IncrementalState:
    """The statistics after a batch fit, from its final memberships' moments (one pass).

    Parameters
    ----------
    counts : torch.Tensor of shape (K,)
        ``Σ_i ψ_ik``.
    frame : CurvedMoments
        Moments of ``u = R_k(x - C_k)`` at the fitted frame, normalised by the counts.
    curvatures : torch.Tensor of shape (K, d)
        All three may be ndarrays instead (``partial_fit``'s one-sample calls on the host): the
        state is then of ndarrays, the same products.

    Returns
    -------
    IncrementalState
    """
    xp = namespace(counts)
    numerators = frame.cubic * counts[:, None]
    numerators = xp.concatenate([xp.zeros_like(numerators[:, :1]), numerators[:, 1:]], axis=1)
    curved_mean = frame.mean + curvatures * frame.second[:, :1, 0]  # E[z] = E[u] + a E[u_1²]
    return IncrementalState(
        copy(counts), curved_space_covariance(frame, curvatures), numerators, frame.quartic * counts, curved_mean
    )


def incremental_step(
    X: torch.Tensor,
    sample_weight: torch.Tensor,
    weights: torch.Tensor,
    params: CurvedParameters,
    state: IncrementalState,
    *,
    fuzziness: float | None = None,
    reg_covar: float,
    variance_update: str = "diagonal",
    centered: bool = False,
):
    """Absorb a batch of new samples (Eqs. 5.2–5.10), memberships included.

    The curvatures of Eq. 5.10 are bounded as the batch M-steps bound theirs
    (:func:`~torchcgmm.kernels.em.curved_curvatures`): ``|a_j| σ_1 ≤ MAX_BEND`` with ``σ_1²`` the
    new, regularised principal variance.

    Parameters
    ----------
    X : torch.Tensor of shape (B, d)
    sample_weight : torch.Tensor of shape (B,)
    weights : torch.Tensor of shape (K,)
        The mixture weights π.
    params : CurvedParameters
    state : IncrementalState
    fuzziness : float or None
        Memberships ψ (Eq. 4.17) or the posterior (None).
    reg_covar : float
    variance_update : {"diagonal", "eigen"}
    centered : bool
        Keep the history's curved mean ``m_k`` (``state.means``): the centre moves by the new
        samples' deviation from it, ``C' = f⁻¹(Σ ψ (f(x) - m) / (ω + Σψ))``, Eq. 5.6 keeps the
        cross terms ``-(m sᵀ + s mᵀ)`` with ``s = f(C')``, and ``m`` follows. With ``m = 0`` this is
        exactly Alg. 4; unlike Alg. 4 it leaves a profile-likelihood fit in place when fed the
        training data again.

    Returns
    -------
    weights : torch.Tensor of shape (K,)
    params : CurvedParameters
        Updated parameters (rotations unchanged).
    state : IncrementalState
    """
    centers, rotations, variances, curvatures = params
    history_mean = state.means if (centered and state.means is not None) else torch.zeros_like(centers)
    n_features = X.shape[1]
    u = local_coordinates(X, centers, rotations)  # R_k (x_b - C_k): (B, K, d)
    curved = bend(u, curvatures)  # f_k(x_b)
    log_prob = -0.5 * ((curved.square() / variances).sum(dim=-1) + variances.log().sum(dim=-1)
                       + n_features * math.log(2.0 * math.pi))
    resp, _ = memberships(log_prob + weights.log(), fuzziness, overwrite=True)
    resp = resp * sample_weight[:, None]  # ψ (B, K)

    omega = state.memberships
    batch_mass = resp.sum(dim=0)  # (K,)
    total = omega + batch_mass
    safe_total = torch.where(total > 0, total, torch.ones_like(total))
    new_weights = total / total.sum()  # (5.2)

    curved_mean = (resp[:, :, None] * (curved - history_mean)).sum(dim=0) / safe_total[:, None]
    local = unbend(curved_mean, curvatures)
    new_centers = torch.bmm(local[:, None, :], rotations)[:, 0] + centers  # (5.3)
    delta = torch.bmm(rotations, (new_centers - centers)[:, :, None])[:, :, 0]  # R_k (C'_k - C_k)
    shift = bend(delta[None], curvatures)[0]  # f_k(C'_k)
    moved = curved - shift  # f'_k(x_b) = f_k(x_b) - f_k(C'_k)             (5.5)
    weighted = (resp[:, :, None] * moved).transpose(0, 1)  # (K, B, d)
    cross = history_mean[:, :, None] * shift[:, None, :]
    covariances = (
        omega[:, None, None] * (state.covariances + shift[:, :, None] * shift[:, None, :] - cross - cross.mT)
        + torch.bmm(weighted.mT, moved.transpose(0, 1))
    ) / safe_total[:, None, None]  # (5.6)
    new_means = (omega[:, None] * (history_mean - shift) + (resp[:, :, None] * moved).sum(dim=0)) / safe_total[:, None]
    if variance_update == "eigen":
        new_variances = sorted_eigh(covariances)[0]
    else:
        new_variances = torch.diagonal(covariances, dim1=-2, dim2=-1)
    new_variances = new_variances.clamp_min(0.0) + reg_covar  # (5.7)

    y = u - delta  # R_k (x_b - C'_k)
    y1_squared = y[..., 0].square()
    weighted_y1 = resp * y1_squared  # (B, K)
    numerators = state.numerators + (weighted_y1[:, :, None] * y).sum(dim=0)  # (5.8)
    numerators[:, 0] = 0.0
    denominators = state.denominators + (weighted_y1 * y1_squared).sum(dim=0)  # (5.9)
    defined = denominators > torch.finfo(denominators.dtype).tiny ** 0.5
    safe = torch.where(defined, denominators, torch.ones_like(denominators))
    new_curvatures = torch.where(defined[:, None], -numerators / safe[:, None], curvatures)  # (5.10)
    # Bounded as the batch M-steps bound it: |a_j| σ_1 ≤ MAX_BEND in units of the new principal
    # spread (regularised, as the samples have it), so a component of one repeated point stays flat
    # in effect where its rounding-level moments would bend it by 1e16.
    bound = MAX_BEND / new_variances[:, :1].clamp_min(torch.finfo(new_variances.dtype).tiny).sqrt()
    new_curvatures = torch.where(torch.isfinite(new_curvatures), new_curvatures.clamp(-bound, bound), new_curvatures)
    new_curvatures[:, 0] = 0.0

    finite = (
        torch.isfinite(new_centers).all(dim=1) & torch.isfinite(new_variances).all(dim=1)
        & torch.isfinite(new_curvatures).all(dim=1) & torch.isfinite(covariances).flatten(1).all(dim=1)
    )
    active = ((batch_mass > 0) & finite)[:, None]
    new_params = CurvedParameters(torch.where(active, new_centers, centers), rotations,
                                  torch.where(active, new_variances, variances),
                                  torch.where(active, new_curvatures, curvatures))
    means = None if state.means is None else torch.where(active, new_means, state.means)
    new_state = IncrementalState(total, torch.where(active[:, :, None], covariances, state.covariances),
                                 numerators, denominators, means)
    return new_weights, new_params, new_state


def gaussian_direct_update(
    X_shifted: torch.Tensor,
    resp: torch.Tensor,
    shift: torch.Tensor,
    old_counts: torch.Tensor,
    old_means: torch.Tensor,
    old_covariances: torch.Tensor,
    *,
    reg_covar: float,
    covariance_type: str = "full",
):
    """The direct update of Calinon & Billard (2007) for a flat mixture (docs/concepts.md, "Incremental learning").

    ``π = (E⁰ + E) / Σ(E⁰ + E)``, ``μ = (E⁰ μ⁰ + Σ_b p_b x_b) / (E⁰ + E)`` and
    ``Σ = [E⁰ (Σ⁰ + (μ⁰ - μ)(μ⁰ - μ)ᵀ) + Σ_b p_b (x_b - μ)(x_b - μ)ᵀ + E reg I] / (E⁰ + E)``
    (``Σ⁰`` already holds ``reg I``, so a fixed point of the batch fit stays a fixed point). A
    component with no mass at all (``E⁰ + E = 0``) keeps its mean and covariance.

    Parameters
    ----------
    X_shifted : torch.Tensor of shape (B, d)
        New samples minus ``shift``.
    resp : torch.Tensor of shape (B, K)
        Their posteriors under the current parameters, times sample weights.
    shift : torch.Tensor of shape (d,)
    old_counts : torch.Tensor of shape (K,)
        ``E⁰``, the cumulated posteriors of everything absorbed so far.
    old_means : torch.Tensor of shape (K, d)
    old_covariances : torch.Tensor of shape (K, d, d) "full", (d, d) "tied", (K, d) "diag" or (K,) "spherical"
    reg_covar : float
    covariance_type : {"full", "tied", "diag", "spherical"}
        ``"tied"`` and ``"spherical"`` update every component's full or diagonal covariance from the
        shared (resp. isotropic) one, then pool them as the batch estimators do: the tied one
        weighted by ``E⁰ + E``, the spherical ones as the mean over the features.

    Returns
    -------
    weights : (K,), means : (K, d), covariances : like ``old_covariances``, batch_counts : (K,)
    """
    moments = weighted_moments(X_shifted, resp)
    batch_counts = moments.counts
    total = old_counts + batch_counts
    safe = torch.where(total > 0, total, torch.ones_like(total))
    old_shifted = old_means - shift
    means_shifted = (old_counts[:, None] * old_shifted + moments.first) / safe[:, None]
    difference = old_shifted - means_shifted
    scatter = scatter_about(moments, means_shifted)
    n_features = X_shifted.shape[1]
    pooled = covariance_type
    if covariance_type == "tied":
        old_covariances, covariance_type = old_covariances.expand(len(old_counts), n_features, n_features), "full"
    elif covariance_type == "spherical":
        old_covariances, covariance_type = old_covariances[:, None].expand(len(old_counts), n_features), "diag"
    if covariance_type == "diag":
        covariances = (
            old_counts[:, None] * (old_covariances + difference.square())
            + torch.diagonal(scatter, dim1=-2, dim2=-1) + batch_counts[:, None] * reg_covar
        ) / safe[:, None]
    else:
        eye = torch.eye(X_shifted.shape[1], dtype=X_shifted.dtype, device=X_shifted.device)
        covariances = (
            old_counts[:, None, None] * (old_covariances + difference[:, :, None] * difference[:, None, :])
            + scatter + batch_counts[:, None, None] * reg_covar * eye
        ) / safe[:, None, None]
    empty = total <= 0
    if bool(empty.any()):  # no mass before or now: nothing to update (a zero covariance would follow)
        means_shifted = torch.where(empty[:, None], old_shifted, means_shifted)
        covariances = torch.where(empty.reshape((-1,) + (1,) * (covariances.dim() - 1)), old_covariances, covariances)
    if pooled == "tied":
        covariances = (total[:, None, None] * covariances).sum(dim=0) / total.sum()
    elif pooled == "spherical":
        covariances = covariances.mean(dim=1)
    return total / total.sum(), means_shifted + shift, covariances, batch_counts
