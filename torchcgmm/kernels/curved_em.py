"""Curved-Gaussian estimation steps: Alg. 1 (one CGM), the full-EM M-step of Alg. 2 and the
optimisation step of Alg. 3, batched over components.

Parameters travel as :class:`~torchcgmm.kernels.curved.CurvedParameters` with leading dimension
``K``: ``centers`` (relative to the common shift ``c`` of the data, see
:func:`~torchcgmm.kernels.em.weighted_moments`), ``rotations`` (rows are axes), ``variances`` and
``curvatures``.

Empty components (docs/concepts.md, "Estimation"): a component whose summed membership falls below
``empty_threshold`` keeps its previous parameters (it is *frozen*); its weight π_k stays tiny
but positive, so it can recover in a later iteration. Any update that would be non-finite is
rejected the same way, so no NaN or inf can reach a fitted attribute.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch

from .._distributed import active, reduce_sum
from ._namespace import arange, clip_min, copy, flip_last, identity, is_numpy, namespace, norm_last, to_numpy, to_torch
from .curved import CurvedParameters, curved_log_prob
from .em import (
    MAX_BEND,
    CurvedMoments,
    FrameMomentSums,
    Moments,
    Passes,
    component_floor,
    curved_center,
    curved_curvatures,
    curved_moments,
    curved_variances,
    expected_complete_log_likelihood,
    freeze_components,
    gaussian_parameters,
    partition_rotations,
    pass_moments,
    scatter_about,
    weighted_moments,
)
from .frame_statistics import MomentFrameStatistics, SampleFrameStatistics, strided_subsample
from .linalg import continuous_rotations, sorted_eigh
from .moments import moment_covariance, unpack_moments


def profile_log_likelihood(
    X_shifted: torch.Tensor,
    resp: torch.Tensor,
    moments: Moments,
    centers_shifted: torch.Tensor,
    rotations: torch.Tensor,
    reg_covar: float,
) -> torch.Tensor:
    """EM objective of each component with a_k and a diagonal S_k profiled out (differentiable).

    For a frame (R, C) the maximisers are closed-form: ``a_j = -E[u_1² u_j] / E[u_1⁴]`` (Eq. 4.13)
    and ``s_j = E[z_j²] = E[u_j²] - E[u_1² u_j]² / E[u_1⁴]`` (``j ≥ 2``; ``s_1 = E[u_1²]``), so
    ``Q_k(R, C) = -½ n_k Σ_j log(s_j + reg_covar)`` up to a constant.

    Parameters
    ----------
    X_shifted : torch.Tensor of shape (N, d)
    resp : torch.Tensor of shape (N, K)
    moments : Moments
        ``weighted_moments(X_shifted, resp)``.
    centers_shifted : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    reg_covar : float

    Returns
    -------
    torch.Tensor of shape (K,)
    """
    frame = curved_moments(Passes.of(X_shifted, resp), moments, centers_shifted, rotations)
    return profile_objective(frame, moments.counts, reg_covar)


def optimize_frames(
    passes: Passes,
    moments: Moments,
    centers_shifted: torch.Tensor,
    rotations: torch.Tensor,
    *,
    reg_covar: float,
    max_steps: int = 15,
    max_samples: int | None = 8192,
):
    """Maximise :func:`profile_log_likelihood` over every component's frame (R_k, C_k) by L-BFGS.

    The update before :func:`search_frames` (``frame_statistics="subsample"``): L-BFGS on the
    centre and the exponential-map coordinates of the rotation (``R = R₀ exp(Ω)``, Ω
    skew-symmetric), all components in one objective; a component's new frame is kept only if its
    objective on **all** the data did not decrease (a generalised-EM step). The search itself runs
    on an evenly strided subsample of at most ``max_samples`` samples: a frame has only
    ``d(d+1)/2`` parameters per component, and the guard on the full data keeps the step
    monotone whatever the subsample.

    Parameters
    ----------
    passes : Passes
    moments : Moments
        ``pass_moments(passes)``.
    centers_shifted : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    reg_covar : float
    max_steps : int
        L-BFGS iterations.
    max_samples : int or None
        Size cap of the subsample the search runs on (None: all samples).

    Returns
    -------
    centers_shifted : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    """
    n_components, n_features = centers_shifted.shape
    with torch.no_grad():
        start = profile_objective(curved_moments(passes, moments, centers_shifted, rotations),
                                  moments.counts, reg_covar)
    if max_steps == 0 or n_features == 1:
        return centers_shifted, rotations
    subsample, search_moments = strided_subsample(passes, moments, max_samples or passes.n_samples)
    collective = active()
    scale = 1.0 / max(float(search_moments.counts.sum()), 1.0)
    with torch.enable_grad():
        generator = torch.zeros(n_components, n_features, n_features, dtype=centers_shifted.dtype,
                                device=centers_shifted.device, requires_grad=True)
        centers = centers_shifted.detach().clone().requires_grad_(True)

        def rotated():
            upper = torch.triu(generator, diagonal=1)
            return rotations @ torch.linalg.matrix_exp(upper - upper.mT)

        optimizer = torch.optim.LBFGS(
            [generator, centers], max_iter=max_steps, line_search_fn="strong_wolfe",
            tolerance_grad=1e-7, tolerance_change=1e-7,
        )

        def closure():
            optimizer.zero_grad()
            frame = curved_moments(subsample, search_moments, centers, rotated())
            loss = -profile_objective(frame, search_moments.counts, reg_covar).sum() * scale
            if collective is None:
                loss.backward()
            else:  # identical loss on every rank: see Collective.sum
                (loss / collective.world_size).backward()
                collective.sum_gradients([generator, centers])
            return loss

        optimizer.step(closure)
    with torch.no_grad():
        new_rotations, new_centers = rotated().detach(), centers.detach()
        end = profile_objective(curved_moments(passes, moments, new_centers, new_rotations),
                                moments.counts, reg_covar)
        accept = torch.isfinite(end) & (end >= start)
        new_centers = torch.where(accept[:, None], new_centers, centers_shifted)
        new_rotations = torch.where(accept[:, None, None], new_rotations, rotations)
    return new_centers, new_rotations


class CurvedMStep(NamedTuple):
    """What :func:`full_em_m_step` returns.

    Attributes
    ----------
    params : CurvedParameters
        The updated parameters.
    gain_share : torch.Tensor of shape (K,) or None
        The Newton search's :attr:`FrameSearch.gain_share` (None where no Newton search ran).
    """

    params: CurvedParameters
    gain_share: torch.Tensor | None = None


def full_em_m_step(
    passes: Passes,
    params: CurvedParameters,
    *,
    reg_covar: float,
    variance_update: str = "diagonal",
    monotone: bool = False,
    empty_threshold: float = 0.0,
    match_axes: bool = True,
    frame_update: str = "profile",
    frame_steps: int = 1,
    frame_search: str = "newton",
    screen_axes: bool = True,
    search: bool = True,
) -> CurvedMStep:
    """One M-step of the full EM (Alg. 2).

    ``frame_update="thesis"``: the thesis's order R_k (4.6–4.7) → C_k (4.8) → S_k (4.9–4.10) →
    a_k (4.13). ``frame_update="profile"``: the frame (R_k, C_k) maximises the EM objective with
    a_k and S_k profiled out (:func:`optimize_frames`), then a_k (4.13) and S_k (4.10) follow in
    closed form; every block is then maximised or improved, so with posterior memberships and
    ``"diagonal"`` variances the log-likelihood never decreases. A component too small to bend
    (:func:`bends`) stays flat in the flat Gaussian's optimal frame (:func:`flat_frames`), as in
    :func:`moment_m_step`.

    Parameters
    ----------
    passes : Passes
        The data about a shift, with the memberships (times sample weights), the sample weights
        (of the hard partition X_k = {x_i | r_ik ≥ r_ij}, Eq. 4.6) and optionally the quadratic
        features of each chunk: ``Passes.of(X_shifted, resp, sample_weight, features)`` for
        in-memory data (one chunk), or chunks given memberships afresh on every pass (out of
        core). Every sum over samples is a pass over the chunks.
    params : CurvedParameters
        Current parameters, centres relative to the data's shift.
    reg_covar : float
    variance_update : {"diagonal", "eigen"}
    monotone : bool
        Generalised EM: per component, accept the new (R_k, C_k) only if the EM objective Q with
        a_k then S_k re-fitted does not fall below that of the old (R_k, C_k) with a_k, S_k
        re-fitted. With posterior memberships and ``variance_update="diagonal"`` every step then
        maximises Q in its block, so the log-likelihood never decreases (up to ``reg_covar``).
    empty_threshold : float
        Components with ``Σ r < empty_threshold`` are frozen.
    match_axes : bool
        Keep the axis order and signs of the current rotations (False right after an
        initialisation whose rotations are shared by all components: then axes are sorted by
        eigenvalue).
    frame_update : {"profile", "thesis"}
    frame_steps : int
        Newton steps of the profile frame search (``frame_search="newton"``), or 15 times as many
        L-BFGS iterations (``"lbfgs"``).
    frame_search : {"newton", "lbfgs"}
        ``"newton"``: :func:`search_frames` on :class:`~torchcgmm.kernels.frame_statistics.SampleFrameStatistics`
        (exact objective, all samples); ``"lbfgs"``: :func:`optimize_frames` (L-BFGS on a strided
        subsample, the step checked on all samples), the update before the Newton search.
    screen_axes : bool
        Whether the Newton search screens the axis-swap proposals (``search_frames``'s
        ``screen_axes``).
    search : bool
        Whether the profile update searches the frames. False (with ``match_axes``) keeps each
        principal axis ``r_1`` and the centre's position along it, and solves the rest of the
        frame in closed form (:func:`refit_minor_axes`): one exact pass instead of the search's
        two, for frames that the last search found settled.

    Returns
    -------
    CurvedMStep
    """
    n_components, n_features = params.centers.shape
    if frame_update == "profile":
        statistics = SampleFrameStatistics(passes, params.centers.dtype)
        centers, rotations, variances = params.centers, params.rotations, params.variances
        if not match_axes or frame_search != "newton":
            moments = statistics.moments
        if not match_axes:
            # Frames shared by all components (fresh initialisation): start each component from
            # its own weighted mean and principal axes.
            counts = moments.counts + component_floor(moments.counts.dtype)
            centers = moments.first / counts[:, None]
            covariance = scatter_about(moments, centers) / counts[:, None, None]
            variances, rotations = continuous_rotations(covariance, rotations, match=False)
            variances = variances.clamp_min(0.0) + reg_covar
        gain_share = None
        if frame_search == "newton" and not search and match_axes and n_features > 1:
            centers, rotations, frame = refit_minor_axes(statistics.exact(centers, rotations), centers, rotations,
                                                         reg_covar)
            moments = statistics.moments
        elif frame_search == "newton":
            current = CurvedParameters(centers, rotations, variances, params.curvatures)
            centers, rotations, frame, gain_share = search_frames(statistics, current, reg_covar=reg_covar,
                                                                  newton_steps=frame_steps, screen_axes=screen_axes)
            moments = statistics.moments
        else:
            centers, rotations = optimize_frames(passes, moments, centers, rotations, reg_covar=reg_covar,
                                                 max_steps=15 * frame_steps)
            frame = curved_moments(passes, moments, centers, rotations)
        # Components too small to bend stay flat, in the flat Gaussian's optimal frame (one more
        # pass over their memberships, only where there are such components).
        counts = statistics.moments.counts
        flat = ~bends(counts, n_features)
        if bool(flat.any()):
            moments = statistics.moments
            _, means, covariances = gaussian_parameters(moments, torch.zeros_like(centers[0]), 0.0)
            centers, rotations = flat_frames(means, covariances, centers, rotations, flat)
            chosen = torch.where(flat)[0]
            at_flat = statistics.exact(centers[chosen], rotations[chosen], chosen)
            frame = CurvedMoments(*(value.index_copy(0, chosen, new) for value, new in zip(frame, at_flat)))
        curvatures = curved_curvatures(frame, params.curvatures, reg_covar=reg_covar)
        curvatures = torch.where(flat[:, None], 0.0, curvatures)
        variances = curved_variances(frame, curvatures, reg_covar, variance_update)
        new = CurvedParameters(centers, rotations, variances, curvatures)
        return CurvedMStep(freeze_components(moments.counts > empty_threshold, new, params), gain_share)
    # Soft and hard moments from one pass over the data: one GEMM on the stacked memberships,
    # component-major (2K, N).
    soft, hard, n_points = pass_moments(passes, hard=True)
    old_centers, old_rotations, old_curvatures = params.centers, params.rotations, params.curvatures

    rotations = partition_rotations(hard, n_points, old_rotations, n_features + 1, match_axes)
    frame = curved_moments(passes, soft, old_centers, rotations, need_higher=False)
    centers = curved_center(frame, old_centers, rotations, old_curvatures)
    frame = curved_moments(passes, soft, centers, rotations)
    if not monotone:
        variances = curved_variances(frame, old_curvatures, reg_covar, variance_update)
        curvatures = curved_curvatures(frame, old_curvatures, reg_covar=reg_covar)
    else:
        curvatures = curved_curvatures(frame, old_curvatures, reg_covar=reg_covar)
        variances = curved_variances(frame, curvatures, reg_covar, variance_update)
        old_frame = curved_moments(passes, soft, old_centers, old_rotations)
        kept_curvatures = curved_curvatures(old_frame, old_curvatures, reg_covar=reg_covar)
        kept_variances = curved_variances(old_frame, kept_curvatures, reg_covar, variance_update)
        q_new = expected_complete_log_likelihood(frame, soft.counts, curvatures, variances)
        q_kept = expected_complete_log_likelihood(old_frame, soft.counts, kept_curvatures, kept_variances)
        accept = q_new >= q_kept
        centers = torch.where(accept[:, None], centers, old_centers)
        rotations = torch.where(accept[:, None, None], rotations, old_rotations)
        curvatures = torch.where(accept[:, None], curvatures, kept_curvatures)
        variances = torch.where(accept[:, None], variances, kept_variances)
    new = CurvedParameters(centers, rotations, variances, curvatures)
    return CurvedMStep(freeze_components(soft.counts > empty_threshold, new, params))


def refit_minor_axes(frame: CurvedMoments, centers, rotations, reg_covar: float):
    """Keep each principal axis and the centre's position along it; solve the rest in closed form.

    :func:`reduced_profile` at the current frames gives the best axes 2..d and centre offset
    across ``r_1`` (exact maximisers of the profile objective with ``r_1`` and ``r_1 · C``
    fixed), so the objective does not decrease; a component whose closed form is not finite
    keeps its frame. Runs in the namespace of its inputs (tensors, or ndarrays on the host).

    Parameters
    ----------
    frame : CurvedMoments
        The exact frame moments at ``(rotations, centers)``, leading dimension K.
    centers : array of shape (K, d)
    rotations : array of shape (K, d, d)
    reg_covar : float

    Returns
    -------
    centers : array of shape (K, d)
    rotations : array of shape (K, d, d)
    frame : CurvedMoments
        The frame moments at the returned frames.
    """
    xp = namespace(centers)
    profile = reduced_profile(CurvedMoments(*(value[:, None] for value in frame)), reg_covar)
    new_centers, new_rotations, new_frame = _closed_form_frames(
        rotations, centers, rotations, profile.compressed[:, 0], profile.offsets[:, 0], frame)
    n_components = centers.shape[0]
    ok = (xp.isfinite(profile.value[:, 0]) & xp.isfinite(new_rotations.reshape(n_components, -1)).all(axis=1)
          & xp.isfinite(new_centers).all(axis=1)
          & xp.stack([xp.isfinite(value.reshape(n_components, -1)).all(axis=1) for value in new_frame]).all(axis=0))
    return (xp.where(ok[:, None], new_centers, centers), xp.where(ok[:, None, None], new_rotations, rotations),
            CurvedMoments(*(xp.where(ok.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)
                            for new, old in zip(new_frame, frame))))


def optimization_step(
    X_shifted: torch.Tensor,
    hard_resp: torch.Tensor,
    params: CurvedParameters,
    *,
    features: torch.Tensor | None = None,
    reg_covar: float,
    variance_update: str = "diagonal",
    rotation_update: bool = True,
    empty_threshold: float = 0.0,
) -> CurvedParameters:
    """One optimisation step of Alg. 3 (one pass of Alg. 1 on every hard partition X_k):
    C_k (3.10–3.11) → R_k (4.7) → S_k (3.17–3.18) → a_k (3.26).

    Parameters
    ----------
    X_shifted : torch.Tensor of shape (N, d)
    hard_resp : torch.Tensor of shape (N, K)
        One-hot partition times sample weights.
    params : CurvedParameters
    features : torch.Tensor of shape (N, d + d(d+1)/2), optional
    reg_covar : float
    variance_update : {"diagonal", "eigen"}
    rotation_update : bool
        Re-estimate R_k from Cov(X_k) (Alg. 3); False keeps R_k fixed (Alg. 1).
    empty_threshold : float

    Returns
    -------
    CurvedParameters
    """
    n_features = params.centers.shape[1]
    moments = weighted_moments(X_shifted, hard_resp, features)
    old_rotations, old_curvatures = params.rotations, params.curvatures
    frame = curved_moments(Passes.of(X_shifted, hard_resp), moments, params.centers, old_rotations, need_higher=False)
    centers = curved_center(frame, params.centers, old_rotations, old_curvatures)
    rotations = old_rotations
    if rotation_update:
        n_points = reduce_sum((hard_resp > 0).sum(dim=0))
        rotations = partition_rotations(moments, n_points, old_rotations, n_features + 1)
    frame = curved_moments(Passes.of(X_shifted, hard_resp), moments, centers, rotations)
    variances = curved_variances(frame, old_curvatures, reg_covar, variance_update)
    curvatures = curved_curvatures(frame, old_curvatures, reg_covar=reg_covar)
    new = CurvedParameters(centers, rotations, variances, curvatures)
    return freeze_components(moments.counts > empty_threshold, new, params)


def fit_curved_gaussians(
    X: torch.Tensor,
    weights: torch.Tensor | None = None,
    *,
    max_iter: int = 100,
    tol: float = 1e-8,
    reg_covar: float = 1e-6,
    variance_update: str = "eigen",
):
    """Alg. 1: maximum-likelihood estimation of one curved Gaussian per column of ``weights``.

    R is the eigenbasis of the weighted covariance (Eq. 3.9), fixed; C starts at the weighted
    mean, S at I and a at 0; then C (3.10–3.11), S (3.17–3.18) and a (3.26) are iterated until the
    weighted log-likelihood of every component rises by at most ``tol`` per unit weight.

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    weights : torch.Tensor of shape (N, K), optional
        Non-negative weights of each sample for each of K independent fits; default one fit
        with unit weights.
    max_iter : int
    tol : float
    reg_covar : float
    variance_update : {"eigen", "diagonal"}
        The thesis's Eq. 3.18 takes the eigenvalues.

    Returns
    -------
    params : CurvedParameters
        ``centers (K, d)``, ``rotations (K, d, d)``, ``variances (K, d)``, ``curvatures (K, d)``.
    log_likelihood : torch.Tensor of shape (K,)
        ``Σ_i w_ik log N_c(x_i | θ_k)`` at the returned parameters.
    n_iter : int
    """
    if weights is None:
        weights = torch.ones(X.shape[0], 1, dtype=X.dtype, device=X.device)
    shift = X.mean(dim=0)
    X_shifted = X - shift
    moments = weighted_moments(X_shifted, weights)
    counts = moments.counts + component_floor(X.dtype)
    means = moments.first / counts[:, None]
    covariance = scatter_about(moments, means) / counts[:, None, None]
    _, rotations = sorted_eigh(covariance)
    n_components, n_features = means.shape
    params = CurvedParameters(means, rotations, torch.ones_like(means), torch.zeros_like(means))

    def log_likelihood(p):
        log_prob = curved_log_prob(X_shifted, *p)
        return (weights * log_prob).sum(dim=0)

    previous = log_likelihood(params)
    n_iter = 0
    for n_iter in range(1, max_iter + 1):
        params = optimization_step(
            X_shifted, weights, params, reg_covar=reg_covar, variance_update=variance_update,
            rotation_update=False,
        )
        current = log_likelihood(params)
        if bool(((current - previous) <= tol * counts).all()):
            previous = current
            break
        previous = current
    params = params._replace(centers=params.centers + shift)
    return params, previous, n_iter


# ---------------------------------------------------------------------------------------------
# The profile M-step on raw moments (exact, no pass over the samples).


def profile_objective(frame: CurvedMoments, counts: torch.Tensor, reg_covar: float) -> torch.Tensor:
    """``Q_k(R, C) = -½ n_k Σ_j log(s_j + reg_covar)`` with a_k and a diagonal S_k profiled out.

    ``s_1 = E[u_1²]`` and ``s_j = E[u_j²] - E[u_1² u_j]² / E[u_1⁴]`` for ``j ≥ 2`` (the
    variances at the maximising curvatures of Eq. 4.13), up to a constant.

    Parameters
    ----------
    frame : CurvedMoments
        Frame moments at ``(R, C)``.
    counts : torch.Tensor of shape (K,)
        ``n_k = Σ_i r_ik``.
    reg_covar : float

    Returns
    -------
    torch.Tensor of shape (K,)
    """
    second = torch.diagonal(frame.second, dim1=-2, dim2=-1)
    quartic = frame.quartic
    safe_quartic = torch.where(quartic > 0, quartic, torch.ones_like(quartic))
    explained = torch.where((quartic > 0)[:, None], frame.cubic.square() / safe_quartic[:, None], 0.0)
    explained = torch.cat([torch.zeros_like(explained[:, :1]), explained[:, 1:]], dim=1)
    variances = (second - explained).clamp_min(0.0) + reg_covar
    return -0.5 * (counts + component_floor(counts.dtype)) * variances.log().sum(dim=1)


class ReducedProfile(NamedTuple):
    """The profile objective of candidate frames with everything but ``(r_1, C ∥ r_1)`` solved.

    Attributes
    ----------
    value : (K, S)      ``log s_1 + log det(B_⊥ + reg I)``, to be minimised (``inf`` where undefined)
    compressed : (K, S, d-1, d-1)  ``B_⊥``, whose eigenvectors are the optimal axes 2..d
    offsets : (K, S, d-1)  the optimal centre offset across ``r_1``, in the frame's axes 2..d
    """

    value: torch.Tensor
    compressed: torch.Tensor
    offsets: torch.Tensor


def _log_det_positive_definite(matrices):
    """``log det`` of symmetric ``(…, n, n)`` matrices and whether each is positive definite.

    Written out for ``n ≤ 2`` as the Cholesky factor gives it (``log a + log(d - b²/a)``), where
    one batched factorisation costs more than the whole formula; for larger ``n`` from a batched
    Cholesky factorisation of tensors, or the eigenvalues of ndarrays (a matrix with a non-finite
    entry is not positive definite).
    """
    xp = namespace(matrices)
    n = matrices.shape[-1]
    if n == 1:
        first = matrices[..., 0, 0]
        return xp.log(first), first > 0
    if n == 2:
        first, off, last = matrices[..., 0, 0], matrices[..., 0, 1], matrices[..., 1, 1]
        schur = last - off * off / first
        return xp.log(first) + xp.log(schur), (first > 0) & (schur > 0)
    if not isinstance(matrices, np.ndarray):
        # One batched Cholesky factorisation, far cheaper than the eigenvalues (the frame search's
        # stencils hold K × 66 such matrices at d = 10; docs/design_measurements.md, "Reused block
        # buffers"). LAPACK's factorisation stops at the first pivot that is not positive, NaN
        # included, and reports it in ``info``.
        factor, info = torch.linalg.cholesky_ex(matrices)
        diagonal = torch.diagonal(factor, dim1=-2, dim2=-1)
        positive = (info == 0) & torch.isfinite(diagonal).all(dim=-1)
        safe = torch.where(positive[..., None], diagonal, 1.0)
        return 2.0 * safe.log().sum(dim=-1), positive
    finite = xp.isfinite(matrices.reshape(*matrices.shape[:-2], n * n)).all(axis=-1)
    eigenvalues = xp.linalg.eigvalsh(xp.where(finite[..., None, None], matrices, identity(n, matrices)))
    positive = finite & (eigenvalues[..., 0] > 0)
    return xp.log(clip_min(eigenvalues, xp.finfo(eigenvalues.dtype).tiny)).sum(axis=-1), positive


def reduced_profile(frame: CurvedMoments, reg_covar: float) -> ReducedProfile:
    """Minimise the profile objective over the axes 2..d and the centre across ``r_1`` in closed form.

    In a frame with principal axis ``r_1`` and centre ``C``, with ``e = E[u_1²]``,
    ``q = E[u_1⁴]``, ``g = E[u_1² u]``, ``m = E[u]`` and ``M = E[uuᵀ]``, a unit axis ``r ⊥ r_1`` and
    a centre moved by ``δ ⊥ r_1`` give ``s = rᵀ[B₀ - hδᵀ - δhᵀ + c δδᵀ]r`` with ``B₀ = M - ggᵀ/q``,
    ``h = m - e g/q`` and ``c = 1 - e²/q ≥ 0``. Completing the square, the optimum is
    ``δ = P h / c`` and, by Hadamard's inequality, axes 2..d are the eigenvectors of
    ``B_⊥ = P(B₀ - hhᵀ/c)P`` restricted to ``r_1^⊥``, so that
    ``Σ_j log(s_j + reg) = log(e + reg) + log det(B_⊥ + reg I)``.

    Parameters
    ----------
    frame : CurvedMoments with leading dimensions (K, S)
        Tensors or ndarrays (the result is in the same namespace).
    reg_covar : float

    Returns
    -------
    ReducedProfile
    """
    xp = namespace(frame.quartic)
    info = xp.finfo(frame.quartic.dtype)
    e = frame.second[..., 0, 0]
    q = clip_min(frame.quartic, info.tiny ** 0.5)
    c = clip_min(1.0 - xp.square(e) / q, info.eps)
    # Only the block of axes 2..d enters: B_⊥ = M_⊥ - g_⊥g_⊥ᵀ/q - h_⊥h_⊥ᵀ/c.
    g = frame.cubic[..., 1:]
    h = frame.mean[..., 1:] - (e / q)[..., None] * g
    compressed = (frame.second[..., 1:, 1:] - g[..., :, None] * g[..., None, :] / q[..., None, None]
                  - h[..., :, None] * h[..., None, :] / c[..., None, None])
    log_det, positive = _log_det_positive_definite(compressed + reg_covar * identity(compressed.shape[-1], q))
    value = xp.log(clip_min(e, 0.0) + reg_covar) + log_det
    # Undefined (not positive definite, or a singular frame whose log-determinant is -inf): inf.
    value = xp.where(positive & xp.isfinite(value), value, math.inf)
    return ReducedProfile(value, compressed, h / c[..., None])


def _plane_rotations(angles: torch.Tensor) -> torch.Tensor:
    """``exp(A)`` for the generator turning axis 1 by ``angles (…, d-1)`` towards axes 2..d: the
    rotation by ``φ = |θ|`` in the plane of ``e_1`` and ``v = θ/φ``, written by blocks:
    ``[[cos φ, sin φ vᵀ], [-sin φ v, I + (cos φ - 1) v vᵀ]]``."""
    xp = namespace(angles)
    phi = norm_last(angles)
    v = angles / clip_min(phi, xp.finfo(angles.dtype).tiny)
    cos, sin = xp.cos(phi), xp.sin(phi)
    turned = sin * v
    lower = (cos - 1.0)[..., None] * (v[..., :, None] * v[..., None, :]) + identity(angles.shape[-1], angles)
    return xp.concatenate([xp.concatenate([cos, turned], axis=-1)[..., None, :],
                           xp.concatenate([-turned[..., :, None], lower], axis=-1)], axis=-2)


#: The axis-choice candidates of :func:`search_frames` make an axis the curved one if its variance
#: is at least this fraction of the current principal axis's (``SWAP_VARIANCE_RATIO = 0`` tries
#: every axis), or, down to :func:`thinnest_swap_ratio`, where the swap gains at least
#: :data:`THIN_SWAP_GAIN`.
SWAP_VARIANCE_RATIO = 0.25


def thinnest_swap_ratio(n_features: int) -> float:
    """The thinnest axis a swap may make the curved one, as a fraction of the principal variance.

    A parabola ``u_b = -a u_1²`` over ``u_1 ~ N(0, σ²)`` has variance ``2 ‖a‖² σ⁴`` along its
    bend. The bound :data:`~torchcgmm.kernels.em.MAX_BEND` on each ``|a_j| σ`` admits
    ``‖a‖ σ ≤ MAX_BEND √(d - 1)`` (a bend shared by the ``d - 1`` thin axes), so the new curved
    axis needs at least ``1 / (2 MAX_BEND² (d - 1))`` of the variance its bend is to explain: 1/18
    at d = 2, 1/162 at d = 10. A strongly bent cluster's chord holds ``1 / (2 (‖a‖ σ)²)`` of its
    bend's variance (3–5 % on 10-D clusters bent as ``make_gaussian_data(curved=True)`` bends them), below the
    quarter of :data:`SWAP_VARIANCE_RATIO`: without the thin swaps such clusters were fitted flat
    (docs/design_measurements.md, "Strong bends").

    Parameters
    ----------
    n_features : int

    Returns
    -------
    float
    """
    return 1.0 / (2.0 * MAX_BEND ** 2 * max(n_features - 1, 1))


#: How much a swap onto an axis of less than :data:`SWAP_VARIANCE_RATIO` of the principal variance
#: must lower the reduced objective ``Σ_j log s_j`` (twice the nats per sample). A strong bend's
#: swap explains most of the bent axis's variance and gains 2.4–6.2 on the 10-D clusters of
#: ``make_gaussian_data(curved=True)``; a parabola folded onto a thin axis explains a little of a
#: fan of trajectories. On the LASA shapes, where taking every such fold cost held-out recognition
#: (97.4 % to 91–93.6 %), two swaps pass this margin (gains 1.2 and 1.9) and recognition is unchanged.
THIN_SWAP_GAIN = 1.0

#: A Newton step of :func:`search_frames` whose predicted decrease of the reduced objective
#: (``Σ_j log s_j``, twice the nats per sample) is below this is not line-searched: the frame stays.
NEGLIGIBLE_GAIN = 1e-12


class FrameSearch(NamedTuple):
    """What :func:`search_frames` returns.

    Attributes
    ----------
    centers : array of shape (K, d)
    rotations : array of shape (K, d, d)
        Axes 2..d sorted by decreasing variance, each signed as the current frame's axis of the
        same rank.
    frame : CurvedMoments
        The exact frame moments at the returned frames.
    gain_share : array of shape (K,)
        The last search step's predicted gain of each component's EM objective (the best of the
        Newton and damped steps'), in units of its frame's sampling noise (:func:`frame_noise`): below 1, the step is within what fitting
        the frame's ``d`` numbers to noise would gain (0 where no step was taken).
    """

    centers: torch.Tensor
    rotations: torch.Tensor
    frame: CurvedMoments
    gain_share: torch.Tensor


def frame_noise(counts, n_points: float, n_free: int):
    """The sampling noise of each component's frame, in the reduced objective's units.

    Fitting ``n_free`` numbers to noise raises a log-likelihood by ``n_free / 2`` nats on average
    (half a χ² of ``n_free`` degrees of freedom); in the reduced objective (twice the nats per unit
    membership) of a component of ``n_k`` points that is ``n_free / n_k``. The points are the
    memberships in units of the mean sample weight (``n_points`` rows for ``Σ counts``), so the
    noise does not depend on the weights' scale.

    Parameters
    ----------
    counts : array of shape (K,)
        Summed memberships (times sample weights).
    n_points : float
        The number of rows the counts were summed over.
    n_free : int

    Returns
    -------
    array of shape (K,)
    """
    xp = namespace(counts)
    tiny = xp.finfo(counts.dtype).tiny
    points = counts * (n_points / clip_min(counts.sum(axis=0, keepdims=True), tiny))
    return n_free / clip_min(points, tiny)


#: The new axis j of :func:`search_frames` takes the sign of the current axis j where their cosine
#: exceeds this in magnitude, else the sign that makes its largest entry positive.
SIGN_CONTINUITY_DOT = 0.1

#: Largest number of free frame parameters (``d``) for which :func:`search_frames` forms the full
#: finite-difference Hessian.
FULL_HESSIAN_FREE = 12


class _SearchConstants(NamedTuple):
    stencil: torch.Tensor  # (S, d): value, +e_i, -e_i, e_i + e_j, times the step
    gradient: torch.Tensor  # (S, d): the central differences as a linear map of the stencil's values
    hessian: torch.Tensor  # (S, d·d): the second and mixed differences as one
    order: torch.Tensor  # (d-1, d): the axis orders that put each other axis first


@lru_cache(maxsize=64)
def _search_constants(n_features: int, dtype: torch.dtype, device: torch.device, stencil_step: float) -> _SearchConstants:
    """The finite-difference stencil and the linear maps from its values to the gradient and the
    Hessian (cached: they depend on d and the step alone)."""
    n_free = n_features
    eye = torch.eye(n_free, dtype=dtype, device=device)
    # The mixed differences take n_free²/2 candidates: beyond FULL_HESSIAN_FREE numbers the step uses
    # the Hessian's diagonal only (a scaled gradient step, still checked by the line search).
    if n_free <= FULL_HESSIAN_FREE:
        pairs = torch.triu_indices(n_free, n_free, offset=1, device=device)
    else:
        pairs = torch.zeros(2, 0, dtype=torch.long, device=device)
    stencil = torch.cat([torch.zeros(1, n_free, dtype=dtype, device=device), eye, -eye,
                         eye[pairs[0]] + eye[pairs[1]]]) * stencil_step
    n_points, h = stencil.shape[0], stencil_step
    plus, minus = 1 + torch.arange(n_free, device=device), 1 + n_free + torch.arange(n_free, device=device)
    gradient = torch.zeros(n_points, n_free, dtype=dtype, device=device)
    gradient[plus, torch.arange(n_free)] = 1.0 / (2 * h)
    gradient[minus, torch.arange(n_free)] = -1.0 / (2 * h)
    # f_ii = (f(+e_i) - 2 f(0) + f(-e_i)) / h², f_ij = (f(e_i + e_j) - f(+e_i) - f(+e_j) + f(0)) / h².
    hessian = torch.zeros(n_points, n_free, n_free, dtype=dtype, device=device)
    diagonal = torch.arange(n_free, device=device)
    hessian[plus, diagonal, diagonal] = 1.0 / h ** 2
    hessian[minus, diagonal, diagonal] = 1.0 / h ** 2
    hessian[0, diagonal, diagonal] = -2.0 / h ** 2
    for column, (i, j) in enumerate(pairs.T.tolist()):
        for row, sign in ((1 + 2 * n_free + column, 1.0), (1 + i, -1.0), (1 + j, -1.0), (0, 1.0)):
            hessian[row, i, j] += sign / h ** 2
            hessian[row, j, i] += sign / h ** 2
    axes = list(range(n_features))
    order = torch.tensor([[j] + axes[:j] + axes[j + 1:] for j in range(1, n_features)], device=device)
    return _SearchConstants(stencil, gradient, hessian.reshape(n_points, n_free * n_free), order)


@lru_cache(maxsize=64)
def _numpy_search_constants(n_features: int, stencil_step: float) -> _SearchConstants:
    """:func:`_search_constants` as float64 ndarrays (cached)."""
    return _SearchConstants(*(to_numpy(value) for value in _search_constants(
        n_features, torch.float64, torch.device("cpu"), stencil_step)))


def _constants_like(like, n_features: int, stencil_step: float) -> _SearchConstants:
    if isinstance(like, np.ndarray):
        return _numpy_search_constants(n_features, stencil_step)
    return _search_constants(n_features, like.dtype, like.device, stencil_step)


@lru_cache(maxsize=64)
def _fractions(fractions: tuple, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """A line-search round's step fractions as a (1, S, 1) tensor (cached)."""
    return torch.tensor(fractions, dtype=dtype, device=device)[None, :, None]


def _fractions_like(fractions: tuple, like):
    if isinstance(like, np.ndarray):
        return np.asarray(fractions, dtype=like.dtype)[None, :, None]
    return _fractions(fractions, like.dtype, like.device)


def _damped_steps(gradient, curvature, axes, lengths):
    """Levenberg–Marquardt steps ``-(|H| + λ I)⁻¹ g`` with ``λ = |g| / L`` for each length ``L``.

    Each step is at most ``L`` long (``|H|`` has the absolute eigenvalues of the Hessian ``H``, so
    the step descends where ``H`` is indefinite too); a long ``L`` gives the Newton step, a short
    one the gradient's direction.

    Parameters
    ----------
    gradient : array of shape (K, n)
    curvature : array of shape (K, n)
        The eigenvalues of the Hessian.
    axes : array of shape (K, n, n)
        Its eigenvectors (columns).
    lengths : array of shape (1, L, 1)

    Returns
    -------
    array of shape (K, L, n)
    """
    xp = namespace(gradient)
    size = clip_min(norm_last(gradient), xp.finfo(gradient.dtype).tiny)  # (K, 1)
    damping = size[:, :, None] / lengths  # (K, L, 1)
    along = gradient[:, None, :] @ axes  # (K, 1, n): g in the eigenbasis
    scaled = along / (xp.abs(curvature)[:, None, :] + damping)  # (K, L, n)
    return -(scaled @ axes.mT)


def search_frames(
    statistics,
    params: CurvedParameters,
    *,
    reg_covar: float,
    newton_steps: int = 1,
    stencil_step: float = 1e-3,
    max_step: float = 0.5,
    screen_axes: bool = True,
) -> FrameSearch:
    """Maximise the profile objective over every component's frame ``(R_k, C_k)``.

    After :func:`reduced_profile` only the principal axis (``d - 1`` angles) and the centre's
    position along it remain: ``d`` numbers per component, measured in units of the component's
    spreads (angle towards axis ``j`` in ``√(s_j/s_1)``, position in ``√s_1``), so the search does
    not depend on the data's units. Each Newton step evaluates the reduced objective of the
    statistics' local model on a finite-difference stencil (value, central second differences,
    mixed differences: all candidates of all components in one batched call) and solves for the
    step (a gradient step where the Hessian is not positive definite, at most ``max_step`` long).
    The line search then evaluates the exact objective at the Newton step's fractions
    (``statistics.line_search_rounds``), at damped steps ``-(|H| + λ I)⁻¹ g`` of the lengths
    ``statistics.damped_lengths`` (where the objective is far from quadratic over the Newton step)
    and, in the first step, at the best axis-choice proposal: every current axis whose variance is
    at least :data:`SWAP_VARIANCE_RATIO` of the principal one is proposed as the curved one, and a
    thinner one (down to :func:`thinnest_swap_ratio`) where it gains :data:`THIN_SWAP_GAIN`
    more (no local search turns ``r_1`` by 90° across the barrier between the choices). The best candidate is kept, so
    the objective never decreases (a generalised-EM step). Where the exact objective costs a pass
    over the samples, a step predicted to gain less than ``statistics.step_noise_share`` of its
    frame's sampling noise (:func:`frame_noise`) is not line-searched either.

    Parameters
    ----------
    statistics : MomentFrameStatistics or SampleFrameStatistics
        What the objective is evaluated on (:mod:`torchcgmm.kernels.frame_statistics`). The
        search runs in the namespace of ``params``: ndarrays with moment statistics held as
        ndarrays (:func:`moment_m_step` searches on the host), tensors otherwise.
    params : CurvedParameters
        Current parameters, centres relative to the statistics' shift.
    reg_covar : float
    newton_steps : int
        Newton steps (0: the frame moments at the current frames only).
    stencil_step : float
        Finite-difference step in the scaled coordinates.
    max_step : float
        Trust radius of a Newton step in the scaled coordinates.
    screen_axes : bool
        Evaluate the axis-choice proposals in the first step (False: the Newton steps only; the
        estimator screens them at intervals where they cost a pass, see
        :data:`~torchcgmm.mixture._curved_gaussian_mixture.AXIS_SCREEN_INTERVAL`).

    Returns
    -------
    FrameSearch
    """
    # In the statistics' namespace and dtype: ndarrays for moments on the host, tensors for passes.
    centers, rotations, variances = (value if isinstance(value, np.ndarray) else value.to(statistics.dtype)
                                     for value in (params.centers, params.rotations, params.variances))
    xp = namespace(centers)
    n_components, n_features = centers.shape
    if n_features == 1 or newton_steps == 0:
        return FrameSearch(centers, rotations, statistics.exact(centers, rotations), xp.zeros_like(centers[:, 0]))
    n_free = n_features
    tiny = xp.finfo(centers.dtype).tiny
    constants = _constants_like(centers, n_features, stencil_step)
    n_stencil = constants.stencil.shape[0]
    variances = clip_min(variances, tiny)
    pick = arange(n_components, centers)
    for iteration in range(newton_steps):
        # Steps are in units of the spreads: angle towards axis j in √(s_j/s_1), position in √s_1.
        ratio = xp.sqrt(variances[:, 1:] / variances[:, :1])[:, None, :]  # (K, 1, d-1)
        along = xp.sqrt(variances[:, None, :1]) * rotations[:, None, 0, :]  # (K, 1, d)

        def frames_at(steps):
            """Frames at scaled steps (K, S, n_free) from the current (centres, rotations)."""
            turns = _plane_rotations(steps[..., :-1] * ratio)  # (K, S, d, d)
            turned = (turns.reshape(n_components, -1, n_features) @ rotations).reshape(turns.shape)
            return centers[:, None] + steps[..., -1:] * along, turned

        model = statistics.local_model(centers, rotations, reg_covar)
        moved, turned = frames_at(xp.broadcast_to(constants.stencil, (n_components,) + constants.stencil.shape))
        propose = iteration == 0 and screen_axes
        if propose:
            swapped = rotations[:, constants.order]  # (K, d-1, d, d): each other axis as the curved one
            if statistics.exact_model:  # the proposals in the stencil's batch
                moved = xp.concatenate([moved, xp.broadcast_to(centers[:, None], (n_components, n_features - 1, n_features))],
                                       axis=1)
                turned = xp.concatenate([turned, swapped], axis=1)
        local, correction = model(moved, turned)
        stencil_profile = reduced_profile(local, reg_covar)
        values = stencil_profile.value
        if propose and statistics.exact_model:
            proposed, values = values[:, n_stencil:], values[:, :n_stencil]
        if correction is not None:
            values = values + correction
        f0 = values[:, 0]
        values = xp.where(xp.isfinite(values), values, f0[:, None])
        gradient = values @ constants.gradient
        hessian = (values @ constants.hessian).reshape(n_components, n_free, n_free)
        # The Newton step where the Hessian is positive definite (from its eigen-decomposition, which
        # a non-finite Hessian skips), else a scaled gradient step.
        finite = xp.isfinite(values).all(axis=1)
        curvature, axes = xp.linalg.eigh(xp.where(finite[:, None, None], hessian, identity(n_free, hessian)))
        positive = finite & (curvature[:, 0] > 0)
        safe_curvature = xp.where(positive[:, None], curvature, 1.0)
        newton = -(axes @ ((gradient[:, None, :] @ axes)[:, 0, :] / safe_curvature)[:, :, None])[..., 0]
        descent = -gradient / clip_min(xp.abs(xp.linalg.diagonal(hessian)), 1.0)
        step = xp.where(positive[:, None] & xp.isfinite(newton).all(axis=1, keepdims=True), newton, descent)
        step = step * (max_step / clip_min(norm_last(step), max_step))
        if propose:
            # Which axis is the curved one: an axis of comparable spread, or a thinner one where
            # the swap gains much (a parabola folded onto a thin axis fits a few samples and does
            # not generalise, measured on LASA; a strong bend's chord is a thin axis).
            if statistics.exact_model:
                proposed_current = f0
            else:
                proposed = reduced_profile(statistics.proposals(
                    xp.broadcast_to(centers[:, None], (n_components, n_features, n_features)),
                    xp.concatenate([rotations[:, None], swapped], axis=1)), reg_covar).value
                proposed_current, proposed = proposed[:, 0], proposed[:, 1:]
            # An axis thinner than a quarter of the principal one must gain THIN_SWAP_GAIN more.
            comparable = variances[:, 1:] >= thinnest_swap_ratio(n_features) * variances[:, :1]
            margin = xp.where(variances[:, 1:] >= SWAP_VARIANCE_RATIO * variances[:, :1], 0.0, THIN_SWAP_GAIN)
            candidates = xp.where(comparable & xp.isfinite(proposed), proposed + margin, math.inf)
            best_swap = xp.argmin(candidates, axis=1)
            best_proposed = candidates[pick, best_swap]
            # A proposal is checked on the exact statistics only where it beats the current frame
            # on the proposals' statistics.
            eligible = best_proposed < proposed_current - statistics.proposal_margin
            propose = bool(eligible.any())
        # The line search on the exact statistics, in rounds of step fractions; a round only
        # evaluates the components that no earlier round improved. Fraction 0, the current frame,
        # is the model's first stencil point, where the model is exact.
        # (The current frame's moments are only carried where the statistics' exact evaluation is a
        # pass: they fill the components a round skips and give the new frame's moments.)
        current = None if statistics.exact_model else CurvedMoments(*(value[:, :1] for value in local))
        candidates = [(centers[:, None], rotations[:, None], current, f0[:, None],
                       stencil_profile.compressed[:, :1], stencil_profile.offsets[:, :1])]
        # A step whose predicted gain is negligible is not worth a pass (near convergence, rounding
        # alone decides whether it is kept), nor, where the exact objective is a pass, one within a
        # share of the frame's sampling noise (docs/design_measurements.md, "Frame steps within the noise").
        # The model's predicted gain is that of its best step: the Newton step's or, where the
        # Hessian is indefinite or the step overshoots, a damped one's.
        tried = step[:, None, :]
        if statistics.damped_lengths:
            damped = _damped_steps(gradient, curvature, axes, _fractions_like(statistics.damped_lengths, centers))
            tried = xp.concatenate([tried, damped], axis=1)
        predicted = xp.amax(-(tried * gradient[:, None, :]).sum(axis=2) - 0.5 * ((tried @ hessian) * tried).sum(axis=2),
                            axis=1)
        noise = frame_noise(statistics.counts, statistics.n_points, n_free)
        gain_share = clip_min(predicted, 0.0) / noise
        pending = (predicted > NEGLIGIBLE_GAIN) & (gain_share > statistics.step_noise_share)
        if propose:
            pending = pending | eligible
        rounds = [_fractions_like(fractions, centers) * step[:, None, :] for fractions in statistics.line_search_rounds]
        if statistics.damped_lengths:
            if statistics.damped_round:
                rounds.append(damped)
            else:
                rounds[-1] = xp.concatenate([rounds[-1], damped], axis=1)
        for round_index, round_steps in enumerate(rounds):
            if not bool(pending.any()):
                break
            moved, turned = frames_at(round_steps)
            n_steps = round_steps.shape[1]
            valid = xp.broadcast_to(pending[:, None], (n_components, n_steps))
            if round_index == 0 and propose:
                moved = xp.concatenate([moved, centers[:, None]], axis=1)
                turned = xp.concatenate([turned, swapped[pick, best_swap][:, None]], axis=1)
                valid = xp.concatenate([valid, eligible[:, None]], axis=1)
            # Statistics whose exact evaluation is cheap evaluate every component, and so does a
            # pass for more than half of them: gathering their memberships would cost more than
            # the other components' share of the pass (the others' values are masked below).
            n_pending = int(pending.sum())
            components = None if statistics.exact_model or 2 * n_pending > n_components else xp.where(pending)[0]
            if components is None:
                frames = statistics.exact(moved, turned)
            else:
                evaluated = statistics.exact(moved[components], turned[components], components)
                filled = []
                for base, value in zip(current, evaluated):
                    merged = copy(xp.broadcast_to(base, (n_components, moved.shape[1]) + tuple(base.shape[2:])))
                    merged[components] = value
                    filled.append(merged)
                frames = CurvedMoments(*filled)
            profile = reduced_profile(frames, reg_covar)
            values = xp.where(valid & xp.isfinite(profile.value), profile.value, math.inf)
            if statistics.fractions_in_order and n_steps > 1 and round_index < len(statistics.line_search_rounds):
                # A fraction counts only where the round's earlier ones did not improve (as if each
                # had a round of its own); the proposal column, if any, is not a fraction. (A
                # round of damped steps, all in one pass, keeps the best of them.)
                columns, improved = [], None
                for index in range(n_steps):
                    column = values[:, index]
                    if improved is not None:
                        column = xp.where(improved, math.inf, column)
                    improved = (column < f0) if improved is None else improved | (column < f0)
                    columns.append(column[:, None])
                values = xp.concatenate(columns + [values[:, n_steps:]], axis=1)
            candidates.append((moved, turned, None if statistics.exact_model else frames, values, profile.compressed,
                               profile.offsets))
            pending = pending & ~(values < f0[:, None]).any(axis=1)
        moved, turned = (xp.concatenate([c[i] for c in candidates], axis=1) for i in (0, 1))
        scores, compressed, offsets = (xp.concatenate([c[i] for c in candidates], axis=1) for i in (3, 4, 5))
        scores = xp.where(xp.isfinite(scores), scores, math.inf)
        best = xp.argmin(scores, axis=1)
        chosen = None if statistics.exact_model else CurvedMoments(
            *(xp.concatenate(parts, axis=1)[pick, best] for parts in zip(*(c[2] for c in candidates))))
        new_centers, new_rotations, new_frame = _closed_form_frames(
            rotations, moved[pick, best], turned[pick, best], compressed[pick, best], offsets[pick, best], chosen)
        ok = (xp.isfinite(scores[pick, best]) & xp.isfinite(new_rotations.reshape(n_components, -1)).all(axis=1)
              & xp.isfinite(new_centers).all(axis=1))
        centers = xp.where(ok[:, None], new_centers, centers)
        rotations = xp.where(ok[:, None, None], new_rotations, rotations)
        frame = new_frame if new_frame is not None and bool(ok.all()) else statistics.exact(centers, rotations)
        variances = clip_min(xp.linalg.diagonal(frame.second), tiny)
    return FrameSearch(centers, rotations, frame, gain_share)


def _closed_form_frames(rotations, frame_centers, frame_rotations, compressed, offsets, chosen: CurvedMoments | None):
    """The frames :func:`reduced_profile` solves in closed form at the chosen candidate frames.

    Axes 2..d become the eigenvectors of ``B_⊥`` (decreasing variance) and the centre moves by
    the optimal offset across ``r_1``; the frame moments follow by the same change of frame,
    ``u' = Q(u - (0, δ))`` with ``Q = diag(1, Vᵀ)``, with no pass over the samples.

    Parameters
    ----------
    rotations : array of shape (K, d, d)
        The current frames' rotations (the new axes take their signs).
    frame_centers : array of shape (K, d)
    frame_rotations : array of shape (K, d, d)
        The chosen candidate frame of each component.
    compressed : array of shape (K, d-1, d-1)
    offsets : array of shape (K, d-1)
        :class:`ReducedProfile`'s ``B_⊥`` and centre offsets at the candidates.
    chosen : CurvedMoments with leading dimension K, or None
        The candidates' frame moments (None: the new frames' moments are not derived).

    Returns
    -------
    centers : array of shape (K, d)
    rotations : array of shape (K, d, d)
    frame : CurvedMoments or None
        The frame moments at the returned frames (None where ``chosen`` is).
    """
    xp = namespace(frame_rotations)
    n_components, n_features = frame_centers.shape
    pick = arange(n_components, frame_centers)
    vectors = flip_last(xp.linalg.eigh(compressed)[1])
    axes = vectors.mT @ frame_rotations[:, 1:]  # (K, d-1, d)
    # Sign continuity: each new axis points the way the current frame's axis of the same rank
    # does, or where the two are nearly orthogonal (the ranks changed), its entry of largest
    # magnitude is positive; so no result depends on the eigen-solver's sign convention.
    dots = (axes * rotations[:, 1:]).sum(axis=-1)  # (K, d-1)
    largest = xp.argmax(xp.abs(axes), axis=-1)
    entries = axes[pick[:, None], arange(n_features - 1, axes)[None, :], largest]
    signs = xp.where(xp.where(xp.abs(dots) > SIGN_CONTINUITY_DOT, dots, entries) < 0, -1.0, 1.0)
    vectors, axes = vectors * signs[:, None, :], axes * signs[..., None]
    new_rotations = xp.concatenate([frame_rotations[:, :1], axes], axis=1)
    new_centers = frame_centers + (offsets[:, None, :] @ frame_rotations[:, 1:, :])[:, 0]
    if chosen is None:
        return new_centers, new_rotations, None
    Q = xp.zeros_like(frame_rotations)
    Q[:, 0, 0] = 1.0
    Q[:, 1:, 1:] = vectors.mT
    delta = xp.concatenate([xp.zeros_like(offsets[:, :1]), offsets], axis=1)
    moved_mean = chosen.mean - delta
    outer = chosen.mean[:, :, None] * delta[:, None, :]
    moved_second = chosen.second - outer - outer.mT + delta[:, :, None] * delta[:, None, :]
    moved_cubic = chosen.cubic - chosen.second[:, :1, 0] * delta
    return new_centers, new_rotations, CurvedMoments((Q @ moved_mean[..., None])[..., 0], Q @ moved_second @ Q.mT,
                                                     (Q @ moved_cubic[..., None])[..., 0], chosen.quartic)


#: Largest number of features for which :func:`moment_m_step` runs on the host in NumPy (beyond it,
#: in torch beside the sums; docs/design_measurements.md, "The moment M-step on the host").
HOST_SEARCH_FEATURES = 6


def frame_closed_form(frame: CurvedMoments, counts, params: CurvedParameters, *, reg_covar: float,
                      variance_update: str = "diagonal") -> CurvedParameters:
    """``a_k`` and ``S_k`` in closed form at fixed frames ``(R_k, C_k)`` (Eqs. 4.10, 4.13).

    ``a_k`` is bounded (:func:`~torchcgmm.kernels.em.curved_curvatures`) and 0 for a component
    of fewer than ``2(d + 1)`` points: a parabola through them interpolates rather than estimates
    (as a rotation needs ``d + 1`` points).

    Parameters
    ----------
    frame : CurvedMoments
        At the frames of ``params``, normalised by ``n_k + 10 ε``.
    counts : array of shape (K,)
        ``n_k``.
    params : CurvedParameters
        The frames, and the curvatures kept where ``E[u_1⁴]`` vanishes; in the units of ``frame``.
    reg_covar : float
    variance_update : {"diagonal", "eigen"}

    Returns
    -------
    CurvedParameters
        ``params`` with the new variances and curvatures (not yet frozen).
    """
    variances, curvatures = _variances_and_curvatures(frame, counts, params.curvatures, reg_covar, variance_update)
    return params._replace(variances=variances, curvatures=curvatures)


def bends(counts, n_features: int):
    """Which components may bend: those of at least ``2(d + 1)`` points (summed memberships).

    Through fewer points a parabola interpolates rather than estimates (as a rotation needs
    ``d + 1`` points), so the profile M-steps, on moments and on samples, keep the others flat
    (``a_k = 0``) in the flat Gaussian's optimal frame (:func:`flat_frames`).

    Parameters
    ----------
    counts : array of shape (K,)
    n_features : int

    Returns
    -------
    array of bool, shape (K,)
    """
    return counts >= 2 * (n_features + 1)


def flat_frames(means, covariances, centers, rotations, flat):
    """The optimal frames of the components that stay flat: their weighted mean and the
    eigenvectors of their covariance by decreasing variance, each axis's sign following the
    current one (Eqs. 4.6–4.8 with ``a_k = 0``: a Gaussian's maximum-likelihood frame).

    With ``a_k`` fixed at 0 the profile objective over the frame is the flat Gaussian's, so this
    frame is its maximiser; the frame search, whose objective profiles the curvature out, would
    fit a parabola through the few points instead and can move the centre far along ``r_1``
    (docs/design_measurements.md, "Tiny components' frames"). A component whose moments give no
    finite frame keeps its own.

    Parameters
    ----------
    means : array of shape (K, d)
        The memberships' weighted means, about the same shift as ``centers``; tensors or
        ndarrays (the result is in the same namespace).
    covariances : array of shape (K, d, d)
        Their weighted covariances.
    centers : array of shape (K, d)
        The current centres.
    rotations : array of shape (K, d, d)
        Rows are the axes.
    flat : array of bool, shape (K,)
        The components to set (:func:`bends` is False for them).

    Returns
    -------
    centers : array of shape (K, d)
    rotations : array of shape (K, d, d)
    """
    xp = namespace(centers)
    _, axes = continuous_rotations(torch.as_tensor(covariances), match=False)
    axes = to_numpy(axes) if is_numpy(centers) else axes
    signs = xp.where((axes * rotations).sum(axis=-1) < 0, -1.0, 1.0)  # (K, d): each axis's sign, kept
    axes = axes * signs[..., None]
    ok = flat & xp.isfinite(means).all(axis=1) & xp.isfinite(axes.reshape(axes.shape[0], -1)).all(axis=1)
    return xp.where(ok[:, None], means, centers), xp.where(ok[:, None, None], axes, rotations)


def _variances_and_curvatures(frame: CurvedMoments, counts, previous, reg_covar: float, variance_update: str):
    """:func:`frame_closed_form`'s ``S`` and ``a`` (``previous``: the curvatures kept where
    ``E[u_1⁴]`` vanishes)."""
    xp = namespace(frame.quartic)
    n_features = previous.shape[-1]
    curvatures = curved_curvatures(frame, previous, reg_covar=reg_covar)
    curvatures = xp.where(bends(counts, n_features)[:, None], curvatures, 0.0)
    return curved_variances(frame, curvatures, reg_covar, variance_update), curvatures


class FixedFrameUpdate(NamedTuple):
    """:func:`fixed_frame_update`'s result: tensors, whatever the sums' namespace."""

    counts: torch.Tensor  # (K,): n_k of the sums
    variances: torch.Tensor  # (K, d)
    curvatures: torch.Tensor  # (K, d)


def fixed_frame_update(sums: FrameMomentSums, variances, curvatures, *, empty: float, reg_covar: float,
                       variance_update: str = "diagonal") -> FixedFrameUpdate:
    """``a_k`` and ``S_k`` in closed form at the frames of ``sums`` (:func:`frame_closed_form`),
    kept where a component holds at most ``empty`` mass or its update is not finite.

    ``partial_fit`` runs this once per batch round between frame searches; with a batch of one
    sample it is most of a sample's work. On the CPU it runs in NumPy (on views of the tensors, or
    on sums the caller kept in NumPy): it is about 60 operations on ``(K, d)`` arrays, and torch's
    dispatch costs several times NumPy's per operation (docs/design_measurements.md, "The
    fixed-frame step on the host"). The diagonal update uses ``+``, ``−``, ``×``, ``÷`` and ``√``
    only, so both give the same bits (the ``"eigen"`` update takes torch's ``eigh`` in either case).

    Parameters
    ----------
    sums : FrameMomentSums
        At the components' frames (standardised units); packed in a tensor or an ndarray.
    variances, curvatures : torch.Tensor or ndarray of shape (K, d)
        The current ones, kept where the update is not taken.
    empty : float
        The mass at or below which a component keeps its parameters.
    reg_covar : float
    variance_update : {"diagonal", "eigen"}

    Returns
    -------
    FixedFrameUpdate
    """
    host = is_numpy(sums.packed) or sums.packed.device.type == "cpu"
    if host:
        sums = sums if is_numpy(sums.packed) else FrameMomentSums(sums.packed.detach().numpy())
        variances, curvatures = (value if is_numpy(value) else value.detach().numpy() for value in (variances, curvatures))
    xp = namespace(sums.packed)
    counts = sums.counts
    # An update that is not finite is not taken (below): NumPy need not warn of it, as torch does not.
    with np.errstate(all="ignore"):
        new_variances, new_curvatures = _variances_and_curvatures(sums.normalised(), counts, curvatures, reg_covar,
                                                                  variance_update)
    finite = xp.isfinite(xp.concatenate([new_variances, new_curvatures], axis=1)).all(axis=1)
    keep = ((counts > empty) & finite)[:, None]
    variances, curvatures = xp.where(keep, new_variances, variances), xp.where(keep, new_curvatures, curvatures)
    if host:
        return FixedFrameUpdate(torch.from_numpy(counts), torch.from_numpy(variances), torch.from_numpy(curvatures))
    return FixedFrameUpdate(counts, variances, curvatures)


def moment_m_step(
    packed_sums: torch.Tensor,
    params: CurvedParameters,
    *,
    reg_covar: float,
    variance_update: str = "diagonal",
    empty_threshold: float = 0.0,
    match_axes: bool = True,
    frame_steps: int = 1,
    scale: float = 1.0,
    host_search: bool | None = None,
    search: bool = True,
) -> CurvedMStep:
    """The profile M-step of the full EM from raw moment sums alone (the compute step).

    The frame ``(R_k, C_k)`` maximises the EM objective with ``a_k`` and ``S_k`` profiled out
    (:func:`search_frames`), then ``a_k`` (Eq. 4.13, bounded, and 0 for a component of fewer than
    ``2(d + 1)`` points) and ``S_k`` (Eq. 4.10) follow in closed form. With posterior memberships
    and ``"diagonal"`` variances every block is maximised or improved, so the log-likelihood never
    decreases.

    Parameters
    ----------
    packed_sums : torch.Tensor of shape (K, C(d+4, 4))
        :func:`~torchcgmm.kernels.moments.raw_moment_sums` of the memberships, about a shift
        ``c`` and divided by ``scale`` (``y = (x - c) / scale``).
    params : CurvedParameters
        Current parameters with centres relative to ``c`` (original units).
    reg_covar : float
        In original units (squared).
    variance_update : {"diagonal", "eigen"}
    empty_threshold : float
        Components with ``Σ r < empty_threshold`` are frozen.
    match_axes : bool
        False right after an initialisation whose frames all components share: each component
        then starts from its own weighted mean and principal axes.
    frame_steps : int
    scale : float
        The isotropic scale the sums were taken in (an exact change of units for a curved
        Gaussian: ``C → C / scale``, ``s → s / scale²``, ``a → a · scale``).
    host_search : bool, optional
        Run the step in NumPy on the host (``True``) or in torch beside the sums (``False``);
        by default on the host up to :data:`HOST_SEARCH_FEATURES` features.
    search : bool
        Whether to search the frames. False (with ``match_axes``) keeps each principal axis
        ``r_1`` and the centre's position along it and solves the rest of the frame in closed
        form (:func:`refit_minor_axes`), for frames that the last search found settled.

    Returns
    -------
    CurvedMStep
        The parameters (centres relative to ``c``, in original units) and the search's
        :attr:`FrameSearch.gain_share` (None where the frames were not searched), as tensors.
    """
    # Small steps run in NumPy on the host: the inputs are the (K, C(d+4, 4)) sums alone, and at
    # small d the frame search is a few hundred operations on arrays of a few numbers each, whose
    # cost is the dispatch of each operation (a torch call or a device launch), not its arithmetic.
    # Larger d have (K, S, (d+1)², (d+1)²) contractions, which torch's batched GEMMs do faster.
    n_features = params.centers.shape[1]
    host = host_search if host_search is not None else n_features <= HOST_SEARCH_FEATURES
    if host:
        current = CurvedParameters(*(to_numpy(value).astype(np.float64) for value in params))
        packed = to_numpy(packed_sums).astype(np.float64)
    else:
        current = CurvedParameters(*(value.to(packed_sums.dtype) for value in params))
        packed = packed_sums
    # Nothing here is differentiated: in torch, inference mode spares the autograd bookkeeping.
    with torch.inference_mode(), np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        raw = unpack_moments(packed, n_features)
        reg = reg_covar / scale ** 2
        scaled = current.in_units(scale)
        if not match_axes:
            means, covariances = moment_covariance(raw)
            variances, rotations = continuous_rotations(torch.as_tensor(covariances), torch.as_tensor(scaled.rotations),
                                                        match=False)
            if host:
                variances, rotations = to_numpy(variances), to_numpy(rotations)
            scaled = scaled._replace(centers=means, rotations=rotations, variances=clip_min(variances, 0.0) + reg)
        statistics = MomentFrameStatistics(raw)
        if search or not match_axes or n_features == 1:  # (one feature: no minor axes, the frame is exact)
            centers, rotations, frame, gain_share = search_frames(statistics, scaled, reg_covar=reg,
                                                                  newton_steps=frame_steps)
        else:
            centers, rotations, frame = refit_minor_axes(statistics.exact(scaled.centers, scaled.rotations),
                                                         scaled.centers, scaled.rotations, reg)
            gain_share = None
        flat = ~bends(raw.counts, n_features)
        if bool(flat.any()):
            centers, rotations = flat_frames(*moment_covariance(raw), centers, rotations, flat)
            frame = statistics.exact(centers, rotations)
        new = frame_closed_form(frame, raw.counts, scaled._replace(centers=centers, rotations=rotations),
                                reg_covar=reg, variance_update=variance_update).in_units(1.0 / scale)
        new = freeze_components(raw.counts > empty_threshold, new, current)
    # Ordinary tensors (outside inference mode) in the parameters' device and dtype.
    if host:
        new = CurvedParameters(*(to_torch(value, params.centers).to(params.centers.dtype) for value in new))
        gain_share = None if gain_share is None else to_torch(gain_share, params.centers)
    else:
        new = CurvedParameters(*(value.to(params.centers.dtype).clone() for value in new))
        gain_share = None if gain_share is None else gain_share.clone()
    return CurvedMStep(new, gain_share)
