"""The base class of every mixture: it owns the fit loop, subclasses supply the steps.

In the manner of scikit-learn's ``BaseMixture``: validation, initialisation, ``n_init`` restarts,
the E/M iteration, keeping the best parameters, the ConvergenceWarning and a final E-step so that
``fit_predict`` agrees with ``predict``. Unlike it, the loop keeps the **best iterate** (the
curved EM of the thesis is not monotone, docs/concepts.md, "Estimation") and stops a stalled or cycling run after
``n_iter_no_change`` iterations without improvement.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from abc import ABCMeta, abstractmethod
from dataclasses import dataclass
from numbers import Integral, Real
from typing import NamedTuple

import torch
from sklearn.base import BaseEstimator, DensityMixin, clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.utils.validation import check_is_fitted

from .._arrays import wrap_public_methods
from .._device import make_generator, resolve_device, resolve_dtype
from .._distributed import active, agree, collective, distributed_requested, reduce_sum, row_offset
from .._threads import fit_work, threads_for
from .._validation import (
    BOOLEAN,
    DEVICE,
    DTYPE,
    NONE,
    RANDOM_STATE,
    Interval,
    Options,
    check_data,
    check_feature_names,
    check_sample_weight,
    to_output,
    user_stacklevel,
    validate_parameters,
)
from ..kernels.em import Passes
from ..kernels.init import kmeans, kmeans_plusplus
from ..kernels.memberships import log_posterior, log_sum_exp, memberships
from ..kernels.moments import STATISTICS_DTYPE, monomial_features, n_monomials


class _LoggerConstraint:
    """An object with the estimator hooks of :class:`torchcgmm.viz.RerunLogger`."""

    def is_satisfied_by(self, value) -> bool:
        return callable(getattr(value, "log_em_iteration", None)) and callable(getattr(value, "log_partial_fit", None))

    def __str__(self) -> str:
        return "an object with log_em_iteration and log_partial_fit methods (e.g. torchcgmm.viz.RerunLogger)"

from ..kernels.quadratic import quadratic_features, use_quadratic_features
from ..kernels.split import axis_split_gains, eigen_coordinates

#: ``verbose`` progress goes here, at INFO (``logging.basicConfig(level=logging.INFO)`` shows it).
_LOG = logging.getLogger("torchcgmm.mixture")

#: ``fit`` warns when the data's mean variance per feature is below this many times ``reg_covar``.
REGULARISATION_RATIO = 100.0

#: ``split_merge``: the most rows of a component's hard partition (evenly strided) on which its
#: split is tried, a one- against a two-component fit.
SPLIT_SAMPLES = 1000

#: ``split_merge``: a component is tried for a split only with at least this many hard-partition
#: rows per feature (and one more), so that each half can hold a full component.
SPLIT_MIN_ROWS_PER_FEATURE = 4

#: ``split_merge``: a component's split is tried (the estimator's own fits) only where two
#: univariate Gaussians gain at least this many nats over one on some axis of its coordinates
#: (:func:`~torchcgmm.kernels.split.axis_split_gains`, in units of the mean sample weight; on
#: Gaussian samples of 60-1000 rows the gain stays below 7, docs/design_measurements.md, "Split and merge").
SPLIT_SCREEN_GAIN = 10.0

#: ``split_merge="auto"``: this many moves at most, on fits of at least :data:`SPLIT_AUTO_SAMPLES`
#: rows. Below, a move's evaluation (an E-step, the screen and two small fits per flagged
#: component, a few hundred ms) costs more than the EM fit itself, and none is made
#: (docs/design_measurements.md, "Split and merge").
SPLIT_AUTO_MOVES = 5
SPLIT_AUTO_SAMPLES = 50_000

#: ``split_merge``: the screen reads the rows of at least this membership in a component.
SPLIT_SCREEN_MEMBERSHIP = 0.01

#: ``split_merge``: the freed slot may come from merging two components instead of removing one;
#: this many pairs, those whose memberships overlap most, are refitted as one and priced.
MERGE_CANDIDATES = 3

#: ``split_merge``: at most this many components, those the screen ranks highest, are tried.
SPLIT_CANDIDATES = 8


class SplitMergeMove(NamedTuple):
    """A move of :meth:`BaseMixture._split_merge_move`: component ``removed`` is dropped (its
    samples go to the others) or merged into ``merged_into``, and ``split`` is replaced by two
    components, one of them in the removed one's place.

    Attributes
    ----------
    removed, split : int
    merged_into : int or None
        The component that took the removed one's samples as one refitted component with it
        (None: the removed one was dropped).
    cost : float
        Nats of log-likelihood the removal (or the merge that freed the slot, see
        :meth:`BaseMixture._cheapest_merge`) loses with the other components as they are,
        ``Σ_n w_n log p(x_n) - log p_{-j}(x_n)`` (EM then refits them, which recovers some of it;
        a sample only component ``j`` explains counts ``-log ε`` ≈ 36 nats, not infinity).
    gain : float
        Nats the split gains on the component's hard partition (a two- against a one-component
        fit on its strided rows, scaled to the partition's weight).
    params : dict
        The parameters after the move, as :meth:`BaseMixture._snapshot` returns them.
    """

    removed: int
    split: int
    cost: float
    gain: float
    params: dict
    merged_into: int | None = None


#: ``n_init``: a later run replaces the best so far only if its lower bound is higher by more than
#: this fraction of the bound's magnitude (at least 1): a tie is decided by order, not by rounding.
RUN_TIE_TOLERANCE = 1e-12


class FitChunk(NamedTuple):
    """One block of training rows as the E-step reads it (the in-memory fit is one block).

    Attributes
    ----------
    X : (n, d) tensor
    X_shifted : (n, d) tensor, ``X - shift``
    features : (n, d + d(d+1)/2) tensor or None, ``quadratic_features(X_shifted)``
    sample_weight : (n,) tensor, or None when every weight is 1
    monomials : (C(d+4, 4), n) float64 tensor or None, kept monomial features of
        ``X_shifted / scale`` (see :attr:`FitData.monomials`)
    """

    X: torch.Tensor
    X_shifted: torch.Tensor
    features: torch.Tensor | None
    sample_weight: torch.Tensor | None
    monomials: torch.Tensor | None = None


@dataclass
class FitData:
    """The validated training data of one ``fit`` call.

    The fit loop reads it as :meth:`chunks`, like the out-of-core
    :class:`~torchcgmm.mixture._chunked.ChunkedFitData`: the in-memory fit is the one-chunk case.

    Attributes
    ----------
    X : (N, d) tensor in the compute device and dtype
    X_shifted : (N, d) tensor, ``X - shift``
    shift : (d,) weighted mean of X; sufficient statistics are taken about it
    sample_weight : (N,) tensor
    total_weight : float, ``Σ sample_weight``
    features : (N, d + d(d+1)/2) tensor or None, ``quadratic_features(X_shifted)`` when the
        estimator uses the one-GEMM path
    unit_weights : bool, every sample weight is 1
    scale : float, the root-mean-square of ``X_shifted`` (1 if it is 0): moment statistics are
        taken of ``X_shifted / scale``, so their magnitudes do not depend on the data's units
    monomials : (C(d+4, 4), N) float64 tensor or None, the monomial features of
        ``X_shifted / scale``, kept by estimators whose M-step runs on raw moments
    standardised : ``(X_shifted / scale, its features)`` once :meth:`in_standard_units` made them
    """

    X: torch.Tensor
    X_shifted: torch.Tensor
    shift: torch.Tensor
    sample_weight: torch.Tensor
    total_weight: float
    features: torch.Tensor | None = None
    unit_weights: bool = False
    scale: float = 1.0
    monomials: torch.Tensor | None = None
    standardised: tuple | None = None

    #: Every row is in memory (see :class:`~torchcgmm.mixture._chunked.ChunkedFitData`).
    in_memory = True

    @property
    def n_samples(self) -> int:
        return self.X.shape[0]

    @property
    def n_features(self) -> int:
        return self.X.shape[1]

    def chunks(self):
        """The rows as one :class:`FitChunk`."""
        yield FitChunk(self.X, self.X_shifted, self.features, None if self.unit_weights else self.sample_weight,
                       self.monomials)

    def keep_monomials(self, max_elements: int) -> None:
        """Build :attr:`monomials` once, if they take at most ``max_elements`` numbers."""
        if self.monomials is None and self.X.shape[0] * n_monomials(self.X.shape[1]) <= max_elements:
            self.monomials = monomial_features((self.X_shifted / self.scale).to(STATISTICS_DTYPE))

    def membership_passes(self, resp: torch.Tensor, estimator, fuzziness, unit: float = 1.0):
        """:class:`~torchcgmm.kernels.em.Passes` over the rows with the E-step's memberships ``resp``
        (kept: the rows stay in memory), in units of ``unit``."""
        X_shifted, features = self.in_standard_units() if unit != 1.0 else (self.X_shifted, self.features)
        return Passes.of(X_shifted, resp, self.sample_weight, features)

    def in_standard_units(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``X_shifted / scale`` and its quadratic features (if the data has features), made once."""
        if self.standardised is None:
            Y = self.X_shifted / self.scale
            self.standardised = (Y, None if self.features is None else quadratic_features(Y))
        return self.standardised


