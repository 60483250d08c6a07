"""Regression from mixtures: GMR for flat components and CGMR's ridge points (Alg. 5,
Eqs. 7.3–7.14; docs/concepts.md, "Regression").

Every function is batched over queries ``T (Q, d_in)`` and components ``K``; ``input_dims`` and
``output_dims`` split the ``d`` joint dimensions (docs/concepts.md, "Regression": default input column 0, time).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from .curved import curved_mean_and_covariance
from .polynomial import cubic_outer_roots


def split_dims(input_dims, n_features: int, device=None):
    """Index tensors of the input and output dimensions."""
    inputs = torch.as_tensor(list(input_dims), dtype=torch.long, device=device)
    mask = torch.ones(n_features, dtype=torch.bool, device=device)
    mask[inputs] = False
    return inputs, torch.nonzero(mask).flatten()


def gaussian_conditioning(means: torch.Tensor, covariances: torch.Tensor, inputs, outputs):
    """Blocks of each component's conditional ``x_out | x_in``.

    Parameters
    ----------
    means : torch.Tensor of shape (K, d)
    covariances : torch.Tensor of shape (K, d, d)
    inputs, outputs : torch.Tensor of int64

    Returns
    -------
    input_means : (K, d_in)
    input_covariances : (K, d_in, d_in)
    gains : (K, d_out, d_in)
        ``Σ_oi Σ_ii⁻¹``.
    output_means : (K, d_out)
    conditional_covariances : (K, d_out, d_out)
        ``Σ_oo - Σ_oi Σ_ii⁻¹ Σ_io``.
    """
    s_ii = covariances[:, inputs][:, :, inputs]
    s_oi = covariances[:, outputs][:, :, inputs]
    s_oo = covariances[:, outputs][:, :, outputs]
    gains = torch.linalg.solve(s_ii, s_oi.mT).mT
    conditional = s_oo - gains @ s_oi.mT
    return means[:, inputs], s_ii, gains, means[:, outputs], 0.5 * (conditional + conditional.mT)


def _gaussian_log_density(T, means, covariances):
    """``log N(t_q | μ_k, Σ_k)`` of shape (Q, K) for small d (Cholesky per component)."""
    cholesky = torch.linalg.cholesky(covariances)
    diff = T[:, None, :] - means[None]
    solved = torch.linalg.solve_triangular(cholesky[None].expand(T.shape[0], -1, -1, -1), diff[..., None], upper=False)
    mahalanobis = solved.squeeze(-1).square().sum(dim=-1)
    log_det = 2.0 * torch.diagonal(cholesky, dim1=-2, dim2=-1).log().sum(dim=-1)
    return -0.5 * (mahalanobis + log_det + means.shape[1] * math.log(2.0 * math.pi))


def gmr_predict(T, weights, means, covariances, input_dims, covariance: str | None = "exact"):
    """Gaussian mixture regression (Calinon; docs/concepts.md, "Regression").

    ``h_k(t) ∝ π_k N(t | μ_k,i, Σ_k,ii)``, ``μ_k(t) = μ_k,o + Σ_k,oi Σ_k,ii⁻¹ (t - μ_k,i)``,
    ``ŝ(t) = Σ_k h_k μ_k(t)``.

    Parameters
    ----------
    T : torch.Tensor of shape (Q, d_in)
    weights : torch.Tensor of shape (K,)
    means : torch.Tensor of shape (K, d)
    covariances : torch.Tensor of shape (K, d, d)
    input_dims : sequence of int
    covariance : {"exact", "calinon", None}
        ``"exact"``: the mixture's moment ``Σ h (Σ̂ + μ μᵀ) - ŝ ŝᵀ``; ``"calinon"``: ``Σ h² Σ̂``.

    Returns
    -------
    mean : torch.Tensor of shape (Q, d_out)
    covariance : torch.Tensor of shape (Q, d_out, d_out) or None
    responsibilities : torch.Tensor of shape (Q, K)
    """
    inputs, outputs = split_dims(input_dims, means.shape[1], means.device)
    mu_i, s_ii, gains, mu_o, conditional = gaussian_conditioning(means, covariances, inputs, outputs)
    log_h = weights.log() + _gaussian_log_density(T, mu_i, s_ii)
    h = torch.softmax(log_h, dim=1)
    component_means = mu_o[None] + torch.einsum("koi,qki->qko", gains, T[:, None, :] - mu_i[None])
    mean = torch.einsum("qk,qko->qo", h, component_means)
    if covariance is None:
        return mean, None, h
    if covariance == "calinon":
        cov = torch.einsum("qk,koe->qoe", h.square(), conditional)
    else:
        second = conditional[None] + component_means[..., :, None] * component_means[..., None, :]
        cov = torch.einsum("qk,qkoe->qoe", h, second) - mean[:, :, None] * mean[:, None, :]
    return mean, cov, h


def curved_ridge(
    T,
    centers,
    rotations,
    variances,
    curvatures,
    input_dims,
    *,
    max_iter: int = 50,
    tol: float = 1e-10,
):
    """Each component's conditional maximum ``ŝ_k(t) = argmin_s ½ zᵀ S⁻¹ z``, ``z = f_k((t, s))``.

    Damped Newton (docs/concepts.md, "Regression"): with ``y = R(x - C)``, ``J = I + 2 y_1 a e_1ᵀ`` and ``q = S⁻¹ z``, the
    gradient in ``y`` is ``Jᵀ q`` and the Hessian ``Jᵀ S⁻¹ J + 2 (aᵀq) e_1 e_1ᵀ``; in ``s`` both are
    taken through ``R[:, out]``. Starts at the flat conditional mean (curvature ignored); adds
    ``μ I`` with ``μ = max(0, -λ_min) + ε`` when the Hessian is not positive definite; the step
    length is the first of 1, ½, …, 1/64 that lowers the cost (all tried at once). All queries ×
    components are one tensor program.

    Parameters
    ----------
    T : torch.Tensor of shape (Q, d_in)
    centers, rotations, variances, curvatures
        The CGMM's parameters (docs/concepts.md, "Conventions").
    input_dims : sequence of int
    max_iter : int
    tol : float
        Converged when the step is below ``tol (1 + ‖s‖)``.

    Returns
    -------
    ridge : torch.Tensor of shape (Q, K, d_out)
    hessian : torch.Tensor of shape (Q, K, d_out, d_out)
        Of the cost in ``s`` at the returned points.
    cost : torch.Tensor of shape (Q, K)
    converged : torch.Tensor of shape (Q, K), bool
    """
    n_features = centers.shape[1]
    inputs, outputs = split_dims(input_dims, n_features, centers.device)
    # Flat conditional mean of Σ = Rᵀ S R as the start.
    flat_covariances = rotations.mT @ (variances[:, :, None] * rotations)
    mu_i, _, gains, mu_o, _ = gaussian_conditioning(centers, flat_covariances, inputs, outputs)
    s = mu_o[None] + torch.einsum("koi,qki->qko", gains, T[:, None, :] - mu_i[None])
    output_rotation = rotations[:, :, outputs]  # ∂y/∂s: (K, d, d_out)
    # y = R (x - C) = R[:, in] t + R[:, out] s - R C; the t part is fixed per (query, component).
    fixed = torch.einsum("kji,qi->qkj", rotations[:, :, inputs], T) - torch.einsum("kji,ki->kj", rotations, centers)
    eye = torch.eye(len(outputs), dtype=T.dtype, device=T.device)
    alphas = 0.5 ** torch.arange(7, dtype=T.dtype, device=T.device)

    def costs(points):  # points (Q, K, A, d_out) -> (Q, K, A)
        y = fixed[:, :, None, :] + torch.einsum("kjo,qkao->qkaj", output_rotation, points)
        z = y + curvatures[:, None, :] * y[..., :1].square()
        return 0.5 * (z.square() / variances[:, None, :]).sum(-1)

    def derivatives(points):  # gradient (Q, K, d_out), Hessian (Q, K, d_out, d_out), cost (Q, K)
        y = fixed + torch.einsum("kjo,qko->qkj", output_rotation, points)
        y1 = y[..., 0]
        z = y + curvatures * y1[..., None].square()
        q = z / variances
        jacobian = torch.eye(n_features, dtype=T.dtype, device=T.device).expand(*y.shape[:2], -1, -1).clone()
        jacobian[..., :, 0] += 2.0 * y1[..., None] * curvatures
        hessian_y = torch.einsum("qkji,kj,qkjl->qkil", jacobian, 1.0 / variances, jacobian)
        hessian_y[..., 0, 0] += 2.0 * (curvatures * q).sum(-1)
        gradient = torch.einsum("kio,qkji,qkj->qko", output_rotation, jacobian, q)  # R_outᵀ Jᵀ q
        hessian = torch.einsum("kjo,qkjl,klp->qkop", output_rotation, hessian_y, output_rotation)
        return gradient, hessian, 0.5 * (z * q).sum(-1)

    converged = torch.zeros(s.shape[:2], dtype=torch.bool, device=T.device)
    for _ in range(max_iter):
        gradient, hessian, current = derivatives(s)
        smallest = torch.linalg.eigvalsh(hessian)[..., 0]
        scale = torch.diagonal(hessian, dim1=-2, dim2=-1).abs().mean(-1) + torch.finfo(T.dtype).eps
        damping = torch.where(smallest > 1e-12 * scale, 0.0, 1e-6 * scale - smallest)
        step = -torch.linalg.solve(hessian + damping[..., None, None] * eye, gradient[..., None])[..., 0]
        trial = costs(s[:, :, None, :] + alphas[:, None] * step[:, :, None, :])
        better = trial < current[..., None]
        first = better.to(torch.int8).argmax(-1)  # first step length that lowers the cost
        length = torch.where(better.any(-1), alphas[first], 0.0)
        update = length[..., None] * step
        update = torch.where(torch.isfinite(update).all(-1, keepdim=True), update, 0.0)
        s = s + update
        converged = update.norm(dim=-1) <= tol * (1.0 + s.norm(dim=-1))
        if bool(converged.all()):
            break
    _, hessian, cost = derivatives(s)
    return s, hessian, cost, converged


class RidgeModel(NamedTuple):
    """What :func:`ridge_points` needs of a mixture's parameters, computed without the queries
    (:func:`ridge_model`; the symbols of :func:`ridge_points`)."""

    center_inputs: torch.Tensor  # (K, d_in)
    center_outputs: torch.Tensor  # (K, d_out)
    M: torch.Tensor  # (K, d_out, d_out): Bᵀ D B
    M_inv: torch.Tensor  # (K, d_out, d_out)
    log_det_M: torch.Tensor  # (K,)
    b1: torch.Tensor  # (K, d_out)
    m: torch.Tensor  # (K, d_out): Bᵀ D a
    Mb1: torch.Tensor  # (K, d_out): M⁻¹ b_1
    Fa: torch.Tensor  # (K, d_out): M⁻¹ Bᵀ D a
    FL: torch.Tensor  # (K, d_out, d_in): M⁻¹ Bᵀ D L
    gains: torch.Tensor  # (K, 5 + d_in, d_in): the query terms' rows (e_1 - g, e_1, D a, b_1ᵀ F, mᵀ F) L and G⁻¹
    bent: torch.Tensor  # (K, d_in): ĝ = G⁻¹ Lᵀ a
    p2: torch.Tensor  # (K,)
    gamma: torch.Tensor  # (K,)
    free: torch.Tensor  # (K,) bool: β > 0 (the principal axis is not in the input space)
    all_free: bool
    safe_beta: torch.Tensor  # (K,): β, or 1 where not free
    aDa: torch.Tensor  # (K,): aᵀ D a
    Fa_b1: torch.Tensor  # (K,)
    Fa_m: torch.Tensor  # (K,)
    Mb1_m: torch.Tensor  # (K,)
    G11: torch.Tensor  # (K,): of G = Uᵀ M⁻¹ U, U = [b_1, m] (the Hessian's rank-2 update, RidgePoints)
    G12: torch.Tensor  # (K,)
    det_G: torch.Tensor  # (K,)


def ridge_model(centers, rotations, variances, curvatures, input_dims) -> RidgeModel:
    """The query-independent part of :func:`ridge_points`, for the parameters of a CGMM.

    Parameters as :func:`curved_ridge` (without ``T``).

    Returns
    -------
    RidgeModel
    """
    n_components, n_features = centers.shape
    inputs, outputs = split_dims(input_dims, n_features, centers.device)
    D = 1.0 / variances  # (K, d)
    B = rotations[:, :, outputs]  # (K, d, d_out)
    L = rotations[:, :, inputs]  # (K, d, d_in)
    M = B.mT @ (D[:, :, None] * B)  # (K, d_out, d_out)
    # M = Bᵀ D B is positive definite: one Cholesky factor gives M⁻¹ and log |M| (for the Laplace weight).
    M_factor = torch.linalg.cholesky(M)
    M_inv = torch.cholesky_inverse(M_factor)
    log_det_M = 2.0 * torch.diagonal(M_factor, dim1=-2, dim2=-1).log().sum(-1)
    F = M_inv @ (B.mT * D[:, None, :])  # M⁻¹ Bᵀ D: (K, d_out, d)
    b1 = B[:, 0, :]  # (K, d_out)
    Mb1 = (M_inv @ b1[:, :, None])[..., 0]
    beta = (b1 * Mb1).sum(-1)  # (K,)
    g = D * (B @ Mb1[:, :, None])[..., 0]  # D B M⁻¹ b1: (K, d)
    a = curvatures
    gamma = (g * a).sum(-1)
    Fa = (F @ a[:, :, None])[..., 0]  # (K, d_out)
    Da = D * a
    free = beta > torch.finfo(centers.dtype).eps * torch.diagonal(M_inv, dim1=-2, dim2=-1).sum(-1)
    safe_beta = torch.where(free, beta, torch.ones_like(beta))
    # P = D - D B M⁻¹ Bᵀ D = L N⁻¹ Lᵀ with N = Lᵀ S L (the complement of D^½ B is D^-½ L, as
    # Bᵀ L = 0), so with N = G Gᵀ and Lᵀ L = I: wᵀ P w = |G⁻¹ Lᵀ w|², and for w = y_0 + a τ²
    # (Lᵀ y_0 = Δ) that is |G⁻¹ Δ + ĝ τ²|² with ĝ = G⁻¹ Lᵀ a: p_0, p_1, p_2 in d_in numbers.
    whitening = torch.linalg.solve_triangular(
        torch.linalg.cholesky(L.mT @ (variances[:, :, None] * L)),
        torch.eye(L.shape[-1], dtype=L.dtype, device=L.device).expand(n_components, -1, -1), upper=False)  # G⁻¹
    bent = (whitening @ (L.mT @ a[:, :, None]))[..., 0]  # ĝ: (K, d_in)
    # Per query, in Δ = t - C_in: y_0 = L Δ - B C_out, and since (e_1 - g)ᵀ B = 0 and F B = I,
    # every query term is linear in Δ: α | (L Δ)_1 | aᵀ D L Δ | b_1ᵀ F L Δ | mᵀ F L Δ | G⁻¹ Δ from one
    # (K, 5 + d_in, d_in) matrix of gains, with no cancellation against the centres.
    m = (B.mT @ Da[:, :, None])[..., 0]  # Bᵀ D a: (K, d_out)
    U = torch.stack([b1, m], dim=-1)  # (K, d_out, 2)
    G = U.mT @ M_inv @ U  # (K, 2, 2), symmetric
    G12 = 0.5 * (G[:, 0, 1] + G[:, 1, 0])
    first_axis = torch.zeros_like(D)
    first_axis[:, 0] = 1.0
    rows = torch.cat([(first_axis - g)[:, None], first_axis[:, None], Da[:, None],
                      b1[:, None] @ F, m[:, None] @ F], dim=1)  # (K, 5, d)
    gains = torch.cat([rows @ L, whitening], dim=1)  # (K, 5 + d_in, d_in)
    return RidgeModel(
        centers[:, inputs], centers[:, outputs], M, M_inv, log_det_M, b1, m, Mb1, Fa, F @ L, gains, bent,
        bent.square().sum(-1), gamma, free, bool(free.all()), safe_beta, (a * Da).sum(-1), (Fa * b1).sum(-1),
        (Fa * m).sum(-1), (Mb1 * m).sum(-1), G[:, 0, 0], G12, G[:, 0, 0] * G[:, 1, 1] - G12.square(),
    )


def ridge_points(T, centers, rotations, variances, curvatures, input_dims, *,
                 model: RidgeModel | None = None) -> "RidgePoints":
    """Each component's conditional maximum in closed form (the optimum :func:`curved_ridge` seeks).

    With ``y = y_0(t) + B s`` (``B = R[:, out]``), fixing the principal coordinate ``y_1 = τ`` makes
    ``z = y_0 + a τ² + B s`` affine in ``s``; minimising ``½ zᵀ S⁻¹ z`` under the linear constraint
    ``b_1ᵀ s = τ - y_{0,1}`` is closed-form, and the profiled cost is the quartic
    ``C*(τ) = ½ (p_0 + 2 p_1 τ² + p_2 τ⁴) + (α - τ - γ τ²)² / (2β)`` with
    ``P = D - D B M⁻¹ Bᵀ D``, ``M = Bᵀ D B``, ``D = S⁻¹``, ``g = D B M⁻¹ b_1``, ``β = b_1ᵀ M⁻¹ b_1``,
    ``p_0 = y_0ᵀ P y_0``, ``p_1 = aᵀ P y_0``, ``p_2 = aᵀ P a``, ``α = y_{0,1} - gᵀ y_0``, ``γ = gᵀ a``.
    Its stationary points are the real roots of the cubic
    ``(2 p_2 + 2γ²/β) τ³ + (3γ/β) τ² + (2 p_1 + (1 - 2γα)/β) τ - α/β = 0``; the lower-cost of its
    largest and smallest roots is the global minimum (:func:`cubic_outer_roots`). No iteration,
    no damping; every (query, component) pair is solved. Every query term is computed from
    ``Δ = t - C_in`` in ``5 + d_in`` numbers per pair, with ``P = L N⁻¹ Lᵀ``
    (``L = R[:, in]``, ``N = Lᵀ S L``), so no ``(Q, K, d)`` tensor is formed.
    When the principal axis lies in the input space (``β = 0``), ``τ = y_{0,1}`` is fixed.

    Parameters as :func:`curved_ridge`, and

    model : RidgeModel, optional
        :func:`ridge_model` of the same parameters, when the caller keeps it between calls (it
        depends on the parameters alone); computed here otherwise.

    Returns
    -------
    RidgePoints
        The points, their costs and the rank-2 structure of their Hessians.
    """
    if model is None:
        model = ridge_model(centers, rotations, variances, curvatures, input_dims)
    # Component-major: every (query, component) quantity is computed as a (K, Q) tensor, so each
    # component's constants broadcast as (K, 1) along a contiguous row of queries (a vectorised
    # loop, where a (Q, K) layout runs K-long inner loops); the fields come back as (Q, K) views.
    free, safe_beta, gamma = model.free[:, None], model.safe_beta[:, None], model.gamma[:, None]
    n_inputs = T.shape[-1]
    delta = T.mT[None] - model.center_inputs[:, :, None]  # Δ: (K, d_in, Q)
    gains = model.gains.permute(1, 0, 2)  # (5 + d_in, K, d_in)
    # Σ_i Δ_i gains_i: d_in broadcast products of contiguous (5 + d_in, K, Q) tensors.
    terms = gains[:, :, 0, None] * delta[None, :, 0]
    for i in range(1, n_inputs):
        terms = terms.addcmul_(gains[:, :, i, None], delta[None, :, i])
    alpha, u1, aD_delta, b1F_delta, mF_delta = terms[:5].unbind(0)  # (K, Q) each
    whitened = terms[5:]  # G⁻¹ Δ: (d_in, K, Q)
    bent = model.bent.mT[:, :, None]  # ĝ: (d_in, K, 1)
    p1 = _sum_over_inputs(whitened * bent)

    candidates = cubic_outer_roots(
        (2.0 * model.p2 + 2.0 * model.gamma.square() / model.safe_beta)[:, None],  # (K, 1): constant along the queries
        3.0 * gamma / safe_beta,
        2.0 * p1 + (1.0 - 2.0 * gamma * alpha) / safe_beta,
        -alpha / safe_beta,
    )  # (2, K, Q): the quartic's minimum is at its derivative's largest or smallest root

    def profiled(tau):  # C*(τ), with ½ (p_0 + 2 p_1 τ² + p_2 τ⁴) as ½ |G⁻¹ Δ + ĝ τ²|²
        tau2 = tau.square()
        quartic = _sum_over_inputs((tau2[..., None, :, :] * bent).add_(whitened).square_()).mul_(0.5)
        linear = (alpha - tau - gamma * tau2).square_().div_(2.0 * safe_beta)
        return quartic.add_(linear if model.all_free else torch.where(free, linear, 0.0))

    costs = profiled(candidates)
    lower = costs[0] <= costs[1]
    tau = torch.where(lower, candidates[0], candidates[1])
    cost = torch.where(lower, costs[0], costs[1])
    if not model.all_free:
        # Where the principal axis lies in the input space (β = 0), τ = y_{0,1} is fixed.
        tau = torch.where(free, tau, u1 - (model.b1 * model.center_outputs).sum(-1)[:, None])
        cost = torch.where(free, cost, profiled(tau))
    tau_squared = tau.square()
    # s - C_out = -M⁻¹ Bᵀ D (L Δ + a τ²) + λ M⁻¹ b_1 = -F L Δ - τ² F a + λ M⁻¹ b_1, with λ meeting
    # b_1ᵀ s = τ - y_{0,1}; its products with b_1 and m follow from the gains' rows. The points
    # themselves are (Q, K, d_out): they are formed only where asked for (:attr:`RidgePoints.points`),
    # and a mixture of them without (:meth:`RidgePoints.weighted_mean`).
    lam = (tau - u1 + b1F_delta).addcmul_(tau_squared, model.Fa_b1[:, None]).div_(safe_beta)
    if not model.all_free:
        lam = torch.where(free, lam, 0.0)
    offsets_m = (lam * model.Mb1_m[:, None]).sub_(mF_delta).sub_(tau_squared * model.Fa_m[:, None])  # mᵀ (s - C_out)
    # Hessian in s at the optimum: H = M + U C Uᵀ with U = [b1, m], m = Bᵀ D a and
    # C = [[c, 2τ], [2τ, 0]], c = 4 τ² aᵀ D a + 2 aᵀ D z (a rank-2 update of the constant M), where
    # aᵀ D z = aᵀ D L Δ + τ² aᵀ D a + mᵀ (s - C_out).
    c = (tau_squared * (6.0 * model.aDa)[:, None]).add_(offsets_m.add_(aD_delta), alpha=2.0)
    return RidgePoints(cost.mT, model.M, model.M_inv, model.log_det_M, model.b1, model.m, c.mT, tau.mT, lam.mT,
                       delta.permute(2, 0, 1), model.center_outputs, model.FL, model.Fa, model.Mb1, model.G11,
                       model.G12, model.det_G)


def _sum_over_inputs(values: torch.Tensor) -> torch.Tensor:
    """``values.sum(-3)`` over the d_in axis of a (..., d_in, K, Q) tensor, as d_in - 1 additions
    (no copy at d_in = 1)."""
    total = values[..., 0, :, :]
    for i in range(1, values.shape[-3]):
        total = total + values[..., i, :, :]
    return total


class RidgePoints(NamedTuple):
    """Closed-form ridge points, their costs and the rank-2 structure of their Hessians.

    The points are ``s_qk = C_out,k - (F L)_k Δ_qk - τ_qk² (F a)_k + λ_qk (M⁻¹ b_1)_k``
    (:func:`ridge_points`), kept as these factors. The per-query fields are (Q, K) views of
    component-major memory (``.mT`` of a contiguous (K, Q) tensor), which elementwise operations
    keep.
    """

    cost: torch.Tensor  # (Q, K)
    M: torch.Tensor  # (K, d_out, d_out)
    M_inv: torch.Tensor  # (K, d_out, d_out)
    log_det_M: torch.Tensor  # (K,)
    b1: torch.Tensor  # (K, d_out)
    m: torch.Tensor  # (K, d_out)
    c: torch.Tensor  # (Q, K)
    tau: torch.Tensor  # (Q, K)
    lam: torch.Tensor  # (Q, K)
    delta: torch.Tensor  # (Q, K, d_in): t - C_in
    center_outputs: torch.Tensor  # (K, d_out)
    FL: torch.Tensor  # (K, d_out, d_in)
    Fa: torch.Tensor  # (K, d_out)
    Mb1: torch.Tensor  # (K, d_out)
    G11: torch.Tensor  # (K,): of G = Uᵀ M⁻¹ U, U = [b_1, m]
    G12: torch.Tensor  # (K,)
    det_G: torch.Tensor  # (K,)

    @property
    def points(self) -> torch.Tensor:
        """The ridge points, of shape (Q, K, d_out)."""
        linear = (self.FL[None] @ self.delta[..., None])[..., 0]  # (Q, K, d_out)
        return (self.center_outputs - linear - self.tau.square()[..., None] * self.Fa
                + self.lam[..., None] * self.Mb1)

    def weighted_mean(self, weights: torch.Tensor) -> torch.Tensor:
        """``Σ_k h_qk s_qk`` for weights ``h`` of shape (Q, K), by GEMMs on (Q, K) matrices (no
        (Q, K, d_out) tensor); of shape (Q, d_out)."""
        mean = weights @ self.center_outputs - (weights * self.tau.square()) @ self.Fa + (weights * self.lam) @ self.Mb1
        for i in range(self.delta.shape[-1]):
            mean = mean - (weights * self.delta[..., i]) @ self.FL[:, :, i]
        return mean

    def hessian(self) -> torch.Tensor:
        """``H = M + 2τ (b1 mᵀ + m b1ᵀ) + c b1 b1ᵀ`` of shape (Q, K, d_out, d_out)."""
        outer = self.b1[:, :, None] * self.m[:, None, :]
        return (self.M[None] + 2.0 * self.tau[..., None, None] * (outer + outer.mT)[None]
                + self.c[..., None, None] * (self.b1[:, :, None] * self.b1[:, None, :])[None])

    def log_det_hessian(self) -> torch.Tensor:
        """``log |H|`` by the matrix determinant lemma: ``|M| |I + C G|`` with ``G = Uᵀ M⁻¹ U``
        (symmetric), which expands to ``|M| (1 + c G_11 + 4τ G_12 - 4τ² |G|)``: every (Q, K) term once."""
        small = (self.tau * (-4.0 * self.det_G)).add_(4.0 * self.G12).mul_(self.tau).add_(self.c * self.G11).add_(1.0)
        return small.clamp_min_(torch.finfo(small.dtype).tiny).log_().add_(self.log_det_M)


def curved_ridge_exact(T, centers, rotations, variances, curvatures, input_dims):
    """Each component's conditional maximum in closed form (see :func:`ridge_points`).

    Returns as :func:`curved_ridge`: ``ridge (Q, K, d_out)``, ``hessian (Q, K, d_out, d_out)``,
    ``cost (Q, K)``, ``converged`` (all True).
    """
    points = ridge_points(T, centers, rotations, variances, curvatures, input_dims)
    return points.points, points.hessian(), points.cost, torch.ones_like(points.cost, dtype=torch.bool)


def cgmr_predict(T, weights, centers, rotations, variances, curvatures, input_dims, *, weighting: str = "laplace",
                 solver: str = "exact", max_iter: int = 50, tol: float = 1e-10, return_cov: bool = False,
                 model: RidgeModel | None = None):
    """CGMR (Alg. 5): a weighted sum of each component's ridge point.

    Weights (docs/concepts.md, "Regression"): ``"thesis"`` ``ω ∝ N_c(x̂)`` (Eq. 7.13); ``"prior"`` ``ω ∝ π N_c(x̂)``;
    ``"laplace"`` ``ω ∝ π N_c(x̂) |H|^(-½) (2π)^(d_out/2)``, the Laplace approximation of the
    component's marginal density of t, which equals GMR's weight exactly when a = 0;
    ``"moments"`` ``ω ∝ π N(t | μ_t, Σ_tt)`` with the component's exact mean and covariance
    (:func:`~torchcgmm.kernels.curved.curved_mean_and_covariance`), which also equals GMR's when a = 0.

    Parameters
    ----------
    T : torch.Tensor of shape (Q, d_in)
    weights, centers, rotations, variances, curvatures
        The CGMM's parameters.
    input_dims : sequence of int
    weighting : {"thesis", "prior", "laplace", "moments"}
    solver : {"exact", "newton"}
        :func:`curved_ridge_exact` (closed form, global) or :func:`curved_ridge` (damped Newton).
    return_cov : bool
        Also return the Laplace covariance mixture ``Σ h (H⁻¹ + ŝ_k ŝ_kᵀ) - ŝ ŝᵀ``.
    model : RidgeModel, optional
        :func:`ridge_model` of these parameters, for ``solver="exact"``.

    Returns
    -------
    mean : (Q, d_out)
    covariance : (Q, d_out, d_out) or None
    responsibilities : (Q, K)
    converged : (Q, K) bool
    """
    structured = None
    if solver == "newton":
        ridge, hessian, cost, converged = curved_ridge(T, centers, rotations, variances, curvatures, input_dims,
                                                       max_iter=max_iter, tol=tol)
    else:
        structured = ridge_points(T, centers, rotations, variances, curvatures, input_dims, model=model)
        cost = structured.cost
        converged = torch.ones_like(cost, dtype=torch.bool)
    d = centers.shape[1]
    d_out = ridge.shape[-1] if structured is None else structured.center_outputs.shape[-1]
    # log N_c = -C* - ½ log|S| - (d/2) log 2π; the per-component constants are summed first, so each
    # weighting adds one (Q, K) term.
    constant = -0.5 * variances.log().sum(-1) - 0.5 * d * math.log(2.0 * math.pi)
    if weighting in ("prior", "laplace"):
        constant = constant + weights.log()
    if weighting == "laplace":
        constant = constant + 0.5 * d_out * math.log(2.0 * math.pi)
    log_w = constant - cost
    if weighting == "moments":
        inputs, _ = split_dims(input_dims, d, T.device)
        means, covariances = curved_mean_and_covariance(centers, rotations, variances, curvatures)
        log_w = weights.log() + _gaussian_log_density(T, means[:, inputs], covariances[:, inputs][:, :, inputs])
    if weighting == "laplace":
        if structured is not None:
            log_det = structured.log_det_hessian()
        else:
            log_det = torch.linalg.eigvalsh(hessian).clamp_min(torch.finfo(T.dtype).tiny).log().sum(-1)
        log_w = log_w.sub_(log_det, alpha=0.5)
    # The softmax over K runs on the component-major (K, Q) memory of the ridge's tensors (a reduction
    # across rows; over a K-long inner axis it is several times slower).
    h = torch.softmax(log_w.mT, dim=0).mT
    mean = torch.einsum("qk,qko->qo", h, ridge) if structured is None else structured.weighted_mean(h)
    if not return_cov:
        return mean, None, h, converged
    if structured is not None:
        ridge, hessian = structured.points, structured.hessian()
    inverse = torch.linalg.inv(hessian + torch.finfo(T.dtype).eps * torch.eye(d_out, dtype=T.dtype, device=T.device))
    second = inverse + ridge[..., :, None] * ridge[..., None, :]
    cov = torch.einsum("qk,qkoe->qoe", h, second) - mean[:, :, None] * mean[:, None, :]
    return mean, cov, h, converged
