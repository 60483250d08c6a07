"""Flat Gaussian mixture, scikit-learn compatible, on batched torch kernels."""

from __future__ import annotations

from numbers import Integral

import torch

from .._distributed import reduce_sum
from .._validation import ARRAY_LIKE, NONE, Interval, Options
from ..kernels.em import Moments, gaussian_parameters, weighted_moments
from ..kernels.gaussian import (
    MATRIX_TYPES,
    covariances_from_precisions_cholesky,
    gaussian_log_prob,
    precisions_cholesky_from_covariances,
    precisions_cholesky_from_precisions,
)
from ..kernels.incremental import gaussian_direct_update
from ..kernels.memberships import memberships
from ._base import BaseMixture, FitData, initial_memberships
from ._chunked import initial_moments


class GaussianMixture(BaseMixture):
    """Gaussian mixture with full, tied, diagonal or spherical covariances, fitted by EM (thesis Eqs. 4.5, 4.14–4.15).

    A drop-in for :class:`sklearn.mixture.GaussianMixture` (same parameters and attribute
    names) on batched torch kernels: with the same initial parameters it reproduces
    scikit-learn's per-iteration log-likelihood in float64.

    Parameters
    ----------
    n_components : int, default=1
    covariance_type : {"full", "tied", "diag", "spherical"}, default="full"
        As scikit-learn's: each component's own full matrix, one full matrix shared by all, each
        component's own diagonal, or one variance per component. ``covariances_`` has shape
        ``(K, d, d)``, ``(d, d)``, ``(K, d)`` or ``(K,)`` accordingly, and so do
        ``precisions_cholesky_`` and ``precisions_``.
    tol : float, default=1e-3
        Convergence threshold on the change of the mean log-likelihood per sample.
    reg_covar : float, default=1e-6
        Added to the diagonal of every covariance.
    max_iter : int, default=100
    n_init : int, default=1
        Restarts; the run with the best log-likelihood is kept.
    init_params : {"kmeans", "k-means++", "random", "random_from_data"}, default="kmeans"
    weights_init : array-like of shape (n_components,), optional
    means_init : array-like of shape (n_components, n_features), optional
    precisions_init : array-like, optional
        ``(n_components, n_features, n_features)`` "full", ``(n_features, n_features)`` "tied",
        ``(n_components, n_features)`` "diag" or ``(n_components,)`` "spherical".
    random_state : None, int, numpy or torch generator
        Seeds a torch.Generator; a seed gives the same fit bit for bit on the CPU.
    warm_start : bool, default=False
        Continue from the last fit's parameters.
    device : None, str or torch.device
        Compute device; None follows a tensor input, else the CPU.
    dtype : None, "float32" or "float64"
        Compute dtype; None is float64 on the CPU and float32 on an accelerator.
    logger : None or torchcgmm.viz.RerunLogger
        Receives the log-likelihood after every EM iteration and every ``partial_fit`` call
        (nothing is computed for it when None).
    verbose : int, default=0
        1: a message at the start and end of each initialisation; 2: also every
        ``verbose_interval`` iterations (time and change of the lower bound), as scikit-learn's.
        The messages go to the ``torchcgmm.mixture`` logger at INFO, not to standard output.
    verbose_interval : int, default=10

    Attributes
    ----------
    weights_ : torch.Tensor of shape (n_components,)
    means_ : torch.Tensor of shape (n_components, n_features)
    covariances_ : torch.Tensor of shape (n_components, n_features, n_features) or (n_components, n_features)
    precisions_cholesky_ : torch.Tensor, same shape as ``covariances_``
        Upper-triangular ``P`` with ``P Pᵀ`` the precision (scikit-learn's convention).
    precisions_ : torch.Tensor, same shape as ``covariances_``
        The precision matrices ``Σ⁻¹`` (computed from ``precisions_cholesky_`` on access).
    converged_ : bool
    n_iter_ : int
    best_iter_ : int
        Iteration whose parameters are returned (0 is the initialisation).
    lower_bound_ : float
        Mean log-likelihood per sample of the returned parameters.
    lower_bounds_ : list of float
        ``lower_bounds_[i]``: mean log-likelihood per sample of the parameters that entered
        iteration ``i + 1`` (scikit-learn's convention).
    n_features_in_ : int
    feature_names_in_ : ndarray of shape (n_features_in_,), object
        The column names of a DataFrame ``X`` passed to ``fit`` (all strings); absent otherwise.
        Later calls check a DataFrame's names against them, as scikit-learn's estimators do.
    posterior_sums_ : torch.Tensor of shape (n_components,)
        The cumulated posteriors ``E⁰_k`` of all samples seen, kept for :meth:`partial_fit`.
    n_samples_seen_ : int

    Notes on partial_fit
    --------------------
    The direct update of Calinon & Billard (2007) (docs/concepts.md, "Incremental learning"): only ``E⁰`` and the current
    parameters are kept; EM is iterated on the new data alone (up to ``max_iter`` times, until
    the mean log-likelihood of the new data changes by less than ``tol``), then ``E⁰ += E``.
    """

    _supports_chunks = True
    _parameter_constraints = {
        **BaseMixture._parameter_constraints,
        "logger": BaseMixture._logger_constraint,
        "covariance_type": [Options(frozenset({"full", "tied", "diag", "spherical"}))],
        "weights_init": [ARRAY_LIKE, NONE],
        "means_init": [ARRAY_LIKE, NONE],
        "precisions_init": [ARRAY_LIKE, NONE],
        "verbose": [Interval(Integral, 0, None, closed="left")],
        "verbose_interval": [Interval(Integral, 1, None, closed="left")],
    }
    _parameter_names = ("weights_", "means_", "covariances_", "precisions_cholesky_")

    @property
    def precisions_(self) -> torch.Tensor:
        """``Σ⁻¹`` of every component, from ``precisions_cholesky_`` (``P Pᵀ``; ``P²`` for "diag")."""
        if not hasattr(self, "precisions_cholesky_"):
            raise AttributeError("'GaussianMixture' object has no attribute 'precisions_' (not fitted yet)")
        factor = self.precisions_cholesky_
        return factor @ factor.mT if self.covariance_type in MATRIX_TYPES else factor.square()

    @property
    def _component_parameter_names(self) -> tuple:
        """The fitted tensors with one row per component (a tied covariance is shared)."""
        if self.covariance_type == "tied":
            return ("weights_", "means_")
        return self._parameter_names

    def _full_covariances(self) -> torch.Tensor:
        """Every component's covariance as a ``(K, d, d)`` matrix, whatever ``covariance_type``."""
        K, d = self.means_.shape
        if self.covariance_type == "full":
            return self.covariances_
        if self.covariance_type == "tied":
            return self.covariances_.expand(K, d, d)
        variances = self.covariances_ if self.covariance_type == "diag" else self.covariances_[:, None].expand(K, d)
        return torch.diag_embed(variances)
    _statistic_names = ("posterior_sums_",)

    def __init__(
        self,
        n_components=1,
        *,
        covariance_type="full",
        tol=1e-3,
        reg_covar=1e-6,
        max_iter=100,
        n_init=1,
        init_params="kmeans",
        weights_init=None,
        means_init=None,
        precisions_init=None,
        random_state=None,
        warm_start=False,
        device=None,
        dtype=None,
        logger=None,
        verbose=0,
        verbose_interval=10,
    ):
        self.n_components = n_components
        self.covariance_type = covariance_type
        self.tol = tol
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.init_params = init_params
        self.weights_init = weights_init
        self.means_init = means_init
        self.precisions_init = precisions_init
        self.random_state = random_state
        self.warm_start = warm_start
        self.device = device
        self.dtype = dtype
        self.logger = logger
        self.verbose = verbose
        self.verbose_interval = verbose_interval

    # ------------------------------------------------------------------ steps

    def _check_init_array(self, value, name, shape, reference, label):
        """``value`` as a tensor of ``shape``; errors in scikit-learn's wording (``label`` is its name
        for the quantity), then which parameter to fix."""
        tensor = torch.as_tensor(value).to(device=reference.device, dtype=reference.dtype)
        if tuple(tensor.shape) != shape:
            raise ValueError(
                f"The parameter '{label}' should have the shape of {shape}, but got {tuple(tensor.shape)}: "
                f"pass {name} of shape {shape}."
            )
        if not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"The parameter {name!r} contains NaN or infinity.")
        return tensor

    def _initialize(self, data: FitData, generator: torch.Generator) -> None:
        resp = initial_memberships(data, self.n_components, self.init_params, generator)
        moments = weighted_moments(data.X_shifted, resp * data.sample_weight[:, None], data.features)
        self._initialize_from_moments(moments, data.shift)

    def _initialize_chunks(self, data, generator: torch.Generator) -> None:
        """:meth:`_initialize` over chunks ("kmeans" and "k-means++" initialisations)."""
        self._initialize_from_moments(initial_moments(data, self.n_components, self.init_params, generator)[0], data.shift)

    def _e_step(self, data, fuzziness):
        """Each chunk's memberships folded into the moments (Eqs. 3.37–3.39), the only statistics the
        M-step needs: one code path for in-memory data (one chunk) and out-of-core chunks."""
        total, moments = 0.0, None
        for chunk, resp, log_likelihood in self._chunk_memberships(data, fuzziness):
            total = total + log_likelihood
            chunk_moments = weighted_moments(chunk.X_shifted, resp, chunk.features)
            moments = chunk_moments if moments is None else Moments(*(a + b for a, b in zip(moments, chunk_moments)))
        return self._mean_log_likelihood(data, total), lambda state: self._m_step_from_moments(moments, data.shift)

    def _finalize_chunks(self, data) -> None:
        sums = torch.zeros_like(self.weights_)
        for chunk in data.chunks():
            sums += memberships(self._estimate_weighted_log_prob(chunk.X, chunk.features, data.shift))[0].sum(dim=0)
        self.posterior_sums_ = sums

    def _initialize_from_moments(self, moments, shift) -> None:
        K, d = self.n_components, shift.shape[0]
        reference = shift
        counts, means, covariances = gaussian_parameters(moments, shift, self.reg_covar, self.covariance_type)
        weights = counts / counts.sum()
        if self.weights_init is not None:
            weights = self._check_init_array(self.weights_init, "weights_init", (K,), reference, "weights")
            if bool((weights < 0).any()) or bool((weights > 1).any()):
                raise ValueError(
                    "The parameter 'weights' should be in the range [0, 1], but got "
                    f"min value {float(weights.min()):.5f}, max value {float(weights.max()):.5f}: weights_init "
                    "must be non-negative and sum to 1.")
            if abs(float(weights.sum()) - 1.0) > 1e-6:
                raise ValueError(
                    f"The parameter 'weights' should be normalized, but got sum(weights) = {float(weights.sum()):.5f}: "
                    "weights_init must sum to 1 (divide it by its sum)."
                )
        if self.means_init is not None:
            means = self._check_init_array(self.means_init, "means_init", (K, d), reference, "means")
        precision_shape = {"full": (K, d, d), "tied": (d, d), "diag": (K, d), "spherical": (K,)}[self.covariance_type]
        if self.precisions_init is not None:
            label = f"{self.covariance_type} precision"
            precisions = self._check_init_array(self.precisions_init, "precisions_init", precision_shape, reference,
                                                label)
            if self.covariance_type not in MATRIX_TYPES and bool((precisions <= 0).any()):
                raise ValueError(f"'{label}' should be positive: every entry of precisions_init must be > 0.")
            precisions_cholesky = precisions_cholesky_from_precisions(precisions, self.covariance_type)
            covariances = covariances_from_precisions_cholesky(precisions_cholesky, self.covariance_type)
        else:
            precisions_cholesky = precisions_cholesky_from_covariances(covariances, self.covariance_type)
        self.weights_, self.means_ = weights, means
        self.covariances_, self.precisions_cholesky_ = covariances, precisions_cholesky

    def _use_features(self, n_features: int) -> bool:
        return self.covariance_type in MATRIX_TYPES and super()._use_features(n_features)

    def _reference_shift(self) -> torch.Tensor:
        return self.weights_ @ self.means_

    def _estimate_weighted_log_prob(self, X: torch.Tensor, features=None, shift=None) -> torch.Tensor:
        log_prob = gaussian_log_prob(
            X, self.means_, self.precisions_cholesky_, self.covariance_type, features, shift
        )
        return log_prob.add_(self.weights_.log())

    def _m_step_from_moments(self, moments, shift) -> None:
        counts, means, covariances = gaussian_parameters(moments, shift, self.reg_covar, self.covariance_type)
        self.weights_ = counts / counts.sum()
        self.means_ = means
        self.covariances_ = covariances
        self.precisions_cholesky_ = precisions_cholesky_from_covariances(covariances, self.covariance_type)

    def _finalize(self, data: FitData, weighted_log_prob: torch.Tensor) -> None:
        resp, _ = memberships(weighted_log_prob.clone())
        self.posterior_sums_ = reduce_sum((resp * data.sample_weight[:, None]).sum(dim=0))

    def _partial_fit(self, X: torch.Tensor, sample_weight: torch.Tensor) -> None:
        old_counts, old_means, old_covariances = self.posterior_sums_, self.means_, self.covariances_
        shift = self._reference_shift()
        X_shifted = X - shift
        previous = None
        for _ in range(max(self.max_iter, 1)):
            resp, log_norm = memberships(self._estimate_weighted_log_prob(X))
            mean_log_likelihood = float((sample_weight * log_norm).sum() / sample_weight.sum())
            weights, means, covariances, batch_counts = gaussian_direct_update(
                X_shifted, resp * sample_weight[:, None], shift, old_counts, old_means, old_covariances,
                reg_covar=self.reg_covar, covariance_type=self.covariance_type,
            )
            self.weights_, self.means_, self.covariances_ = weights, means, covariances
            self.precisions_cholesky_ = precisions_cholesky_from_covariances(covariances, self.covariance_type)
            if previous is not None and abs(mean_log_likelihood - previous) < self.tol:
                break
            previous = mean_log_likelihood
        self.posterior_sums_ = old_counts + batch_counts

    def _n_parameters(self) -> int:
        K, d = self.means_.shape
        covariance_params = {"full": K * d * (d + 1) // 2, "tied": d * (d + 1) // 2, "diag": K * d,
                             "spherical": K}[self.covariance_type]
        return int(covariance_params + K * d + K - 1)

    def _sample_components(self, labels: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        d = self.means_.shape[1]
        noise = self._standard_normal((labels.shape[0], d), generator)
        if self.covariance_type == "diag":
            return self.means_[labels] + noise * self.covariances_[labels].sqrt()
        if self.covariance_type == "spherical":
            return self.means_[labels] + noise * self.covariances_[labels, None].sqrt()
        cholesky = torch.linalg.cholesky(self.covariances_)
        if self.covariance_type == "tied":
            return self.means_[labels] + noise @ cholesky.mT
        return self.means_[labels] + torch.einsum("nij,nj->ni", cholesky[labels], noise)