@dataclass
class FitState:
    """Mutable per-run state handed to the steps (iteration number, algorithm phase)."""

    iteration: int = 0
    phase: str = "main"
    fresh_start: bool = True
    #: The last iteration whose M-step screened the CGMM's axis-swap proposals (0: none yet).
    axes_screened_at: int = 0
    #: Screen them in the next M-step whatever the interval (set before convergence is declared).
    screen_axes_next: bool = False
    #: The last iteration whose M-step searched the CGMM's frames (0: none yet).
    frames_searched_at: int = 0
    #: Whether that search found every frame within its sampling noise (no step worth it).
    frames_settled: bool = False
    #: Search the frames in the next M-step whatever the interval (set before convergence is declared).
    search_frames_next: bool = False


@dataclass
class RunResult:
    params: dict
    lower_bound: float
    lower_bounds: list
    n_iter: int
    best_iter: int
    converged: bool
    stalled: bool


def initial_memberships(data: FitData, n_components: int, init_params: str, generator: torch.Generator):
    """Initial memberships ``(N, K)`` as in scikit-learn's ``_initialize_parameters``.

    ``"kmeans"``: one-hot k-means labels; ``"k-means++"``: one-hot at the k-means++ seeds;
    ``"random"``: uniform random rows normalised to one; ``"random_from_data"``: one-hot at K
    distinct random samples.
    """
    X = data.X
    n_samples = X.shape[0]
    # In a distributed fit the draws are over the global rows; this rank keeps its own.
    offset, n_total = row_offset(n_samples, X.device)
    resp = torch.zeros(n_samples, n_components, dtype=X.dtype, device=X.device)
    columns = torch.arange(n_components, device=X.device)
    if init_params == "kmeans":
        _, labels = kmeans(data.X_shifted, n_components, generator, data.sample_weight)
        resp[torch.arange(n_samples, device=X.device), labels] = 1.0
        return resp
    if init_params == "random":
        resp = torch.rand(n_total, n_components, generator=generator, dtype=torch.float64)[offset:offset + n_samples]
        return (resp / resp.sum(dim=1, keepdim=True)).to(device=X.device, dtype=X.dtype)
    if init_params == "k-means++":
        _, indices = kmeans_plusplus(data.X_shifted, n_components, generator, data.sample_weight)
    else:
        indices = torch.randperm(n_total, generator=generator)[:n_components].to(X.device)
    local = indices - offset
    owned = (local >= 0) & (local < n_samples)
    resp[local[owned], columns[owned]] = 1.0
    return resp


