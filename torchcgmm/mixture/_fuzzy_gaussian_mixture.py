"""The FGMM baseline of Ju & Liu (2012), as reconstructed in docs/concepts.md, "The FGMM baseline"."""

from __future__ import annotations

from numbers import Integral, Real

import torch

from .._validation import NONE, Interval
from ..kernels.em import freeze_components, gaussian_parameters, weighted_moments
from ..kernels.fgmm import (
    FuzzyParameters,
    curve_coordinates,
    fgmm_log_prob,
    fit_parabolas,
    parabola_length_inverse,
    parabola_points,
)
from ..kernels.incremental import gaussian_direct_update
from ..kernels.linalg import continuous_rotations
from ..kernels.memberships import memberships
from ._base import BaseMixture, FitData, FitState, initial_memberships
from ._curved_gaussian_mixture import EMPTY_FRACTION


class FuzzyGaussianMixture(BaseMixture):
    """Fuzzy Gaussian mixture with "active curve axis" components (Ju & Liu 2012; docs/concepts.md, "The FGMM baseline").

    Each component is a Gaussian in its PCA frame ``y = Q(x - T)``. If the least-squares
    parabola ``y_j = c_j y_1² + b_j`` fitted to its hard set (membership ≥ 0.5) bends enough
    (``‖c‖ σ_1 ≥ curvature_threshold``, σ_1 the principal standard deviation), the component
    becomes curved: its density is written in the arc length ``l_1`` along the parabola from the
    vertex and the distance ``l_2`` to it, ``∝ exp(-l_1²/2Σ_1 - l_2²/2Σ_2)``.

    **What is reconstructed.** The original papers were not available; this implementation
    follows docs/concepts.md, "The FGMM baseline". Reconstructed parts: the curvature test on the dimensionless ``‖c‖ σ_1``;
    the M-step order (π, T and Q from the membership-weighted mean and covariance, the parabola
    from the hard set, then Σ_1 and Σ_2 as membership-weighted mean squares of l_1 and l_2); for
    d > 2, one parabola coefficient per normal axis with the cubic
    ``2 Σ c_j² z³ + (1 + 2 Σ c_j (b_j - y_j)) z - y_1 = 0`` for the projection and one Σ_2 shared
    by the d − 1 normal directions; and sampling, which draws (l_1, l_2) from their Gaussians and
    maps them back to the curve. As in the original, the curved density omits the Jacobian of
    the (l_1, l_2) coordinates, so it integrates to one only approximately.

    Parameters
    ----------
    n_components : int, default=1
    fuzziness : None or float > 1, default=2.0
        Fuzziness m of the memberships ψ = softmax(ℓ/(m − 1)) (docs/concepts.md, "Conventions"); m = 2 and None are the
        posterior.
    curvature_threshold : float, default=0.1
        Components with ``‖c‖ σ_1`` below it stay flat Gaussians.
    tol, reg_covar, max_iter, n_iter_no_change, n_init, init_params, random_state, warm_start, device, dtype, logger
        As in :class:`~torchcgmm.CurvedGaussianMixture`.

    Attributes
    ----------
    weights_ : torch.Tensor of shape (n_components,)
    means_ : torch.Tensor of shape (n_components, n_features)
        ``T``.
    rotations_ : torch.Tensor of shape (n_components, n_features, n_features)
        ``Q``; rows are the PCA axes.
    variances_ : torch.Tensor of shape (n_components, n_features)
        Flat components: PCA variances; curved: ``(Σ_1, Σ_2, …, Σ_2)``.
    coefficients_, offsets_ : torch.Tensor of shape (n_components, n_features)
        The parabolas' ``c`` and ``b`` (column 0 zero; zero rows for flat components).
    curved_ : torch.Tensor of shape (n_components,), bool
    converged_, n_iter_, best_iter_, lower_bound_, lower_bounds_, n_features_in_, feature_names_in_
        As in :class:`~torchcgmm.GaussianMixture`.
    posterior_sums_ : torch.Tensor of shape (n_components,)
        Cumulated memberships of all samples seen, kept for :meth:`partial_fit`.

    Notes on partial_fit
    --------------------
    As :class:`~torchcgmm.GaussianMixture`'s direct update, iterated on the new data only: flat
    components update mean and covariance (then their PCA frame, with axis continuity); curved
    components keep their frame and parabola and cumulate ``Σ_1`` and ``Σ_2`` the same way.
    """

    _supports_distributed = False
    _parameter_constraints = {
        **BaseMixture._parameter_constraints,
        "logger": BaseMixture._logger_constraint,
        "fuzziness": [NONE, Interval(Real, 1.0, None, closed="neither")],
        "curvature_threshold": [Interval(Real, 0.0, None, closed="left")],
        "n_iter_no_change": [NONE, Interval(Integral, 1, None, closed="left")],
    }
    _parameter_names = ("weights_", "means_", "rotations_", "variances_", "coefficients_", "offsets_", "curved_")
    _statistic_names = ("posterior_sums_",)

    def __init__(
        self,
        n_components=1,
        *,
        fuzziness=2.0,
        curvature_threshold=0.1,
        tol=1e-3,
        reg_covar=1e-6,
        max_iter=100,
        n_iter_no_change=20,
        n_init=1,
        init_params="kmeans",
        random_state=None,
        warm_start=False,
        device=None,
        dtype=None,
        logger=None,
    ):
        self.n_components = n_components
        self.fuzziness = fuzziness
        self.curvature_threshold = curvature_threshold
        self.tol = tol
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_iter_no_change = n_iter_no_change
        self.n_init = n_init
        self.init_params = init_params
        self.random_state = random_state
        self.warm_start = warm_start
        self.device = device
        self.dtype = dtype
        self.logger = logger

    def _use_features(self, n_features: int) -> bool:
        return False

    def _reference_shift(self) -> torch.Tensor:
        return self.weights_ @ self.means_

    def _initialize(self, data: FitData, generator: torch.Generator) -> None:
        resp = initial_memberships(data, self.n_components, self.init_params, generator)
        weighted = resp * data.sample_weight[:, None]
        moments = weighted_moments(data.X_shifted, weighted)
        counts, means, covariances = gaussian_parameters(moments, data.shift, self.reg_covar)
        variances, rotations = continuous_rotations(covariances)
        K, d = means.shape
        self.weights_ = counts / counts.sum()
        self.means_, self.rotations_, self.variances_ = means, rotations, variances
        self.coefficients_ = torch.zeros(K, d, dtype=means.dtype, device=means.device)
        self.offsets_ = torch.zeros_like(self.coefficients_)
        self.curved_ = torch.zeros(K, dtype=torch.bool, device=means.device)

    def _estimate_weighted_log_prob(self, X: torch.Tensor, features=None, shift=None) -> torch.Tensor:
        log_prob = fgmm_log_prob(
            X, self.means_, self.rotations_, self.variances_, self.coefficients_, self.offsets_, self.curved_
        )
        return log_prob + self.weights_.log()

    def _m_step(self, data: FitData, resp: torch.Tensor, state: FitState) -> None:
        moments = weighted_moments(data.X_shifted, resp)
        counts, means, covariances = gaussian_parameters(moments, data.shift, self.reg_covar)
        first = state.fresh_start and state.iteration == 1
        eigenvalues, rotations = continuous_rotations(covariances, self.rotations_, match=not first)
        d = means.shape[1]
        y = torch.einsum("kij,nkj->nki", rotations, data.X[:, None, :] - means)
        hard = (resp >= 0.5 * data.sample_weight[:, None]).to(resp.dtype) * data.sample_weight[:, None]
        coefficients, offsets = fit_parabolas(y, hard)
        bend = coefficients.square().sum(dim=1).sqrt() * eigenvalues[:, 0].sqrt()
        curved = (bend >= self.curvature_threshold) & ((hard > 0).sum(dim=0) >= 3) & (d > 1)
        coefficients = torch.where(curved[:, None], coefficients, 0.0)
        offsets = torch.where(curved[:, None], offsets, 0.0)
        variances = eigenvalues
        if bool(curved.any()):
            arc_length, distance = curve_coordinates(y, coefficients, offsets)
            along = (resp * arc_length.square()).sum(dim=0) / counts + self.reg_covar
            across = (resp * distance.square()).sum(dim=0) / (counts * max(d - 1, 1)) + self.reg_covar
            curve_variances = torch.cat([along[:, None], across[:, None].expand(-1, d - 1)], dim=1)
            variances = torch.where(curved[:, None], curve_variances, eigenvalues)
        new = FuzzyParameters(means, rotations, variances, coefficients, offsets, curved)
        old = FuzzyParameters(*(getattr(self, f"{name}_") for name in FuzzyParameters._fields))
        merged = freeze_components(moments.counts > EMPTY_FRACTION * data.total_weight, new, old)
        self.weights_ = counts / counts.sum()
        for name, value in zip(merged._fields, merged):
            setattr(self, f"{name}_", value)

    def _finalize(self, data: FitData, weighted_log_prob: torch.Tensor) -> None:
        resp, _ = memberships(weighted_log_prob.clone(), self._fuzziness())
        self.posterior_sums_ = (resp * data.sample_weight[:, None]).sum(dim=0)

    def _partial_fit(self, X: torch.Tensor, sample_weight: torch.Tensor) -> None:
        old_counts = self.posterior_sums_
        old_means, old_variances, old_rotations = self.means_, self.variances_, self.rotations_
        old_covariances = old_rotations.mT @ torch.diag_embed(old_variances) @ old_rotations
        shift = self._reference_shift()
        d = X.shape[1]
        previous = None
        for _ in range(max(self.max_iter, 1)):
            resp, log_norm = memberships(self._estimate_weighted_log_prob(X), self._fuzziness())
            resp = resp * sample_weight[:, None]
            weights, means, covariances, batch_counts = gaussian_direct_update(
                X - shift, resp, shift, old_counts, old_means, old_covariances, reg_covar=self.reg_covar
            )
            eigenvalues, rotations = continuous_rotations(covariances, old_rotations)
            total = old_counts + batch_counts
            y = torch.einsum("kij,nkj->nki", old_rotations, X[:, None, :] - old_means)
            arc_length, distance = curve_coordinates(y, self.coefficients_, self.offsets_)
            along = (old_counts * old_variances[:, 0] + (resp * arc_length.square()).sum(0)) / total
            across = (old_counts * old_variances[:, 1 if d > 1 else 0]
                      + (resp * distance.square()).sum(0) / max(d - 1, 1)) / total
            curve_variances = torch.cat([along[:, None], across[:, None].expand(-1, d - 1)], dim=1)
            curved = self.curved_[:, None]
            self.weights_ = weights
            self.means_ = torch.where(curved, old_means, means)
            self.rotations_ = torch.where(curved[:, :, None], old_rotations, rotations)
            self.variances_ = torch.where(curved, curve_variances, eigenvalues)
            mean_log_likelihood = float((sample_weight * log_norm).sum() / sample_weight.sum())
            if previous is not None and abs(mean_log_likelihood - previous) < self.tol:
                break
            previous = mean_log_likelihood
        self.posterior_sums_ = old_counts + batch_counts

    def _n_parameters(self) -> int:
        K, d = self.means_.shape
        n_curved = int(self.curved_.sum())
        flat = (K - n_curved) * (d + d * (d + 1) // 2)
        curved = n_curved * (d + d * (d - 1) // 2 + 2 + 2 * (d - 1))
        return int(K - 1 + flat + curved)

    def _sample_components(self, labels: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        n = labels.shape[0]
        noise = self._standard_normal((n, self.means_.shape[1]), generator)
        variances = self.variances_[labels]
        y = noise * variances.sqrt()
        curved = self.curved_[labels]
        if bool(curved.any()):
            # Each sample is its own "component" for the parabola kernels: shapes (1, n) and (n, d).
            coefficients, offsets = self.coefficients_[labels], self.offsets_[labels]
            z = parabola_length_inverse(y[None, :, 0], coefficients)[0]
            point = parabola_points(z[None, :], coefficients, offsets)[0]
            tangent = torch.cat([torch.ones_like(z)[:, None], 2.0 * coefficients[:, 1:] * z[:, None]], dim=1)
            tangent = tangent / tangent.norm(dim=1, keepdim=True)
            normal = noise * variances[:, 1:2].sqrt()
            normal = normal - (normal * tangent).sum(dim=1, keepdim=True) * tangent
            y = torch.where(curved[:, None], point + normal, y)
        return torch.einsum("ni,nij->nj", y, self.rotations_[labels]) + self.means_[labels]