class BaseMixture(DensityMixin, BaseEstimator, metaclass=ABCMeta):
    """Base class for mixture models (not for direct use).

    Subclasses implement ``_initialize``, ``_estimate_weighted_log_prob``, ``_reference_shift``,
    ``_n_parameters`` and ``_sample_components``, and either ``_m_step`` (the generic
    :meth:`_e_step` hands it every row's memberships) or their own ``_e_step``; optional hooks
    are ``_finalize``, ``_partial_fit``, ``_check_parameters``, ``_on_convergence`` and, for fits
    out of core, ``_initialize_chunks`` and ``_finalize_chunks``.
    """

    _parameter_constraints: dict = {
        "n_components": [Interval(Integral, 1, None, closed="left")],
        "tol": [Interval(Real, 0.0, None, closed="left")],
        "reg_covar": [Interval(Real, 0.0, None, closed="left")],
        "max_iter": [Interval(Integral, 0, None, closed="left")],
        "n_init": [Interval(Integral, 1, None, closed="left")],
        "init_params": [Options(frozenset({"kmeans", "k-means++", "random", "random_from_data"}))],
        "random_state": [RANDOM_STATE],
        "warm_start": [BOOLEAN],
        "device": [DEVICE],
        "dtype": [DTYPE],
    }
    #: Whether :meth:`fit` may run data-parallel on torch.distributed.
    _supports_distributed = True
    #: Constraint of the optional ``logger`` parameter that the library's mixtures take.
    _logger_constraint = [NONE, _LoggerConstraint()]

    #: Names of the fitted tensors, moved together by :meth:`to`.
    _parameter_names: tuple = ()
    #: Names of the incremental statistics kept for :meth:`partial_fit` (also moved by :meth:`to`).
    _statistic_names: tuple = ()
    #: Statistics that stay float64 whatever the estimator's dtype (moved by :meth:`to`, never cast).
    _float64_statistic_names: tuple = ()
    #: Whether the estimator has a ``standardize`` parameter. ``fit`` then sets ``feature_mean_``
    #: and ``feature_scale_`` (list them in ``_statistic_names``; 0 and 1 with ``standardize=False``)
    #: and the model is fitted to, and evaluated on, ``y = (x - feature_mean_) / feature_scale_``;
    #: the densities of x carry the Jacobian ``-Σ log feature_scale_`` and samples map back.
    _standardizes_features = False

    # ------------------------------------------------------------------ hooks for subclasses

    @abstractmethod
    def _initialize(self, data: FitData, generator: torch.Generator) -> None:
        """Set the initial parameters."""

    @abstractmethod
    def _estimate_weighted_log_prob(self, X: torch.Tensor, features=None, shift=None) -> torch.Tensor:
        """``log π_k + log p(x | θ_k)`` of shape (N, K); ``features`` are
        ``quadratic_features(X - shift)`` when the fast path is used."""

    @abstractmethod
    def _reference_shift(self) -> torch.Tensor:
        """A point near the data (the mixture's mean), about which prediction features are taken."""

    def _use_features(self, n_features: int) -> bool:
        """Whether E- and M-steps run on the quadratic features (see kernels.quadratic)."""
        return use_quadratic_features(n_features, self.n_components)

    def _weighted_log_prob(self, X: torch.Tensor) -> torch.Tensor:
        """``log π_k + log p(x | θ_k)`` of ``X`` in the model's units (:meth:`_validate_predict_data`),
        as densities of the data (with :meth:`_log_jacobian`)."""
        with threads_for(fit_work(X, self.n_components)):  # small queries on one thread
            if not self._use_features(X.shape[1]):
                log_prob = self._estimate_weighted_log_prob(X)
            else:
                shift = self._reference_shift()
                log_prob = self._estimate_weighted_log_prob(X, quadratic_features(X - shift), shift)
        jacobian = self._log_jacobian()
        return log_prob + jacobian if jacobian else log_prob

    def _m_step(self, data: FitData, resp: torch.Tensor, state: FitState) -> None:
        """Update the parameters from memberships ``resp (N, K)`` (already times sample weights): the
        M-step of the generic :meth:`_e_step` (estimators that override that need not define it)."""
        raise NotImplementedError(f"{type(self).__name__} defines neither _e_step nor _m_step.")

    @abstractmethod
    def _n_parameters(self) -> int:
        """Number of free parameters (for BIC/AIC)."""

    @abstractmethod
    def _sample_components(self, labels: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Draw one sample from component ``labels[i]`` for each i; shape (n, d)."""

    def _finalize(self, data: FitData, weighted_log_prob: torch.Tensor) -> None:
        """After ``fit``: compute the incremental statistics from the training data (one pass)."""

    def _partial_fit(self, X: torch.Tensor, sample_weight: torch.Tensor) -> None:
        """Absorb new samples into the fitted model without the history."""
        raise NotImplementedError(f"{type(self).__name__} does not support partial_fit.")

    def _check_parameters(self, n_features: int) -> None:
        """Checks that involve several parameters or the data's shape (override as needed)."""

    def _fuzziness(self):
        """Fuzziness of the memberships used in the M-step (the ``fuzziness`` parameter of the
        estimators that have one); None for the posterior."""
        value = getattr(self, "fuzziness", None)
        return None if value is None else float(value)

    def _n_iter_no_change(self):
        """The ``n_iter_no_change`` parameter of the estimators that have one, else None."""
        return getattr(self, "n_iter_no_change", None)

    def _on_convergence(self, state: FitState) -> bool:
        """Called when the change is below ``tol``; return False to keep iterating (e.g. to
        switch the algorithm's phase)."""
        return True

    def _set_parameters(self, params: dict) -> None:
        for name, value in params.items():
            setattr(self, name, value)

    # ------------------------------------------------------------------ data helpers

    def _compute_device_dtype(self, X=None):
        device = resolve_device(self.device, X)
        return device, resolve_dtype(self.dtype, device)

    def _validate_predict_data(self, X, standardize: bool = True):
        """Validated ``X`` (as a tensor on the model's device and dtype) and its input info; with
        ``standardize`` in the units the model works in (see :meth:`_standardized`)."""
        if "converged_" not in self.__dict__:  # (set by fit: the model is fitted, as check_is_fitted would find)
            check_is_fitted(self)
        reference = self.weights_
        check_feature_names(self, X, reset=False)
        X, info = check_data(
            X,
            estimator_name=type(self).__name__,
            device=reference.device,
            dtype=reference.dtype,
            n_features=self.n_features_in_,
        )
        return (self._standardized(X) if standardize else X), info

    # ------------------------------------------------------------------ per-feature standardisation

    def _feature_units(self):
        """``(feature_mean_, feature_scale_)`` when the fitted model works in standardised units,
        else None (``standardize=False``, or a model saved before these attributes existed)."""
        mean, scale = self.__dict__.get("feature_mean_"), self.__dict__.get("feature_scale_")
        if mean is None or scale is None or (not bool(mean.ne(0).any()) and not bool(scale.ne(1).any())):
            return None
        return mean, scale

    def _standardized(self, X: torch.Tensor) -> torch.Tensor:
        """``(X - feature_mean_) / feature_scale_``: data in the units the model works in."""
        units = self._feature_units()
        return X if units is None else (X - units[0]) / units[1]

    def _unstandardized(self, Y: torch.Tensor) -> torch.Tensor:
        """Data units from the model's: ``Y * feature_scale_ + feature_mean_``."""
        units = self._feature_units()
        return Y if units is None else Y * units[1] + units[0]

    def _log_jacobian(self) -> float:
        """``-Σ log feature_scale_``: log p(x) = log p(y) plus this (0 without standardisation)."""
        units = self._feature_units()
        return 0.0 if units is None else -float(units[1].log().sum())

    def _fit_chunk_feature_units(self, source, name: str, device, dtype):
        """As :meth:`_fit_feature_units` for a chunk source (two more passes with ``standardize=True``):
        the source the fit then reads, and whether the input's chunks are tensors (None: unchanged)."""
        from ._chunked import StandardizedChunks, chunk_feature_units  # (_chunked imports this module)

        if not self.standardize:
            return source, None
        center, spread, tensor_input = chunk_feature_units(source, name, device, dtype)
        usable = torch.isfinite(center) & torch.isfinite(spread) & (spread > 0)
        self.feature_mean_ = torch.where(usable, center, torch.zeros_like(center))
        self.feature_scale_ = torch.where(usable, spread, torch.ones_like(spread))
        return StandardizedChunks(source, self.feature_mean_, self.feature_scale_, name, device, dtype), tensor_input

    def _fit_feature_units(self, X: torch.Tensor, sample_weight: torch.Tensor, keep: bool) -> torch.Tensor:
        """Set ``feature_mean_``/``feature_scale_`` from the training data (weighted, over every rank
        of a distributed fit; ``keep``: a warm start continues in the previous units) and return
        ``X`` in the model's units. A column of zero or non-finite spread keeps the scale 1."""
        if not self._standardizes_features:
            return X
        if not (keep and "feature_scale_" in self.__dict__):
            mean, scale = torch.zeros_like(X[0]), torch.ones_like(X[0])
            if self.standardize:
                total = reduce_sum(sample_weight.sum())
                center = reduce_sum((sample_weight[:, None] * X).sum(dim=0)) / total
                spread = (reduce_sum((sample_weight[:, None] * (X - center).square()).sum(dim=0)) / total).sqrt()
                usable = torch.isfinite(center) & torch.isfinite(spread) & (spread > 0)
                mean, scale = torch.where(usable, center, mean), torch.where(usable, spread, scale)
            self.feature_mean_, self.feature_scale_ = mean, scale
        return self._standardized(X)

    def _check_regularisation(self, scale: float) -> None:
        """Warn when ``reg_covar`` (absolute, as in scikit-learn) is not small against the data's variance."""
        if self.reg_covar > 0 and scale ** 2 < REGULARISATION_RATIO * self.reg_covar:
            warnings.warn(
                f"The data's variance ({scale ** 2:.3g} per feature, on average) is less than "
                f"{REGULARISATION_RATIO:g} times reg_covar={self.reg_covar:g}, which is added to every "
                f"covariance: the regularisation dominates what {type(self).__name__} learns. Scale the data "
                "(e.g. sklearn.preprocessing.StandardScaler) or lower reg_covar.",
                UserWarning, stacklevel=user_stacklevel())

    def _check_degenerate_features(self, X: torch.Tensor, sample_weight: torch.Tensor) -> None:
        support = X if bool((sample_weight > 0).all()) else X[sample_weight > 0]
        highest, lowest = support.max(dim=0).values, support.min(dim=0).values
        if active() is not None:
            highest, lowest = active().extreme(highest, "max"), active().extreme(lowest, "min")
        constant = (highest == lowest).nonzero().flatten().tolist()
        if not constant:
            return
        message = (
            f"Feature(s) {constant} of X have zero variance: the likelihood of a density model is "
            "unbounded along a constant feature"
        )
        if self.reg_covar == 0:
            raise ValueError(
                message + ". Drop those features (e.g. sklearn.feature_selection.VarianceThreshold) "
                "or set reg_covar > 0."
            )
        warnings.warn(
            message + f", so their density is a spike of variance reg_covar={self.reg_covar} that "
            "dominates the log-likelihood. Consider dropping them "
            "(e.g. sklearn.feature_selection.VarianceThreshold).",
            UserWarning,
            stacklevel=user_stacklevel(),
        )

    # ------------------------------------------------------------------ fitting

    def fit(self, X, y=None, sample_weight=None):
        """Estimate the parameters with the EM loop, keeping the best of ``n_init`` runs.

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features)
        y : ignored
        sample_weight : array-like of shape (n_samples,), optional
            Non-negative weights; each sample's statistics are multiplied by its weight.

        Returns
        -------
        self

        Notes
        -----
        ``X`` may also be a re-iterable of chunks (a list of arrays, or
        :func:`torchcgmm.datasets.chunks` over an array or a ``.npy`` file read by memory map):
        :class:`~torchcgmm.GaussianMixture` and :class:`~torchcgmm.CurvedGaussianMixture`
        (``algorithm="full_em"``) then hold one chunk at a time and compute the same EM iterations
        as the in-memory fit.
        """
        from ._chunked import is_chunk_source  # here, not at the top: _chunked imports this module

        if is_chunk_source(X):
            return self._fit_chunks(X, sample_weight)
        self.fit_predict(X, y, sample_weight=sample_weight)
        return self

    #: Whether :meth:`fit` accepts a re-iterable of chunks (out-of-core EM).
    _supports_chunks = False

    def _fit_chunks(self, source, sample_weight=None):
        """Out-of-core EM over a re-iterable of chunks (see :mod:`torchcgmm.mixture._chunked`)."""
        from ._chunked import scan  # (as above)

        name = type(self).__name__
        if not self._supports_chunks:
            raise NotImplementedError(
                f"{name} cannot fit from chunks. Fit GaussianMixture or CurvedGaussianMixture out of core, fit "
                "in memory, or stream chunks through partial_fit."
            )
        if sample_weight is not None:
            raise ValueError(f"{name}.fit on chunks does not take sample_weight; weight the samples in memory instead.")
        if distributed_requested():
            raise NotImplementedError("Out-of-core fitting inside a torch.distributed group is not supported; "
                                      "give each rank its shard as one array.")
        if getattr(self, "split_merge", 0) not in (0, "auto"):
            raise NotImplementedError(f"{name}.fit on chunks does not make split_merge moves (they refit components "
                                      "on their samples in memory); set split_merge=0 or 'auto' (no moves out of core) or fit in memory.")
        validate_parameters(self)
        device, dtype = self._compute_device_dtype()
        tensor_input = None
        if self._standardizes_features:
            source, tensor_input = self._fit_chunk_feature_units(source, name, device, dtype)
        data = scan(source, name, device, dtype, self._use_features)
        if tensor_input is not None:  # the chunks the fit reads are standardised tensors; the input's kind counts
            data.tensor_input = tensor_input
        elif self._standardizes_features:
            self.feature_mean_ = torch.zeros(data.n_features, device=device, dtype=dtype)
            self.feature_scale_ = torch.ones(data.n_features, device=device, dtype=dtype)
        if data.n_samples < max(2, self.n_components):
            raise ValueError(
                f"Expected n_samples >= n_components (and >= 2) but got n_components = {self.n_components}, "
                f"n_samples = {data.n_samples}. Reduce n_components or provide more samples.")
        self._check_parameters(data.n_features)
        self._check_regularisation(data.scale)
        if data.constant_features:
            if self.reg_covar == 0:
                raise ValueError(f"Feature(s) {data.constant_features} of X have zero variance: the likelihood of "
                                 "a density model is unbounded along a constant feature. Drop them or set reg_covar > 0.")
            warnings.warn(f"Feature(s) {data.constant_features} of X have zero variance; their density is a spike of "
                          f"variance reg_covar={self.reg_covar}.", UserWarning, stacklevel=user_stacklevel())
        self._fit_runs(data, make_generator(self.random_state), True, self._initialize_chunks, data.n_features,
                       data.n_samples)
        self._fitted_on_tensor = data.tensor_input
        self._finalize_chunks(data)
        if hasattr(self, "feature_names_in_"):  # chunks name no columns: names of an earlier fit do not apply
            del self.feature_names_in_
        return self

    def fit_predict(self, X, y=None, sample_weight=None):
        """Fit the model and return the most probable component of each sample.

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features)
        y : ignored
        sample_weight : array-like of shape (n_samples,), optional

        Returns
        -------
        labels : ndarray or torch.Tensor of shape (n_samples,)

        Notes
        -----
        When a ``torch.distributed`` process group is initialised, each rank passes its shard of
        the rows and the fit is that of the union of the shards (see :mod:`torchcgmm.distributed`);
        ``with torchcgmm.distributed.local():`` fits the local rows only.
        """
        if distributed_requested():
            if not self._supports_distributed:
                raise NotImplementedError(
                    f"{type(self).__name__} does not support distributed fitting; fit it on one process "
                    "(inside torchcgmm.distributed.local()) or use GaussianMixture / CurvedGaussianMixture."
                )
            if getattr(self, "split_merge", 0) not in (0, "auto"):
                raise NotImplementedError(
                    f"{type(self).__name__} makes no split_merge moves in a distributed fit (they refit components "
                    "on their samples on one process); set split_merge=0 or 'auto' (no moves in a distributed fit) or fit "
                    "inside torchcgmm.distributed.local().")
            with collective():
                return self._fit_predict(X, sample_weight)
        n_components = self.n_components if isinstance(self.n_components, Integral) else 1
        with threads_for(fit_work(X, n_components)):  # small fits on one thread (see torchcgmm._threads)
            return self._fit_predict(X, sample_weight)

    def _fit_predict(self, X, sample_weight):
        validate_parameters(self)
        name = type(self).__name__
        error = None
        try:
            device, dtype = self._compute_device_dtype(X)
            # A DataFrame's column names become feature_names_in_ (as scikit-learn's fit does first).
            check_feature_names(self, X, reset=True)
            X, info = check_data(X, estimator_name=name, device=device, dtype=dtype)
            n_samples, n_features = X.shape
            self._check_parameters(n_features)
            sample_weight = check_sample_weight(sample_weight, n_samples, device, dtype)
        except (ValueError, TypeError) as exc:
            error = exc
        agree(error)  # in a distributed fit every rank stops if one rank's data are invalid
        if active() is not None:
            widths = active().gather(torch.tensor([float(n_features)]))
            if bool((widths != n_features).any()):
                raise ValueError(f"The ranks' shards have different numbers of features {widths.int().tolist()}; "
                                 "every rank must pass the same columns.")
        _, n_total = row_offset(n_samples, X.device)
        if n_total < 2:
            raise ValueError(
                f"{name} needs at least 2 samples to estimate a covariance; got n_samples = "
                f"{n_total}. Provide more samples."
            )
        if n_total < self.n_components:
            raise ValueError(
                f"Expected n_samples >= n_components but got n_components = {self.n_components}, "
                f"n_samples = {n_total}. Reduce n_components or provide more samples."
            )
        self._check_degenerate_features(X, sample_weight)

        do_init = not (self.warm_start and hasattr(self, "converged_"))
        if not do_init:
            if self.n_features_in_ != n_features:
                raise ValueError(
                    f"X has {n_features} features, but {name} is expecting {self.n_features_in_} "
                    "features as input (warm_start=True continues the previous fit). Pass data with "
                    "the same columns or set warm_start=False."
                )
            self.to(device=device, dtype=dtype)
        X = self._fit_feature_units(X, sample_weight, keep=not do_init)
        total_weight = float(reduce_sum(sample_weight.sum()))
        shift = reduce_sum((sample_weight[:, None] * X).sum(dim=0)) / total_weight
        X_shifted = X - shift
        features = quadratic_features(X_shifted) if self._use_features(n_features) else None
        overflow = "its weighted sum overflows" if not bool(torch.isfinite(shift).all()) else (
            "the squares of its deviations overflow" if features is not None and not bool(torch.isfinite(features).all())
            else None)
        if overflow is not None:
            raise ValueError(
                f"X has values up to {float(X.abs().max()):.3g}: {overflow} {str(dtype).replace('torch.', '')}. "
                f"Divide X by a power of ten before fitting {name} (a mixture fitted to scaled data is the scaled "
                "mixture)" + ("." if dtype == torch.float64 else ", or fit in float64 (dtype=torch.float64)."))
        unit_weights = bool((sample_weight == 1).all())
        # Root-mean-square of X_shifted, taken relative to its largest entry so that no scale overflows.
        peak = X_shifted.abs().max() if X_shifted.numel() else X_shifted.new_zeros(())
        peak = float(active().extreme(peak.reshape(1), "max")) if active() is not None else float(peak)
        relative = float(reduce_sum((sample_weight[:, None] * (X_shifted / peak).square()).sum())) / total_weight \
            if peak > 0 else 0.0
        scale = peak * math.sqrt(relative) if math.isfinite(peak) and relative > 0 else 1.0
        data = FitData(X, X_shifted, shift, sample_weight, total_weight, features, unit_weights, scale)
        self._check_regularisation(scale)
        generator = make_generator(self.random_state)

        self._fit_runs(data, generator, do_init, self._initialize, n_features, n_total)
        self._fitted_on_tensor = info.is_tensor
        weighted_log_prob = self._estimate_weighted_log_prob(X, data.features, data.shift)
        labels = weighted_log_prob.max(dim=1).indices
        self._finalize(data, weighted_log_prob)
        return to_output(labels, info)

    def _fit_runs(self, data, generator, do_init, initialize, n_features, n_total) -> None:
        """The ``n_init`` EM runs; keeps the best iterate and warns if it did not converge."""
        name = type(self).__name__
        best: RunResult | None = None
        for _ in range(self.n_init if do_init else 1):
            if do_init:
                initialize(data, generator)
            previous = -math.inf if do_init else self.lower_bound_ - self._log_jacobian()
            result = self._split_and_merge(data, self._run(data, previous, fresh_start=do_init))
            # A later run must win by more than rounding: runs that reach the same optimum (often
            # with the components permuted) then give the first, whatever the summation order.
            if best is None or result.lower_bound > best.lower_bound + RUN_TIE_TOLERANCE * max(1.0, abs(best.lower_bound)):
                best = result

        self._set_parameters(best.params)
        self.converged_ = best.converged
        self.n_iter_ = best.n_iter
        self.best_iter_ = best.best_iter
        # The runs' bounds are in the model's units; reported, they are log-likelihoods of the data.
        jacobian = self._log_jacobian()
        self.lower_bound_ = best.lower_bound + jacobian if jacobian else best.lower_bound
        self.lower_bounds_ = [value + jacobian for value in best.lower_bounds] if jacobian else best.lower_bounds
        self.n_features_in_ = n_features
        self.n_samples_seen_ = n_total
        if not best.converged and self.max_iter > 0:
            if best.stalled:
                detail = (
                    f"the best log-likelihood did not improve by more than tol={self.tol} for "
                    f"n_iter_no_change={self._n_iter_no_change()} iterations (a limit cycle or a "
                    f"stall); the best iterate (iteration {best.best_iter}) is returned. Try "
                    "fuzziness=1.2, monotone=True, more n_init, or a larger tol."
                )
            else:
                detail = (
                    f"it did not converge in max_iter={self.max_iter} iterations; the best iterate "
                    f"(iteration {best.best_iter}) is returned. Increase max_iter or tol, try other "
                    "init parameters, or check for degenerate data."
                )
            # scikit-learn's sentence first (its tests and users match it), then what happened here.
            warnings.warn("Best performing initialization did not converge. Try different init parameters, or "
                          f"increase max_iter, tol, or check for degenerate data. {name}: {detail}", ConvergenceWarning,
                          stacklevel=user_stacklevel())

    def partial_fit(self, X, y=None, sample_weight=None):
        """Update the fitted model with new samples only; the history is never needed.

        On an unfitted estimator the first call fits on this batch (scikit-learn's convention).
        Afterwards each call absorbs ``X`` into the statistics kept since ``fit`` (see the
        estimator's documentation for the update it applies).

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features), or a re-iterable of chunks
            Chunks (a list of arrays, :func:`torchcgmm.datasets.chunks`) are streamed: each is
            absorbed in turn, as one call each (the first fits an unfitted estimator).
        y : ignored
        sample_weight : array-like of shape (n_samples,), optional
            Not with chunks.

        Returns
        -------
        self
        """
        from ._chunked import is_chunk_source  # here, not at the top: _chunked imports this module

        if is_chunk_source(X):
            if sample_weight is not None:
                raise ValueError(f"{type(self).__name__}.partial_fit on chunks does not take sample_weight; "
                                 "call partial_fit on each chunk with its own weights instead.")
            for chunk in X:
                self.partial_fit(chunk)
            return self
        if not hasattr(self, "converged_"):
            return self.fit(X, sample_weight=sample_weight)
        validate_parameters(self, remember=True)
        X, info = self._validate_predict_data(X, standardize=False)
        n_rows = int(X.shape[0])
        weights = check_sample_weight(sample_weight, n_rows, X.device, X.dtype, allow_all_zero=True)
        present = weights > 0
        if bool(present.any()):
            if sample_weight is not None and not bool(present.all()):
                # A zero weight is an absent sample: absent from every sum, where 0 times a far row's
                # overflowing terms would be NaN.
                X, weights = X[present], weights[present]
            with threads_for(fit_work(X, self.n_components)):
                self._partial_fit(self._standardized(X), weights)
        self.n_samples_seen_ = getattr(self, "n_samples_seen_", 0) + n_rows
        logger = getattr(self, "logger", None)
        if logger is not None:
            logger.log_partial_fit(self, self.n_samples_seen_, float(self.score(X)))
        return self

    def _snapshot(self) -> dict:
        return {name: getattr(self, name).clone() for name in self._parameter_names}

    # ------------------------------------------------------------------ split and merge

    def _split_and_merge(self, data: FitData, result: RunResult) -> RunResult:
        """Up to ``split_merge`` split-and-merge moves after an EM run (Ueda et al., 2000).

        EM does not undo a partition that its initialisation got wrong: a component left holding
        two clusters, another cut in two, one emptied. Each move drops the component whose removal
        costs the least log-likelihood and splits the one whose split gains the most
        (:meth:`_split_merge_move`), then runs EM from there; it is kept only where the run's
        log-likelihood beats the previous one by more than ``tol``, and the first move that does
        not ends the moves. Estimators without a ``split_merge`` parameter make none.
        """
        n_moves = self._split_merge_moves(data) if self.max_iter > 0 else 0
        for _ in range(n_moves):
            self._set_parameters(result.params)
            move = self._split_merge_move(data)
            if move is None:
                break
            self._set_parameters(move.params)
            candidate = self._run(data, -math.inf, fresh_start=False)
            freed = f"removed {move.removed}" if move.merged_into is None else f"merged {move.removed} into {move.merged_into}"
            _LOG.info("%s: split %d, %s (predicted %.1f nats): lower bound %.5f -> %.5f", type(self).__name__,
                      move.split, freed, move.gain - move.cost, result.lower_bound, candidate.lower_bound)
            if not candidate.lower_bound > result.lower_bound + self.tol:
                break
            result = RunResult(candidate.params, candidate.lower_bound, result.lower_bounds + candidate.lower_bounds,
                               result.n_iter + candidate.n_iter, result.n_iter + candidate.best_iter,
                               candidate.converged, candidate.stalled)
        self._set_parameters(result.params)
        return result

    def _split_merge_moves(self, data) -> int:
        """How many split-and-merge moves ``split_merge`` allows on ``data``: its number, or for
        ``"auto"`` :data:`SPLIT_AUTO_MOVES` on at least :data:`SPLIT_AUTO_SAMPLES` rows in memory on
        one process and none elsewhere (where an explicit number is refused)."""
        value = getattr(self, "split_merge", 0)
        if value != "auto":
            return value
        if not data.in_memory or active() or data.n_samples < SPLIT_AUTO_SAMPLES:
            return 0
        return SPLIT_AUTO_MOVES

    def _split_merge_move(self, data: FitData) -> SplitMergeMove | None:
        """The best split-and-merge move at the current parameters, or None where none gains.

        Removal costs come from the memberships in one E-step: without component ``j`` (the
        weights renormalised), ``log p_{-j}(x) = log p(x) + log(1 - r_j(x)) - log(1 - π_j)``. Split
        gains come from fitting this estimator with one and with two components to each
        component's hard partition (at most :data:`SPLIT_SAMPLES` strided rows, and only where it
        has :data:`SPLIT_MIN_ROWS_PER_FEATURE` rows per feature, and flagged by
        :meth:`_split_candidates`); the two fitted components take the split one's place and the
        removed one's, sharing the split one's weight. Where merging two other components costs
        less than any removal (:meth:`_cheapest_merge`), the pair's merged component takes the
        first one's place (with their joint weight) and the second one's is freed instead.
        """
        X, weight = data.X, data.sample_weight
        n_features = X.shape[1]
        log_resp, log_density = log_posterior(self._estimate_weighted_log_prob(X, data.features, data.shift))
        resp = log_resp.exp()
        weights = self.weights_.to(resp.dtype)
        total = float(weight.sum())
        keep_out = torch.log1p(-resp.clamp(max=1.0 - torch.finfo(resp.dtype).eps))
        costs = -(weight @ keep_out) + total * torch.log1p(-weights.clamp(max=1.0 - torch.finfo(resp.dtype).eps))
        labels = log_resp.argmax(dim=1)
        min_rows = SPLIT_MIN_ROWS_PER_FEATURE * (n_features + 1)
        sizes = torch.bincount(labels, minlength=self.n_components)
        eligible = torch.nonzero(sizes >= min_rows).flatten().tolist()
        partitions = {}
        for component in eligible:
            rows = torch.nonzero(labels == component).flatten()
            partitions[component] = rows[::max(1, -(-rows.numel() // SPLIT_SAMPLES))]
        best_gain, best_split, halves = 0.0, None, None
        for component in self._split_candidates(X, weight, resp, eligible):
            rows = partitions[component]
            one, two = (self._partition_fit(n, X[rows], weight[rows]) for n in (1, 2))
            gain = float(weight[labels == component].sum()) * (two.score(X[rows], sample_weight=weight[rows])
                                                               - one.score(X[rows], sample_weight=weight[rows]))
            if gain > best_gain:
                best_gain, best_split, halves = gain, component, two
        if best_split is None:
            return None
        costs[best_split] = math.inf
        removed = int(torch.argmin(costs))
        cost, merged = float(costs[removed]), None
        merge = self._cheapest_merge(X, weight, resp, log_density, best_split)
        if merge is not None and merge[0] < cost:
            cost, kept, removed, merged = merge
        if not best_gain > cost:
            return None
        params = self._snapshot()
        for name in self._parameter_names:
            if name == "weights_":
                continue
            fitted = getattr(halves, name).to(device=params[name].device, dtype=params[name].dtype)
            params[name][best_split], params[name][removed] = fitted[0], fitted[1]
            if merged is not None:
                params[name][kept] = getattr(merged, name).to(device=params[name].device, dtype=params[name].dtype)[0]
        shares = halves.weights_.to(device=weights.device, dtype=params["weights_"].dtype)
        new_weights = params["weights_"].clone()
        if merged is not None:
            new_weights[kept] = new_weights[kept] + new_weights[removed]
        new_weights[removed] = new_weights[best_split] * shares[1]
        new_weights[best_split] = new_weights[best_split] * shares[0]
        params["weights_"] = new_weights / new_weights.sum()
        return SplitMergeMove(removed, best_split, cost, best_gain, params, None if merged is None else kept)

    def _cheapest_merge(self, X: torch.Tensor, weight: torch.Tensor, resp: torch.Tensor, log_density: torch.Tensor,
                        split: int):
        """The cheapest merge of two components other than ``split``: ``(cost, kept, freed, merged)``, or None.

        The :data:`MERGE_CANDIDATES` pairs whose memberships overlap most (their cosine, the merge
        criterion of Ueda et al., 2000) are each refitted as one component on their rows of joint
        membership at least :data:`SPLIT_SCREEN_MEMBERSHIP` (at most :data:`SPLIT_SAMPLES`, evenly
        strided, weighted by it); the cost is the log-likelihood the pair's replacement by it loses
        on all rows with the other components as they are,
        ``Σ_n w_n [log p(x_n) - log(p(x_n)(1 - r_i - r_j) + (π_i + π_j) p_merged(x_n))]``. Where a
        removal would leave the other half of a cluster cut in two to explain it, a merge costs
        little.
        """
        n_components = resp.shape[1]
        if n_components < 3:
            return None
        norms = resp.norm(dim=0).clamp_min(torch.finfo(resp.dtype).tiny)
        overlap = (resp.T @ resp) / (norms[:, None] * norms[None, :])
        overlap = torch.triu(overlap, diagonal=1)
        overlap[split], overlap[:, split] = 0.0, 0.0
        order = torch.argsort(overlap.flatten(), descending=True)[:MERGE_CANDIDATES].tolist()
        weights = self.weights_.to(resp.dtype)
        best = None
        for index in order:
            first, second = divmod(index, n_components)
            if not float(overlap[first, second]) > 0.0:
                break
            joint = resp[:, first] + resp[:, second]
            rows = torch.nonzero(joint >= SPLIT_SCREEN_MEMBERSHIP).flatten()
            rows = rows[::max(1, -(-rows.numel() // SPLIT_SAMPLES))]
            if rows.numel() < SPLIT_MIN_ROWS_PER_FEATURE * (X.shape[1] + 1):
                continue
            merged = self._partition_fit(1, X[rows], weight[rows] * joint[rows].to(weight.dtype))
            log_merged = merged._estimate_weighted_log_prob(X)[:, 0].to(resp.dtype)
            rest = torch.log1p(-joint.clamp(max=1.0 - torch.finfo(resp.dtype).eps)) + log_density
            after = torch.logaddexp(rest, log_merged + (weights[first] + weights[second]).log())
            cost = float(weight.to(resp.dtype) @ (log_density - after))
            if best is None or cost < best[0]:
                best = (cost, first, second, merged)
        return best

    def _split_screen_coordinates(self, rows: torch.Tensor, weights: torch.Tensor,
                                  components: list) -> torch.Tensor:
        """The coordinates ``(K', n, d)`` the split screen reads of padded partitions ``rows``
        ``(K', n, d)`` of ``components``: here each partition's covariance eigenbasis."""
        return eigen_coordinates(rows, weights)

    def _split_candidates(self, X: torch.Tensor, weight: torch.Tensor, resp: torch.Tensor, components: list) -> list:
        """The components whose split is worth the estimator's own fits, best first.

        Each component's rows of membership at least :data:`SPLIT_SCREEN_MEMBERSHIP` (at most
        :data:`SPLIT_SAMPLES` of them, evenly strided), weighted by their memberships (where
        components overlap, a hard partition's cut tails would look bimodal), are screened at
        once by :func:`~torchcgmm.kernels.split.axis_split_gains` in the coordinates of
        :meth:`_split_screen_coordinates`; those gaining at least :data:`SPLIT_SCREEN_GAIN` nats,
        at most :data:`SPLIT_CANDIDATES` of them, are returned.
        """
        if not components:
            return []
        selected = []
        for component in components:
            rows = torch.nonzero(resp[:, component] >= SPLIT_SCREEN_MEMBERSHIP).flatten()
            selected.append(rows[::max(1, -(-rows.numel() // SPLIT_SAMPLES))])
        n_rows = max(rows.numel() for rows in selected)
        padded = X.new_zeros(len(components), n_rows, X.shape[1])
        padded_weight = weight.new_zeros(len(components), n_rows)
        unit = weight.mean()  # gains in units of the mean sample weight, whatever the weights' scale
        for index, (component, rows) in enumerate(zip(components, selected)):
            padded[index, :rows.numel()] = X[rows]
            padded_weight[index, :rows.numel()] = weight[rows] / unit * resp[rows, component].to(weight.dtype)
        gains = axis_split_gains(self._split_screen_coordinates(padded, padded_weight, components), padded_weight)
        order = torch.argsort(gains, descending=True).tolist()
        return [components[index] for index in order if float(gains[index]) >= SPLIT_SCREEN_GAIN][:SPLIT_CANDIDATES]

    def _partition_fit(self, n_components: int, X: torch.Tensor, sample_weight: torch.Tensor):
        """This estimator, with ``n_components`` and no moves, fitted to rows ``X`` in the model's units."""
        overrides = {"n_components": n_components, "split_merge": 0, "n_init": 1, "warm_start": False, "logger": None}
        if "standardize" in self.get_params():
            overrides["standardize"] = False
        model = clone(self).set_params(**overrides)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a partition's fit may stop early or have odd scales
            return model.fit(X, sample_weight=sample_weight)

    @staticmethod
    def _log_likelihood_sum(chunk: FitChunk, log_prob_norm: torch.Tensor) -> torch.Tensor:
        """``Σ w_n log p(x_n)`` over one chunk."""
        return (log_prob_norm if chunk.sample_weight is None else chunk.sample_weight * log_prob_norm).sum()

    def _mean_log_likelihood(self, data, total: torch.Tensor) -> float:
        """The mean log-likelihood from the chunks' summed :meth:`_log_likelihood_sum` (over the ranks)."""
        value = float(reduce_sum(total)) / data.total_weight
        if not math.isfinite(value):
            raise ValueError(
                f"The log-likelihood of {type(self).__name__} became {value}: the data are "
                "degenerate for this model. Increase reg_covar, scale the data, or reduce "
                "n_components."
            )
        return value

    def _e_step(self, data, fuzziness):
        """E-step: the mean log-likelihood at the current parameters and the M-step to apply
        (a callable of the run state).

        This generic step hands the M-step every row's memberships, so it holds them all (the
        in-memory fit is one chunk); estimators that fit out of core override it to fold each chunk
        into sufficient statistics instead.
        """
        total, kept = 0.0, []
        for _, resp, log_likelihood in self._chunk_memberships(data, fuzziness):
            total = total + log_likelihood
            kept.append(resp)
        resp = kept[0] if len(kept) == 1 else torch.cat(kept)
        return self._mean_log_likelihood(data, total), lambda state: self._m_step(data, resp, state)

    def _chunk_memberships(self, data, fuzziness):
        """The E-step's pass over the data (one chunk in memory): every chunk with its memberships
        ``(n, K)`` times its sample weights and its ``Σ_n w_n log p(x_n)``."""
        for chunk in data.chunks():
            resp, log_prob_norm = memberships(self._estimate_weighted_log_prob(chunk.X, chunk.features, data.shift),
                                              fuzziness, overwrite=True)
            if chunk.sample_weight is not None:
                resp = resp.mul_(chunk.sample_weight[:, None])
            yield chunk, resp, self._log_likelihood_sum(chunk, log_prob_norm)

    def _final_log_likelihood(self, data) -> float:
        total = 0.0
        for chunk in data.chunks():
            _, log_prob_norm = log_posterior(self._estimate_weighted_log_prob(chunk.X, chunk.features, data.shift))
            total = total + self._log_likelihood_sum(chunk, log_prob_norm)
        return self._mean_log_likelihood(data, total)

    def _run(self, data: FitData, previous: float, fresh_start: bool = True) -> RunResult:
        """One EM run from the current parameters; returns its best iterate."""
        fuzziness = self._fuzziness()
        patience = self._n_iter_no_change()
        state = FitState(fresh_start=fresh_start)
        logger = getattr(self, "logger", None)
        lower_bounds: list = []
        best_params, best_ll, best_iter = None, -math.inf, 0
        since_improvement = 0
        converged = stalled = False
        n_iter = 0
        verbose, interval = getattr(self, "verbose", 0), getattr(self, "verbose_interval", 10)
        if verbose:
            _LOG.info("%s: initialisation done (lower bound %.5f)", type(self).__name__, previous)
        started = time.perf_counter()
        for n_iter in range(1, self.max_iter + 1):
            state.iteration = n_iter
            log_likelihood, m_step = self._e_step(data, fuzziness)
            lower_bounds.append(log_likelihood)
            if logger is not None:
                logger.log_em_iteration(self, n_iter, log_likelihood)
            if verbose >= 2 and n_iter % interval == 0:
                _LOG.info("  Iteration %d\t time lapse %.5fs\t ll change %.5f", n_iter, time.perf_counter() - started,
                          log_likelihood - previous)
                started = time.perf_counter()
            if log_likelihood > best_ll + self.tol or best_params is None:
                since_improvement = 0
            else:
                since_improvement += 1
            if log_likelihood > best_ll or best_params is None:
                best_params, best_ll, best_iter = self._snapshot(), log_likelihood, n_iter - 1
            m_step(state)
            change = log_likelihood - previous
            previous = log_likelihood
            if abs(change) < self.tol:
                if self._on_convergence(state):
                    converged = True
                    break
                previous = -math.inf
            if patience is not None and since_improvement >= patience:
                stalled = True
                break
        if verbose:
            _LOG.info("%s: initialisation %s after %d iterations (lower bound %.5f)", type(self).__name__,
                      "converged" if converged else "did not converge", n_iter, lower_bounds[-1] if lower_bounds else previous)
        final_ll = self._final_log_likelihood(data)
        if final_ll >= best_ll or best_params is None:
            best_params, best_ll, best_iter = self._snapshot(), final_ll, n_iter
        return RunResult(best_params, best_ll, lower_bounds, n_iter, best_iter, converged, stalled)

    # ------------------------------------------------------------------ inference

    def score_samples(self, X):
        """Log-density ``log Σ_k π_k p(x | θ_k)`` of each sample (Eq. 3.27).

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features)

        Returns
        -------
        ndarray or torch.Tensor of shape (n_samples,)
        """
        X, info = self._validate_predict_data(X)
        return to_output(log_sum_exp(self._weighted_log_prob(X), dim=1), info)

    def score(self, X, y=None, sample_weight=None):
        """Mean (weighted) log-likelihood per sample.

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features)
        y : ignored
        sample_weight : array-like of shape (n_samples,), optional

        Returns
        -------
        float
        """
        X, _ = self._validate_predict_data(X)
        weights = check_sample_weight(sample_weight, X.shape[0], X.device, X.dtype)
        log_prob = log_sum_exp(self._weighted_log_prob(X), dim=1)
        return float((weights * log_prob).sum() / weights.sum())

    def predict_proba(self, X):
        """Posterior probability of each component for each sample (Eq. 4.4).

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features)

        Returns
        -------
        ndarray or torch.Tensor of shape (n_samples, n_components)
        """
        X, info = self._validate_predict_data(X)
        log_resp, _ = log_posterior(self._weighted_log_prob(X))
        return to_output(log_resp.exp(), info)

    def predict(self, X):
        """Most probable component of each sample.

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features)

        Returns
        -------
        ndarray or torch.Tensor of shape (n_samples,), int64
        """
        X, info = self._validate_predict_data(X)
        return to_output(self._weighted_log_prob(X).max(dim=1).indices, info)

    def sample(self, n_samples=1):
        """Draw samples from the fitted mixture (seeded by ``random_state``).

        Parameters
        ----------
        n_samples : int

        Returns
        -------
        X : ndarray or torch.Tensor of shape (n_samples, n_features)
            A tensor when the model was fitted on a tensor, else an ndarray.
        labels : ndarray or torch.Tensor of shape (n_samples,)
            The component of each sample, sorted.
        """
        check_is_fitted(self)
        if isinstance(n_samples, bool) or not isinstance(n_samples, Integral) or n_samples < 1:
            raise ValueError(
                f"Invalid value for 'n_samples': {n_samples!r}. The sampling requires at least "
                "one sample."
            )
        generator = make_generator(self.random_state)
        weights = self.weights_.detach().to("cpu", torch.float64)
        labels = torch.multinomial(weights, int(n_samples), replacement=True, generator=generator)
        labels = labels.sort().values.to(self.weights_.device)
        samples = self._unstandardized(self._sample_components(labels, generator))
        if getattr(self, "_fitted_on_tensor", False):
            return samples, labels
        return samples.cpu().numpy(), labels.cpu().numpy()

    def _standard_normal(self, shape, generator: torch.Generator) -> torch.Tensor:
        draws = torch.randn(shape, generator=generator, dtype=torch.float64)
        return draws.to(device=self.weights_.device, dtype=self.weights_.dtype)

    def bic(self, X):
        """Bayesian information criterion ``-2 L + ln(N) n_free`` (Eq. 4.27, counts in docs/concepts.md, "Estimation").

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features)

        Returns
        -------
        float
        """
        n_samples = self._validate_predict_data(X)[0].shape[0]
        return -2.0 * self.score(X) * n_samples + self._n_parameters() * math.log(n_samples)

    def aic(self, X):
        """Akaike information criterion ``-2 L + 2 n_free``.

        Parameters
        ----------
        X : array-like or torch.Tensor of shape (n_samples, n_features)

        Returns
        -------
        float
        """
        n_samples = self._validate_predict_data(X)[0].shape[0]
        return -2.0 * self.score(X) * n_samples + 2.0 * self._n_parameters()

    def to(self, device=None, dtype=None):
        """Move the fitted tensors to ``device`` and/or ``dtype`` (in place); returns self.

        Parameters
        ----------
        device : str or torch.device, optional
        dtype : torch.dtype or str, optional
        """
        check_is_fitted(self)
        target_device = resolve_device(device, self.weights_) if device is not None else self.weights_.device
        target_dtype = resolve_dtype(dtype, target_device) if dtype is not None else self.weights_.dtype
        for name in self._parameter_names + self._statistic_names:
            if not hasattr(self, name):
                continue
            value = getattr(self, name)
            dtype_of = target_dtype if value.is_floating_point() else value.dtype
            if name in self._float64_statistic_names:
                dtype_of = value.dtype
            setattr(self, name, value.to(device=target_device, dtype=dtype_of))
        return self

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = False
        return tags

    def __init_subclass__(cls, **kwargs):
        # Fitted arrays read in the namespace of fit's input (torchcgmm/_arrays.py).
        super().__init_subclass__(**kwargs)
        wrap_public_methods(cls, cls._parameter_names + cls._statistic_names)


wrap_public_methods(BaseMixture)
