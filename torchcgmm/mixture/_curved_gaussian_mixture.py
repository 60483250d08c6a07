"""Curved Gaussian mixture (thesis Chs. 3–4): full EM (Alg. 2) and EM + optimisation (Alg. 3)."""

from __future__ import annotations

import math
import warnings
from numbers import Integral, Real
from typing import NamedTuple

import numpy as np
import torch

from .._distributed import reduce_sum
from .._validation import BOOLEAN, NONE, Interval, Options, user_stacklevel
from ..kernels.curved import (
    CurvedParameters,
    LocalCoordinateMap,
    bend,
    curved_log_prob,
    curved_log_prob_local,
    curved_map_inverse,
    local_coordinate_map,
    mapped_local_coordinates,
)
from ..kernels.curved_em import fixed_frame_update, full_em_m_step, moment_m_step, optimization_step
from ..kernels.em import (
    FrameMomentSums,
    Passes,
    component_floor,
    curved_moments,
    expected_complete_log_likelihood,
    frame_moment_sums,
    freeze_components,
    gaussian_parameters,
    hard_memberships,
    pass_moments,
    weighted_moments,
)
from ..kernels.frame_statistics import subsamples_proposals
from ..kernels.incremental import IncrementalState, incremental_step, state_from_moments
from ..kernels.init import kmeans, kmeans_plusplus
from ..kernels.linalg import continuous_rotations, sorted_eigh
from ..kernels.memberships import log_sum_exp, memberships
from ..kernels.moments import (
    STATISTICS_DTYPE,
    frame_moment_sums_from_raw,
    frame_moments,
    monomial_features_any_order,
    n_monomials,
    raw_moment_sums,
    unpack_moments,
)
from ._base import BaseMixture, FitData, FitState, initial_memberships
from ._chunked import data_moments, initial_moments, passes

#: A component whose summed membership falls below this fraction of the total weight is
#: "empty": it keeps its previous parameters (frozen) until it gathers mass again.
EMPTY_FRACTION = 1e-6

#: The moment statistics (``C(d+4, 4)`` per component) are used while there are at most this many
#: monomials (d ≤ 30); beyond, the profile frame search of ``fit`` runs on passes over the samples
#: and ``partial_fit`` falls back to ``incremental_update="centered"``.
MAX_MONOMIALS = 50_000

#: ``fit`` uses the moment statistics while its monomial features ``N · C(d+4, 4)`` take at most this
#: many numbers (256 MiB in float64, kept for the whole fit). Beyond that the one GEMM on the
#: monomials per iteration costs more than the same Newton search on passes over the samples, which
#: larger fits use instead (see docs/performance.md); ``partial_fit`` always uses the moments.
MOMENT_FIT_ELEMENTS = 1 << 25

#: On the samples, where the axis-swap proposals are screened on a subsample, they are screened in
#: the first M-step of a run, every this many M-steps after it, and once more before the fit
#: declares convergence (:meth:`CurvedGaussianMixture._screens_axes`; docs/design_measurements.md,
#: "The axis screen at intervals").
AXIS_SCREEN_INTERVAL = 4

#: On the moments the frames count as settled (the search pauses, ``frame_search_interval``) where no
#: step was predicted to gain this share of its frame's sampling noise: the share below which a step
#: on the samples is not worth a pass (``SampleFrameStatistics.step_noise_share``). On the samples,
#: where every search costs two passes, the whole noise (docs/design_measurements.md, "Frame steps
#: within the noise").
MOMENT_SETTLED_SHARE = 0.1

#: Data scales (root-mean-square about the mean) outside this range run the sample-based M-steps in
#: standard units (``u_1⁴`` of data at 1e100 would overflow, of data at 1e-100 underflow).
SAFE_SCALES = (1e-30, 1e30)

#: Without ``standardize=True``, ``fit`` warns when the columns' spreads differ by more than this
#: factor (``_warn_mixed_scales``; what such spreads cost: docs/design_measurements.md, "Mixed column scales").
MIXED_SCALE_RATIO = 3.0

#: ``partial_fit`` runs the frame search once the mass absorbed since the last one reaches this
#: fraction of the kept mass (smaller batches update a, S and π at the current frame in closed form).
FRAME_SEARCH_FRACTION = 0.01

#: EM rounds that ``partial_fit`` runs on each batch at most (the history's statistics fixed; it
#: stops earlier once the batch's memberships move by less than ``MEMBERSHIP_TOL`` per unit weight).
INCREMENTAL_ROUNDS = 5
MEMBERSHIP_TOL = 1e-3

#: A ``partial_fit`` call absorbed sample by sample (``batch_size=1``) is also absorbed as one batch
#: while its monomial features (``n_rows · C(d+4, 4)`` numbers) number at most this many (128 MiB in
#: float64; a batch builds them once for its rounds); larger calls are absorbed sample by sample only.
WHOLE_CALL_ELEMENTS = 1 << 24

#: ``partial_fit`` batches of at most this many rows take the next batch's first memberships in the
#: same E-step as their own settling check (both are dispatch-bound at that size).
LOOKAHEAD_ROWS = 16


def _absorb(sums: torch.Tensor, pending: list) -> torch.Tensor:
    """``sums`` plus the raw moment sums of the pending ``(Y, memberships)`` batches, in one pass
    (tensors, or the host's ndarrays)."""
    if not pending:
        return sums
    concatenate = np.concatenate if isinstance(pending[0][0], np.ndarray) else torch.cat
    Y, resp = (concatenate([item[index] for item in pending]) for index in (0, 1))
    return sums + raw_moment_sums(Y, resp)


class FrameSumsCache(NamedTuple):
    """What ``partial_fit`` leaves for its next call when its frames did not move: the frame moment
    sums of everything kept at those frames, so that a stream fed a few samples per call does not
    rebuild them from the raw sums each call. Valid while ``moment_sums``, ``centers`` and
    ``rotations`` are the estimator's own tensors (the same objects)."""

    moment_sums: torch.Tensor
    centers: torch.Tensor
    rotations: torch.Tensor
    host: bool
    frames: tuple[torch.Tensor, torch.Tensor]
    coordinate_map: LocalCoordinateMap
    at_frames: FrameMomentSums


class LocalParameters(NamedTuple):
    """``partial_fit``'s parameters at fixed frames, in the kept statistics' standardised units and
    dtype: variances ``(K, d)``, curvatures ``(K, d)``, log-weights and weights ``(K,)``. Tensors,
    or ndarrays for one-sample batches on the host."""

    variances: torch.Tensor
    curvatures: torch.Tensor
    log_weights: torch.Tensor
    weights: torch.Tensor


class MixedScaleWarning(UserWarning):
    """``CurvedGaussianMixture.fit`` on columns whose spreads differ by more than
    :data:`MIXED_SCALE_RATIO` (a curved Gaussian is not invariant to scaling one column)."""


def _scaled_rows(X_shifted: torch.Tensor, scale: float, monomials: torch.Tensor | None) -> torch.Tensor | None:
    """The rows :func:`raw_moment_sums` builds its monomials from, ``(x - c) / scale``; ``None``
    where the monomials are kept (the sums are then one GEMM on them, and the rows unused)."""
    return None if monomials is not None else X_shifted / scale


def _working_unit(scale: float) -> float:
    """The unit the sample-based curved M-steps work in: 1 within :data:`SAFE_SCALES`, else the data's scale."""
    return 1.0 if SAFE_SCALES[0] < scale < SAFE_SCALES[1] else scale


def _standardised_frame(frame, scale: float):
    """Frame moments of ``u / scale`` from those of ``u`` (E[u], E[uuᵀ], E[u_1² u], E[u_1⁴])."""
    return type(frame)(frame.mean / scale, frame.second / scale ** 2, frame.cubic / scale ** 3,
                       frame.quartic / scale ** 4)


class CurvedGaussianMixture(BaseMixture):
    """Mixture of Gaussians with curved principal axes (CGMM), thesis Eqs. 3.27 and 4.1–4.26.

    Component ``k`` maps ``x`` to its curved space ``z = f_k(x) = A_k(R_k(x - C_k))`` with
    ``A_k(u) = u + a_k ⊙ u_1²`` and has density ``N(f_k(x) | 0, diag(s_k))`` (docs/concepts.md, "Conventions").

    Parameters
    ----------
    n_components : int, default=1
    standardize : bool, default=False
        Fit the mixture to each column standardised, ``y = (x - feature_mean_) / feature_scale_``
        (the training data's weighted mean and spread). A curved Gaussian is not invariant to
        scaling one column (a rotation mixes the columns, and a parabola stretched along a direction
        other than its axes is not a parabola of the family), so on columns of different spreads it
        fits far worse than on the same data standardised (docs/design_measurements.md, "Mixed
        column scales"). Every method takes and returns data in its own units: densities include
        the Jacobian ``-Σ log feature_scale_``, ``sample`` maps back, ``partial_fit`` absorbs new
        data in the units of ``fit``; ``centers_``, ``rotations_``, ``variances_`` and
        ``curvatures_`` (and every kept statistic) are those of the standardised data.
        :class:`~torchcgmm.CGMR` folds the units into its own.
    algorithm : {"full_em", "em_opt"}, default="full_em"
        ``"full_em"``: Alg. 2, every parameter updated in every iteration in the order
        memberships → π → R (hard-partition PCA, 4.6–4.7) → C (4.8) → S (4.9–4.10) → a (4.13).
        ``"em_opt"``: Alg. 3, a flat GMM EM for the first half of ``max_iter`` (or until it
        converges), then per-component Alg. 1 steps on the hard partitions (π kept).
    frame_update : {"profile", "thesis"}, default="profile"
        How each component's frame (rotation R_k, centre C_k) is re-estimated in the M-step.
        ``"profile"``: maximise the EM objective over (R_k, C_k) with a_k and S_k profiled out in
        closed form (Newton steps on the principal axis and the centre, each kept only if it does
        not lower the objective, see ``frame_statistics``): a generalised EM whose
        log-likelihood never decreases under posterior memberships. ``"thesis"``: R_k from the PCA of the hard
        partition (4.6–4.7) and C_k = f⁻¹(E[f(x)]) (4.8), as in Alg. 2. On strongly bent
        clusters the PCA's eigenvalues are nearly equal and its axes swing far from the curve, so
        "thesis" stalls far from the optimum (docs/design_measurements.md).
    frame_steps : int, default=1
        Newton steps of the profile frame search per M-step (the first also proposes every
        comparable axis as the curved one; a line search keeps the objective from falling: a
        generalised-EM step, and the EM iterations carry the search on). With
        ``frame_statistics="subsample"``, 15 times this many L-BFGS iterations.
    frame_statistics : {"auto", "moments", "samples", "subsample"}, default="auto"
        What the profile frame search of ``fit`` runs on; the first two give the same steps (the
        same objective, value, gradient and Hessian). ``"moments"``: each component's raw
        moments up to order 4 (one GEMM on the ``C(d+4, 4)`` monomial features per iteration, the
        features kept while they take at most ``2**25`` numbers and rebuilt in blocks beyond).
        ``"samples"``: passes over all samples: one GEMM on the quadratic features for the Newton
        model's value and gradient, its curvature term and the axis proposals on an evenly
        strided subsample of at most 8192 samples, and one projection per line-search round,
        which checks every step on all samples. ``"auto"``: moments up to ``2**25`` monomial
        numbers, samples beyond. ``"subsample"``: the previous search, L-BFGS on the strided
        subsample with its step checked on all samples (kept for comparison, see
        ``docs/performance.md``). ``partial_fit`` always uses the moments (d ≤ 30).
    frame_search_interval : int, default=4
        After a frame search in which no component's Newton step was predicted to gain its
        frame's sampling noise (``d/2`` nats, the gain of fitting the frame's ``d`` numbers to
        noise; on the moments a tenth of it), the M-steps keep each principal axis and the
        centre's position along it (axes 2..d, the centre across them, ``a_k`` and ``S_k`` still
        in closed form: one pass on the samples, one contraction on the moments) and search again
        every this many M-steps; convergence is only declared right after a search. On data
        without curvature (round clusters) that skips most searches; bent components' steps gain
        more than the noise, so their frames are searched in every M-step.
        1: every M-step searches (docs/design_measurements.md, "Frame steps within the noise").
    fuzziness : None or float > 1, default=None
        ``None``: posterior memberships; ``m > 1``: fuzzy memberships ψ = softmax(ℓ/(m − 1))
        (Eq. 4.17, docs/concepts.md, "Conventions") in the M-step. ``m = 2`` equals the posterior.
    variance_update : {"diagonal", "eigen"}, default="diagonal"
        ``"diagonal"``: S = diag(Σ_CS), the maximum-likelihood choice; ``"eigen"``: the
        eigenvalues of Σ_CS as in Eq. 4.10 (for the thesis's figures).
    monotone : bool, default=False
        For ``frame_update="thesis"`` (full EM): a component's new (R_k, C_k) is accepted only
        when it does not lower the EM objective (docs/concepts.md, "Estimation"); with posterior memberships
        and ``"diagonal"`` variances the log-likelihood then never decreases.
    tol : float, default=1e-3
        Convergence threshold on the change of the mean log-likelihood per sample.
    reg_covar : float, default=1e-6
        Added to every variance.
    max_iter : int, default=100
    n_iter_no_change : int or None, default=20
        Stop (``converged_=False``, ConvergenceWarning) when the best log-likelihood has not risen
        by more than ``tol`` for this many iterations: the limit cycles and stalls of the
        thesis's EM (docs/concepts.md, "Estimation"). None disables it.
    n_init : int, default=1
    split_merge : int or "auto", default="auto"
        Split-and-merge moves after each EM run (Ueda et al., 2000), at most this many: EM does
        not undo an initial partition that left a component holding two clusters, cut another in
        two or emptied one. A screen flags the components whose memberships are bimodal along an
        axis of their own unbent coordinates (two univariate Gaussians against one, all
        components at once; a bent cluster that its component fits is not flagged); each move
        splits the flagged one whose two-component fit gains the most on its hard partition (at
        most 1000 strided rows of it), frees a slot for its second half by dropping the component
        whose removal costs the least log-likelihood or merging the overlapping pair that costs
        less, runs EM from there and is kept only where the log-likelihood rises by more
        than ``tol``; the first move that does not ends them. ``"auto"``: up to 5 moves on fits of
        at least 50,000 rows in memory on one process, none on smaller ones (where the screen
        and the small fits would cost more than the EM fit itself) or out of core and
        distributed; a number makes the moves in memory on one process only
        (docs/design_measurements.md, "Split and merge").
    init_params : {"kmeans", "k-means++", "random", "random_from_data"}, default="kmeans"
        The initial partition (Alg. 2 uses k-means); a_k starts at 0.
    init_covariance : {"cluster", "global"}, default="cluster"
        ``"cluster"``: each component starts as the Gaussian of its initial cluster (weights,
        mean, PCA of its covariance), as :class:`~torchcgmm.GaussianMixture` does.
        ``"global"``: Alg. 2's initialisation, R_k and S_k from Cov(X) for every component and
        π_k = 1/K (why "cluster" is the default: docs/design_measurements.md).
    batch_size : int, default=1
        Samples absorbed per step of :meth:`partial_fit`. 1 is the thesis's sequential Alg. 4;
        larger batches apply the same approximations to sums over the batch (memberships
        computed once per batch), vectorised for speed. With the default update, a call of 1 that
        brings at least :data:`FRAME_SEARCH_FRACTION` of the kept mass is also absorbed as one
        batch, and the one of the two that scores higher on the incremental EM's objective is kept
        (docs/concepts.md, "A call absorbed both ways").
    incremental_update : {"em", "centered", "thesis"}, default="em"
        How :meth:`partial_fit` learns from new samples. ``"em"``: an incremental EM on the kept
        moment sums (``moment_sums_``): for each batch, EM rounds with the history's statistics
        fixed and the full profile M-step, rotations included, then the batch's sums join the kept
        ones (see docs/concepts.md, "Incremental learning"). ``"thesis"``: Alg. 4 as printed (R_k
        fixed), which takes the history's curved-space mean as 0. ``"centered"``: Alg. 4 keeping
        that mean (``curved_means_``), which is 0 at a fixed point of the thesis's batch update but
        not at the profile-likelihood optimum. ``"em"`` falls back to ``"centered"`` with a warning
        where no moment sums are kept (d > 30).
    random_state, warm_start, device, dtype, logger
        As in :class:`~torchcgmm.GaussianMixture`.

    Attributes
    ----------
    weights_ : torch.Tensor of shape (n_components,)
    centers_ : torch.Tensor of shape (n_components, n_features)
    rotations_ : torch.Tensor of shape (n_components, n_features, n_features)
        Rows are the component's axes, row 0 the principal (curved) one.
    variances_ : torch.Tensor of shape (n_components, n_features)
    curvatures_ : torch.Tensor of shape (n_components, n_features)
        Column 0 is always 0.
    converged_, n_iter_, best_iter_, lower_bound_, lower_bounds_, n_features_in_, feature_names_in_
        As in :class:`~torchcgmm.GaussianMixture`; the returned parameters are those of the
        best iterate, and ``lower_bound_`` is their mean log-likelihood.
    moment_sums_ : torch.Tensor of shape (n_components, C(d+4, 4)), float64
        The raw moment sums of everything absorbed (``incremental_update="em"``; d ≤ 30).
    mass_since_frame_search_ : torch.Tensor of shape (), float64
        The weight ``partial_fit`` absorbed since its last frame search, counted across calls
        (0 after ``fit``): the search runs once it reaches :data:`FRAME_SEARCH_FRACTION` of the
        kept mass.
    statistics_shift_ : torch.Tensor of shape (n_features,), float64
    statistics_scale_ : torch.Tensor of shape (), float64
        The units of every kept statistic: ``y = (x - statistics_shift_) / statistics_scale_``.
    memberships_sum_ : torch.Tensor of shape (n_components,)
        ω_k (Eq. 5.1), Alg. 4's statistics (standardised units) together with
    curved_covariances_ : torch.Tensor of shape (n_components, n_features, n_features)
        Σ_k (Eq. 5.4),
    curvature_numerators_ : torch.Tensor of shape (n_components, n_features)
        γ_k (Eq. 5.8), and
    curvature_denominators_ : torch.Tensor of shape (n_components,)
        λ_k (Eq. 5.9). Computed from the training data at the end of ``fit``.
    curved_means_ : torch.Tensor of shape (n_components, n_features)
        m_k = E_ψ[f_k(x)], used by ``incremental_update="centered"``.
    n_samples_seen_ : int
    feature_mean_, feature_scale_ : torch.Tensor of shape (n_features,)
        The units the model works in, ``y = (x - feature_mean_) / feature_scale_``: the training
        data's weighted mean and spread with ``standardize=True`` (a column of zero spread keeps
        the scale 1), 0 and 1 otherwise.

    Notes on partial_fit
    --------------------
    The kept state is O(K d⁴) with the default update (``C(d+4, 4)`` float64 numbers per
    component: 64 KB at d = 10, K = 8) and O(K d²) with Alg. 4; both are independent of the number
    of samples seen.

    Notes
    -----
    Empty components: a component whose summed membership falls below ``1e-6`` of the total
    weight keeps its previous parameters (it is frozen, its weight tiny but positive); a
    component with fewer than ``d + 1`` points in its hard partition keeps its rotation; one with
    fewer than ``2(d + 1)`` points stays flat in the profile M-step, in its mean and principal axes
    (the flat Gaussian's optimal frame); every curvature is bounded by
    ``|a_j| √(E[u_1²] + reg_covar) ≤ 3``, Alg. 4's too; a curvature whose denominator ``Σ r u_1⁴``
    vanishes keeps its previous value. No NaN or inf reaches a fitted attribute.
    """

    _parameter_constraints = {
        **BaseMixture._parameter_constraints,
        "logger": BaseMixture._logger_constraint,
        "algorithm": [Options(frozenset({"full_em", "em_opt"}))],
        "frame_update": [Options(frozenset({"profile", "thesis"}))],
        "frame_steps": [Interval(Integral, 0, None, closed="left")],
        "frame_search_interval": [Interval(Integral, 1, None, closed="left")],
        "frame_statistics": [Options(frozenset({"auto", "moments", "samples", "subsample"}))],
        "init_covariance": [Options(frozenset({"cluster", "global"}))],
        "batch_size": [Interval(Integral, 1, None, closed="left")],
        "incremental_update": [Options(frozenset({"em", "centered", "thesis"}))],
        "fuzziness": [NONE, Interval(Real, 1.0, None, closed="neither")],
        "variance_update": [Options(frozenset({"diagonal", "eigen"}))],
        "monotone": [BOOLEAN],
        "n_iter_no_change": [NONE, Interval(Integral, 1, None, closed="left")],
        "standardize": [BOOLEAN],
        "split_merge": [Interval(Integral, 0, None, closed="left"), Options(frozenset({"auto"}))],
    }
    _parameter_names = ("weights_", "centers_", "rotations_", "variances_", "curvatures_")
    _standardizes_features = True
    _statistic_names = ("memberships_sum_", "curved_covariances_", "curvature_numerators_", "curvature_denominators_",
                        "curved_means_", "moment_sums_", "mass_since_frame_search_", "statistics_shift_",
                        "statistics_scale_", "feature_mean_", "feature_scale_")
    _float64_statistic_names = ("moment_sums_", "mass_since_frame_search_", "statistics_shift_", "statistics_scale_")

    def __init__(
        self,
        n_components=1,
        *,
        standardize=False,
        algorithm="full_em",
        frame_update="profile",
        frame_steps=1,
        frame_statistics="auto",
        frame_search_interval=4,
        fuzziness=None,
        variance_update="diagonal",
        monotone=False,
        tol=1e-3,
        reg_covar=1e-6,
        max_iter=100,
        n_iter_no_change=20,
        n_init=1,
        split_merge="auto",
        init_params="kmeans",
        init_covariance="cluster",
        batch_size=1,
        incremental_update="em",
        random_state=None,
        warm_start=False,
        device=None,
        dtype=None,
        logger=None,
    ):
        self.n_components = n_components
        self.standardize = standardize
        self.algorithm = algorithm
        self.frame_update = frame_update
        self.frame_steps = frame_steps
        self.frame_statistics = frame_statistics
        self.frame_search_interval = frame_search_interval
        self.fuzziness = fuzziness
        self.variance_update = variance_update
        self.monotone = monotone
        self.tol = tol
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_iter_no_change = n_iter_no_change
        self.n_init = n_init
        self.split_merge = split_merge
        self.init_params = init_params
        self.init_covariance = init_covariance
        self.batch_size = batch_size
        self.incremental_update = incremental_update
        self.random_state = random_state
        self.warm_start = warm_start
        self.device = device
        self.dtype = dtype
        self.logger = logger

    # ------------------------------------------------------------------ hooks

    def _warn_mixed_scales(self, spreads: torch.Tensor) -> None:
        """A curved Gaussian is not invariant to scaling one column (a rotation mixes the columns):
        without ``standardize=True``, columns of different spreads cost it much of its fit."""
        spreads = spreads[spreads > 0]
        if spreads.numel() < 2:
            return
        ratio = float(spreads.max() / spreads.min())
        if ratio > MIXED_SCALE_RATIO:
            warnings.warn(
                f"The columns of X differ in spread by a factor of {ratio:.3g}: a curved Gaussian is not invariant "
                f"to scaling one column, and on such data {type(self).__name__} can fit far worse than on the same "
                "data standardised, even below a flat GaussianMixture (docs/design_measurements.md, \"Mixed column "
                "scales\"). Set standardize=True (the model then works on each column standardised; every method "
                "still takes and returns data in its own units). torchcgmm.CGMR standardises its data itself. "
                "Where the scales are meant (near-constant columns that standardising would turn into "
                "unit-variance noise), silence this with "
                "warnings.simplefilter('ignore', torchcgmm.mixture.MixedScaleWarning).",
                MixedScaleWarning, stacklevel=user_stacklevel(),
            )

    def _initialize(self, data: FitData, generator: torch.Generator) -> None:
        self._warn_mixed_scales((data.sample_weight[:, None] * data.X_shifted.square()).sum(0).sqrt())
        K = self.n_components
        X_shifted, weights = data.X_shifted, data.sample_weight
        zero = torch.zeros_like(data.shift)
        if self.init_covariance == "cluster":
            # Each component starts as the Gaussian of its initial cluster (as GaussianMixture).
            resp = initial_memberships(data, K, self.init_params, generator)
            moments = weighted_moments(X_shifted, resp * weights[:, None], data.features)
            counts, centers, covariances = gaussian_parameters(moments, zero, self.reg_covar)
            eigenvalues, rotations = sorted_eigh(covariances)
            self.weights_ = counts / counts.sum()
        else:
            # Alg. 2: k-means centres, R and S of Cov(X) for every component, π = 1/K.
            if self.init_params == "kmeans":
                centers, _ = kmeans(X_shifted, K, generator, weights)
            elif self.init_params == "k-means++":
                centers, _ = kmeans_plusplus(X_shifted, K, generator, weights)
            else:
                resp = initial_memberships(data, K, self.init_params, generator)
                moments = weighted_moments(X_shifted, resp * weights[:, None], data.features)
                centers = gaussian_parameters(moments, zero, 0.0)[1]
            moments = weighted_moments(X_shifted, weights[:, None], data.features)
            eigenvalues, rotations = sorted_eigh(gaussian_parameters(moments, zero, self.reg_covar)[2])
            d = X_shifted.shape[1]
            eigenvalues, rotations = eigenvalues.expand(K, d), rotations.expand(K, d, d)
            self.weights_ = torch.full((K,), 1.0 / K, dtype=data.X.dtype, device=data.X.device)
        self.centers_ = centers + data.shift
        self.rotations_ = rotations.clone()
        self.variances_ = eigenvalues.clamp_min(self.reg_covar).clone()
        self.curvatures_ = torch.zeros_like(self.centers_)

    # ------------------------------------------------------------------ out of core
    _supports_chunks = True

    def _initialize_chunks(self, data, generator: torch.Generator) -> None:
        """:meth:`_initialize` over chunks (``"kmeans"`` and ``"k-means++"`` initialisations)."""
        if self.algorithm != "full_em":
            raise NotImplementedError(
                "Out-of-core fitting supports algorithm='full_em' (both frame updates); em_opt's first phase "
                "would need a pass-structured flat EM. Fit in memory or use the distributed fit.")
        K, zero = self.n_components, torch.zeros_like(data.shift)
        moments, centers = initial_moments(data, K, self.init_params, generator)
        if self.init_covariance == "cluster":
            counts, centers, covariances = gaussian_parameters(moments, zero, self.reg_covar)
            eigenvalues, rotations = sorted_eigh(covariances)
            self.weights_ = counts / counts.sum()
        else:
            if self.init_params == "k-means++":
                centers = gaussian_parameters(moments, zero, 0.0)[1]
            eigenvalues, rotations = sorted_eigh(gaussian_parameters(data_moments(data), zero, self.reg_covar)[2])
            d = data.n_features
            eigenvalues, rotations = eigenvalues.expand(K, d), rotations.expand(K, d, d)
            self.weights_ = torch.full((K,), 1.0 / K, dtype=data.dtype, device=data.device)
        self.centers_ = centers + data.shift
        self.rotations_ = rotations.clone()
        self.variances_ = eigenvalues.clamp_min(self.reg_covar).clone()
        self.curvatures_ = torch.zeros_like(self.centers_)

    def _check_parameters(self, n_features: int) -> None:
        if self.frame_statistics != "auto" and self.frame_update != "profile":
            raise ValueError(
                f"frame_statistics={self.frame_statistics!r} applies to the profile frame update, but "
                f"frame_update={self.frame_update!r}. Set frame_update='profile' or frame_statistics='auto'.")
        if self.frame_statistics == "moments" and n_monomials(n_features) > MAX_MONOMIALS:
            raise ValueError(
                f"frame_statistics='moments' needs C(d+4, 4) = {n_monomials(n_features):,} moments per component "
                f"for d = {n_features} features (at most {MAX_MONOMIALS:,}, d ≤ 30). Use frame_statistics='auto' "
                "or 'samples', or reduce the features (e.g. sklearn.decomposition.PCA).")

    def _frame_search(self) -> str:
        return "lbfgs" if self.frame_statistics == "subsample" else "newton"

    def _uses_moments(self, n_samples: int, n_features: int) -> bool:
        """Whether ``fit``'s profile M-step runs on the moment statistics (see :data:`MOMENT_FIT_ELEMENTS`)."""
        width = n_monomials(n_features)
        if self.frame_update != "profile" or self.frame_statistics in ("samples", "subsample") or width > MAX_MONOMIALS:
            return False
        return self.frame_statistics == "moments" or n_samples * width <= MOMENT_FIT_ELEMENTS

    def _parameters_shifted(self, shift: torch.Tensor) -> CurvedParameters:
        return CurvedParameters(self.centers_ - shift, self.rotations_, self.variances_, self.curvatures_)

    def _set_parameters_shifted(self, params: CurvedParameters, shift: torch.Tensor) -> None:
        self.centers_ = params.centers + shift
        self.rotations_, self.variances_, self.curvatures_ = params.rotations, params.variances, params.curvatures

    def _moment_sums(self, data, resp: torch.Tensor) -> torch.Tensor:
        """The (K, C(d+4, 4)) raw moment sums of in-memory data under memberships ``resp``."""
        data.keep_monomials(MOMENT_FIT_ELEMENTS)
        return raw_moment_sums(_scaled_rows(data.X_shifted, data.scale, data.monomials), resp, data.monomials)

    def _moment_step(self, sums: torch.Tensor, shift: torch.Tensor, scale: float, empty: float,
                     match_axes: bool, frame_steps: int | None = None, search: bool = True) -> torch.Tensor | None:
        """The M-step from moment sums: weights (Eq. 4.5) and the profile frame, a, S.

        Returns the frame search's gain shares (None where ``search`` is False, see
        :func:`~torchcgmm.kernels.curved_em.moment_m_step`).
        """
        counts = sums[:, 0].to(self.weights_.dtype)
        floored = counts + component_floor(counts.dtype)
        params, gain_share = moment_m_step(
            sums, self._parameters_shifted(shift), reg_covar=self.reg_covar, variance_update=self.variance_update,
            empty_threshold=empty, match_axes=match_axes, scale=scale,
            frame_steps=self.frame_steps if frame_steps is None else frame_steps, search=search,
        )
        self.weights_ = floored / floored.sum()
        self._set_parameters_shifted(params, shift)
        return gain_share

    def _e_step(self, data, fuzziness):
        """Alg. 2's E-step, one code path for in-memory data (one chunk) and out-of-core chunks.

        On the moment statistics each chunk's memberships are folded into the raw moment sums, all
        the profile M-step needs (one pass per iteration); otherwise the M-step makes passes over
        the rows with :meth:`FitData.membership_passes` (the in-memory rows keep this E-step's
        memberships, chunks recompute them under its parameters). Alg. 3 (``"em_opt"``) fits in
        memory only and takes the generic step.
        """
        if self.algorithm != "full_em":
            return super()._e_step(data, fuzziness)
        moments = self._uses_moments(data.n_samples, data.n_features)
        if moments:
            data.keep_monomials(MOMENT_FIT_ELEMENTS)
        total, counts, sums, resp = 0.0, torch.zeros_like(self.weights_), None, None
        for chunk, resp, log_likelihood in self._chunk_memberships(data, fuzziness):
            total = total + log_likelihood
            counts += resp.sum(dim=0)
            if moments:  # one pass per iteration: the M-step needs nothing else
                chunk_sums = raw_moment_sums(_scaled_rows(chunk.X_shifted, data.scale, chunk.monomials), resp,
                                             chunk.monomials)
                sums = chunk_sums if sums is None else sums.add_(chunk_sums)

        def m_step(state):
            match_axes = not (state.fresh_start and state.iteration == 1)
            empty = EMPTY_FRACTION * data.total_weight
            search = self._searches_frames(state, match_axes)
            if moments:
                gain_share = self._moment_step(reduce_sum(sums), data.shift, data.scale, empty, match_axes,
                                               search=search)
                if search:  # the moment search screens the axis proposals in every search
                    state.axes_screened_at = state.frames_searched_at = state.iteration
                    state.screen_axes_next = False
                    state.frames_settled = gain_share is not None and bool((gain_share < MOMENT_SETTLED_SHARE).all())
                return
            # At extreme data scales the curved updates run in standard units (see SAFE_SCALES).
            unit = _working_unit(data.scale)
            membership_passes = data.membership_passes(resp, self, fuzziness, unit)
            params, gain_share = full_em_m_step(
                membership_passes, self._parameters_shifted(data.shift).in_units(unit),
                reg_covar=self.reg_covar / unit ** 2, variance_update=self.variance_update, monotone=self.monotone,
                empty_threshold=empty, match_axes=match_axes, frame_update=self.frame_update,
                frame_steps=self.frame_steps, frame_search=self._frame_search(),
                screen_axes=search and self._screens_axes(state, membership_passes), search=search,
            )
            if search:
                state.frames_searched_at = state.iteration
                state.frames_settled = gain_share is not None and bool((gain_share < 1.0).all())
            floored = reduce_sum(counts) + component_floor(counts.dtype)
            self.weights_ = floored / floored.sum()  # Eq. 4.5 (after the passes, which use this E-step's π)
            self._set_parameters_shifted(params.in_units(1.0 / unit), data.shift)

        return self._mean_log_likelihood(data, total), m_step

    def _finalize_chunks(self, data) -> None:
        sweep = passes(data, self, self._fuzziness())
        if n_monomials(data.n_features) <= MAX_MONOMIALS:
            sums = None
            for chunk in sweep:
                chunk_sums = raw_moment_sums(chunk.X_shifted / data.scale, chunk.resp)
                sums = chunk_sums if sums is None else sums.add_(chunk_sums)
            self._set_kept_statistics(data.shift, data.scale, sums)
            return
        moments = pass_moments(sweep)
        frame = curved_moments(sweep, moments, self.centers_ - data.shift, self.rotations_)
        self._set_kept_statistics(data.shift, data.scale, None, _standardised_frame(frame, data.scale), moments.counts)

    def _reference_shift(self) -> torch.Tensor:
        return self.weights_ @ self.centers_

    def _split_screen_coordinates(self, rows: torch.Tensor, weights: torch.Tensor, components: list) -> torch.Tensor:
        """Each partition in its component's unbent coordinates ``z = u + a u_1²`` (Eq. 3.6), in
        which a bent cluster that the component fits is Gaussian on every axis."""
        index = torch.as_tensor(components, device=self.centers_.device)
        centers, rotations, curvatures = (value[index].to(device=rows.device, dtype=rows.dtype)
                                          for value in (self.centers_, self.rotations_, self.curvatures_))
        local = (rows - centers[:, None]) @ rotations.mT  # (K', n, d): u = R (x - C)
        return bend(local.transpose(0, 1), curvatures).transpose(0, 1)

    def _estimate_weighted_log_prob(self, X: torch.Tensor, features=None, shift=None) -> torch.Tensor:
        log_prob = curved_log_prob(
            X, self.centers_, self.rotations_, self.variances_, self.curvatures_, features, shift
        )
        return log_prob.add_(self.weights_.log())

    def _phase(self, state: FitState) -> str:
        if self.algorithm == "full_em":
            return "curved"
        if state.phase == "main" and state.iteration > self.max_iter // 2:
            state.phase = "curved"
        return "flat" if state.phase == "main" else "curved"

    def _screens_axes(self, state: FitState, membership_passes) -> bool:
        """Whether this M-step's frame search screens the axis-swap proposals.

        On the samples, where the proposals are screened on a strided subsample
        (:func:`~torchcgmm.kernels.frame_statistics.subsamples_proposals`), the screen costs a
        pass over that subsample and, for what it finds, a second frame in the exact line search
        (docs/design_measurements.md, "The axis screen at intervals"): it runs in the first
        M-step of a run, every :data:`AXIS_SCREEN_INTERVAL`-th after it, and once more before the
        fit declares convergence (:meth:`_on_convergence`); it is asked only of the M-steps that
        search the frames (:meth:`_searches_frames`), and the screen asked for before convergence
        makes that M-step search. Everywhere else (moment statistics, a
        screen on all rows, the thesis update and L-BFGS, which have no proposals) every M-step.
        """
        screen = (self.frame_update != "profile" or self._frame_search() != "newton" or state.screen_axes_next
                  or state.axes_screened_at == 0 or state.iteration - state.axes_screened_at >= AXIS_SCREEN_INTERVAL
                  or not subsamples_proposals(membership_passes))
        if screen:
            state.axes_screened_at, state.screen_axes_next = state.iteration, False
        return screen

    def _searches_frames(self, state: FitState, match_axes: bool) -> bool:
        """Whether this M-step of the full EM (on the samples or the moments) searches the frames.

        It does unless the last search found every frame settled (no Newton step predicted to
        gain its frame's sampling noise, :func:`~torchcgmm.kernels.curved_em.frame_noise`) less
        than ``frame_search_interval`` M-steps ago; the M-steps in between keep the principal
        axes and solve the rest of each frame in closed form. The first M-step of a run searches,
        and so does the one after a convergence that an unsearched M-step reached
        (:meth:`_on_convergence`).
        """
        search = (not match_axes or not state.frames_settled or state.frames_searched_at == 0
                  or state.search_frames_next or state.screen_axes_next
                  or state.iteration - state.frames_searched_at >= self.frame_search_interval)
        if search:
            state.search_frames_next = False
        return search

    def _on_convergence(self, state: FitState) -> bool:
        if self.algorithm == "em_opt" and state.phase == "main":
            state.phase = "curved"  # Alg. 3: the flat EM converged, start the optimisation
            return False
        if state.frames_searched_at and state.iteration - state.frames_searched_at > 1:
            # The change that converged followed an M-step that kept the frames: search them once
            # more, and stop only if the fit still converges after it (that search also screens the
            # axis proposals, so that one M-step answers both checks).
            state.search_frames_next = state.screen_axes_next = True
            return False
        if state.axes_screened_at and state.iteration - state.axes_screened_at > 1:
            # The axis-swap proposals were last screened before the previous M-step: screen them
            # once more, and stop only if the fit still converges after it.
            state.screen_axes_next = True
            return False
        return True

    def _m_step(self, data: FitData, resp: torch.Tensor, state: FitState) -> None:
        """Alg. 3's M-steps (``algorithm="em_opt"``; Alg. 2's is in :meth:`_e_step`)."""
        params = self._parameters_shifted(data.shift)
        empty = EMPTY_FRACTION * data.total_weight
        if self._phase(state) == "flat":
            # Alg. 3, first phase: flat EM (Eqs. 4.5, 4.14–4.15), Σ_k = R_kᵀ S_k R_k.
            moments = weighted_moments(data.X_shifted, resp, data.features)
            counts, means, covariances = gaussian_parameters(moments, torch.zeros_like(data.shift), self.reg_covar)
            first = state.fresh_start and state.iteration == 1
            variances, rotations = continuous_rotations(covariances, self.rotations_, match=not first)
            new = CurvedParameters(means, rotations, variances, torch.zeros_like(means))
            params = freeze_components(moments.counts > empty, new, params)
            self.weights_ = counts / counts.sum()
            self._set_parameters_shifted(params, data.shift)
            return
        # Alg. 3's second phase: fit each component to its hard partition X_k (π kept from the first).
        _, hard = hard_memberships(resp, data.sample_weight)
        if self.frame_update == "profile" and self._uses_moments(*data.X.shape):
            weights = self.weights_
            match_axes = not (state.fresh_start and state.iteration == 1)
            self._moment_step(reduce_sum(self._moment_sums(data, hard)), data.shift, data.scale, empty, match_axes)
            self.weights_ = weights
            return
        # The curved updates take moments up to u_1⁴: at extreme data scales they run in the
        # standard units y = (x - c) / scale (an exact change of units for a curved Gaussian).
        unit = _working_unit(data.scale)
        X_shifted, features = data.in_standard_units() if unit != 1.0 else (data.X_shifted, data.features)
        params, reg_covar = params.in_units(unit), self.reg_covar / unit ** 2
        state.axes_screened_at = state.iteration  # Alg. 3's M-steps screen in every step
        if self.frame_update == "profile":
            params = full_em_m_step(
                Passes.of(X_shifted, hard, data.sample_weight, features), params,
                reg_covar=reg_covar, variance_update=self.variance_update, empty_threshold=empty,
                frame_update="profile", frame_steps=self.frame_steps, frame_search=self._frame_search(),
            ).params
        else:
            params = optimization_step(
                X_shifted, hard, params, features=features, reg_covar=reg_covar,
                variance_update=self.variance_update, empty_threshold=empty,
            )
        self._set_parameters_shifted(params.in_units(1.0 / unit), data.shift)

    def _finalize(self, data: FitData, weighted_log_prob: torch.Tensor) -> None:
        resp, _ = memberships(weighted_log_prob.clone(), self._fuzziness())
        resp = resp * data.sample_weight[:, None]
        if n_monomials(data.X.shape[1]) <= MAX_MONOMIALS:
            self._set_kept_statistics(data.shift, data.scale, reduce_sum(self._moment_sums(data, resp)))
        else:
            Y = data.X_shifted / data.scale
            moments = weighted_moments(Y, resp)
            frame = curved_moments(Passes.of(Y, resp), moments, (self.centers_ - data.shift) / data.scale, self.rotations_)
            self._set_kept_statistics(data.shift, data.scale, None, frame, moments.counts)
        data.monomials = None

    # ------------------------------------------------------------------ kept statistics
    # Every kept statistic is in the standardised units y = (x - statistics_shift_) / statistics_scale_
    # (an exact change of units for a curved Gaussian), so that no data scale overflows u⁴.

    def _statistics_units(self) -> tuple[torch.Tensor, float]:
        if not hasattr(self, "statistics_scale_"):  # a model saved before the units were kept
            return torch.zeros_like(self.centers_), 1.0
        return self.statistics_shift_.to(self.centers_.dtype), float(self.statistics_scale_)

    def _standardised(self, shift: torch.Tensor, scale: float) -> CurvedParameters:
        return CurvedParameters((self.centers_ - shift) / scale, self.rotations_, self.variances_ / scale ** 2,
                                self.curvatures_ * scale)

    def _set_standardised(self, params: CurvedParameters, shift: torch.Tensor, scale: float) -> None:
        self.centers_ = params.centers * scale + shift
        self.rotations_, self.variances_ = params.rotations, params.variances * scale ** 2
        self.curvatures_ = params.curvatures / scale

    def _set_kept_statistics(self, shift, scale, sums=None, frame=None, counts=None, since_search: float = 0.0) -> None:
        """Keep the moment sums (when there are) and Alg. 4's statistics, in standardised units.

        With ``sums`` Alg. 4's statistics follow from them (or from ``frame``, the same moments,
        where the caller has them); else from ``frame`` (CurvedMoments of the standardised data at
        the standardised frames) and ``counts``. ``since_search`` is the mass absorbed since the
        last frame search (``mass_since_frame_search_``).
        """
        if getattr(self, "statistics_shift_", None) is not shift:  # (a partial_fit call passes the kept ones)
            self.statistics_shift_ = shift.to(STATISTICS_DTYPE)
        if not (hasattr(self, "statistics_scale_") and self.statistics_scale_.device == shift.device
                and float(self.statistics_scale_) == float(scale)):
            self.statistics_scale_ = torch.tensor(float(scale), dtype=STATISTICS_DTYPE, device=shift.device)
        dtype = self.weights_.dtype
        if sums is not None:
            self.moment_sums_ = sums
            self.mass_since_frame_search_ = torch.tensor(float(since_search), dtype=STATISTICS_DTYPE, device=shift.device)
            if frame is None:
                standardised = self._standardised(shift, scale)
                frame = frame_moments(unpack_moments(sums, self.centers_.shape[1]), standardised.centers,
                                      standardised.rotations)
            counts = sums[:, 0]
        else:
            self._drop_moment_sums()
        curvatures = self.curvatures_ * scale  # standardised (as in _standardised)
        if isinstance(frame.mean, np.ndarray) and shift.device.type == "cpu":
            # The host's frame moments (one-sample partial_fit calls): the state in NumPy, in the
            # estimator's dtype (the same elementwise products as in torch), then viewed as tensors.
            host_dtype = torch.empty(0, dtype=dtype).numpy().dtype
            frame = type(frame)(*(np.asarray(value).astype(host_dtype, copy=False) for value in frame))
            state = state_from_moments(counts.numpy().astype(host_dtype), frame, curvatures.detach().numpy())
            self._set_state(IncrementalState(*(torch.from_numpy(value) for value in state)))
            return
        frame = type(frame)(*(torch.as_tensor(value, device=shift.device).to(dtype) for value in frame))
        self._set_state(state_from_moments(counts.to(dtype), frame, curvatures))

    def _drop_moment_sums(self) -> None:
        """Forget the kept moment sums and their search count (``partial_fit`` then uses Alg. 4)."""
        for name in ("moment_sums_", "mass_since_frame_search_"):
            if hasattr(self, name):
                delattr(self, name)

    def _set_state(self, state: IncrementalState) -> None:
        self.memberships_sum_, self.curved_covariances_ = state.memberships, state.covariances
        self.curvature_numerators_, self.curvature_denominators_ = state.numerators, state.denominators
        self.curved_means_ = state.means

    def _partial_fit(self, X: torch.Tensor, sample_weight: torch.Tensor) -> None:
        if self.incremental_update == "em":
            if hasattr(self, "moment_sums_"):
                if self._compares_whole_call(X, sample_weight):
                    self._partial_fit_better_of_two(X, sample_weight)
                else:
                    self._partial_fit_em(X, sample_weight)
                return
            warnings.warn(
                "CurvedGaussianMixture.partial_fit uses incremental_update='centered': "
                + (f"the moment statistics of d = {self.n_features_in_} features would hold C(d+4, 4) = "
                   f"{n_monomials(self.n_features_in_):,} numbers per component (more than {MAX_MONOMIALS:,})."
                   if n_monomials(self.n_features_in_) > MAX_MONOMIALS else
                   "the kept moment statistics were not updated by an earlier partial_fit with another "
                   "incremental_update (or the model was saved without them). Refit to use 'em' again."),
                UserWarning, stacklevel=user_stacklevel(),
            )
        shift, scale = self._statistics_units()
        state = IncrementalState(
            self.memberships_sum_, self.curved_covariances_, self.curvature_numerators_, self.curvature_denominators_,
            self.curved_means_,
        )
        standardised = self._standardised(shift, scale)
        weights, params = self.weights_, standardised
        Y = (X - shift) / scale
        fuzziness = self._fuzziness()
        for start in range(0, X.shape[0], self.batch_size):
            stop = start + self.batch_size
            weights, params, state = incremental_step(
                Y[start:stop], sample_weight[start:stop], weights, params, state, fuzziness=fuzziness,
                reg_covar=self.reg_covar / scale ** 2, variance_update=self.variance_update,
                centered=self.incremental_update == "centered",
            )
        self.weights_ = weights
        self._set_standardised(params, shift, scale)
        self._set_state(state)
        self._drop_moment_sums()  # no longer the statistics of what was absorbed

    def _compares_whole_call(self, X: torch.Tensor, sample_weight: torch.Tensor) -> bool:
        """Whether a ``partial_fit`` call absorbed sample by sample is also absorbed as one batch
        (:meth:`_partial_fit_better_of_two`): posterior memberships (the objective is the
        likelihood's), more than one sample of positive weight bringing at least
        :data:`FRAME_SEARCH_FRACTION` of the kept mass (less moves the frames by less than a search
        resolves, and both ways end alike; a stream of a few rows per call pays nothing for it),
        and the batch's monomial features within :data:`WHOLE_CALL_ELEMENTS`."""
        if not (self.batch_size == 1 and self._fuzziness() is None
                and X.shape[0] * n_monomials(X.shape[1]) <= WHOLE_CALL_ELEMENTS):
            return False
        positive = sample_weight > 0
        return (int(positive.sum()) > 1
                and float(sample_weight.sum()) >= FRAME_SEARCH_FRACTION * float(self.moment_sums_[:, 0].sum()))

    def _partial_fit_better_of_two(self, X: torch.Tensor, sample_weight: torch.Tensor) -> None:
        """Absorb the call sample by sample and as one batch, and keep the better on the
        incremental EM's objective.

        Both are rounds of the same incremental EM (Neal & Hinton, 1998): the history's memberships
        frozen in the kept moment sums, the call's rows' memberships refreshed. Arriving one by one,
        the rows can lead the rounds to another fixed point than all of them at once, better or
        worse depending on the data (docs/design_measurements.md, "The whole call as one batch").
        The objective is the same for both and is exact on what the call holds:
        :meth:`_incremental_objective`.
        """
        # partial_fit replaces the fitted tensors and never writes into them: a shallow copy of the
        # attributes is a snapshot (their identity also keeps FrameSumsCache valid).
        before = dict(self.__dict__)
        kept_before = self.moment_sums_
        self._partial_fit_em(X, sample_weight)
        sequential, sequential_objective = dict(self.__dict__), self._incremental_objective(kept_before, X, sample_weight)
        self.__dict__.clear()
        self.__dict__.update(before)
        self._partial_fit_em(X, sample_weight, batch_size=X.shape[0])
        one_batch_objective = self._incremental_objective(kept_before, X, sample_weight)
        # A tie keeps sample by sample (the default's absorption); a non-finite objective loses.
        if not (math.isfinite(one_batch_objective)
                and (one_batch_objective > sequential_objective or not math.isfinite(sequential_objective))):
            self.__dict__.clear()
            self.__dict__.update(sequential)

    def _incremental_objective(self, kept_before: torch.Tensor, X: torch.Tensor, sample_weight: torch.Tensor) -> float:
        """The incremental EM's objective at the current parameters, up to a constant: the
        history's expected complete log-likelihood under its kept memberships (Eq. 4.1, from the
        moment sums the call started with) plus the log-likelihood of the call's rows (their
        memberships the posteriors). Standardised units for the history: a constant shift."""
        shift, scale = self._statistics_units()
        standardised = CurvedParameters(*(value.to(STATISTICS_DTYPE) for value in self._standardised(shift, scale)))
        raw = unpack_moments(kept_before, X.shape[1])
        frame = frame_moments(raw, standardised.centers, standardised.rotations)
        history = expected_complete_log_likelihood(frame, raw.counts, standardised.curvatures, standardised.variances)
        history = history + raw.counts * self.weights_.to(STATISTICS_DTYPE).log()
        present = sample_weight > 0  # (an absent row far out would add 0 · -inf)
        rows = log_sum_exp(self._estimate_weighted_log_prob(X[present]), dim=1)
        return float(history.sum()) + float((sample_weight[present].to(rows.dtype) * rows).sum())

    def _partial_fit_em(self, X: torch.Tensor, sample_weight: torch.Tensor, batch_size: int | None = None) -> None:
        """Incremental EM on the kept moment sums (Neal & Hinton, 1998).

        For each batch: EM rounds with the history's statistics fixed, each round the batch's
        memberships under the current parameters added to the kept sums and the profile M-step
        (rotations included) run on the total; then the batch's sums join the kept ones.

        A batch of under :data:`FRAME_SEARCH_FRACTION` of the kept mass moves the optimal frames by
        as little: its rounds update ``a``, ``S`` and ``π`` in closed form at the current frames
        (an ECM step, :meth:`_fixed_frame_step`), on the frame moment sums of what is kept plus
        the batch's own, and the frame search runs once that much mass has arrived since the last
        one, counted across calls (``mass_since_frame_search_``), and at the end of a call that
        brought that much. At fixed frames a round is elementwise in the batch's local coordinates,
        computed once, and the kept moment sums, which are linear in the batches, take such
        batches at the next frame search in one pass, not one by one. The parameters of those
        rounds are written to the estimator before a search and at the end of the call.

        One sample a batch on the CPU runs those rounds in NumPy: the sample's local coordinates,
        memberships, frame moment sums and closed-form step, the raw moment sums it adds and the
        statistics the call ends with. Each is a handful of operations on ``(K, d)`` arrays, where
        torch's dispatch costs several times NumPy's (docs/design_measurements.md, "One sample per
        call on the host"); the products are the same.
        """
        batch_size = self.batch_size if batch_size is None else batch_size
        fuzziness = self._fuzziness()
        shift, scale = self._statistics_units()
        kept = self.moment_sums_
        kept_mass = mass_before_call = float(kept[:, 0].sum())
        pending = []  # (Y, memberships) of batches absorbed at fixed frames, not yet in `kept`
        at_frames = frames = None  # the frame moment sums of everything kept, at the frames `frames`
        coordinate_map = None  # the frames' LocalCoordinateMap
        host = X.device.type == "cpu" and batch_size == 1
        # Every row in the statistics' units at once (elementwise: the same values batch by batch);
        # on the host also as an ndarray view, with the sample weights.
        Y_all = ((X - shift) / scale).to(STATISTICS_DTYPE)
        Y_rows = Y_all.detach().numpy() if host else Y_all
        weight_rows = sample_weight.detach().numpy() if host else sample_weight

        def fix_frames(Y):
            """The batch's local coordinates at the current frames, and the kept sums there."""
            nonlocal kept, pending, at_frames, frames, coordinate_map
            if at_frames is None:
                kept, pending = _absorb(kept, pending), []
                cache = getattr(self, "_frame_sums_cache", None)
                if (cache is not None and cache.moment_sums is kept and cache.centers is self.centers_
                        and cache.rotations is self.rotations_ and cache.host == host):
                    frames, coordinate_map, at_frames = cache.frames, cache.coordinate_map, cache.at_frames
                    return mapped_local_coordinates(Y, coordinate_map)
                standardised = self._standardised(shift, scale)
                frames = (standardised.centers.to(STATISTICS_DTYPE), standardised.rotations.to(STATISTICS_DTYPE))
                coordinate_map = local_coordinate_map(*frames)
                at_frames = frame_moment_sums_from_raw(unpack_moments(kept, X.shape[1]), *frames)
                if host:
                    coordinate_map = LocalCoordinateMap(*(value.detach().numpy() for value in coordinate_map))
                    at_frames = FrameMomentSums(at_frames.packed.detach().numpy())
            return mapped_local_coordinates(Y, coordinate_map)

        local = None  # the standardised variances, curvatures and weights, while the frames stay fixed
        written = True  # whether the estimator's parameters are those of `local`

        def write_local():
            nonlocal written
            if not written:
                self._set_local_parameters(local, scale)
                written = True

        # The mass absorbed since the last frame search, across calls: a stream fed one sample per
        # call would otherwise search at the end of every call.
        since_search = float(self.mass_since_frame_search_) if hasattr(self, "mass_since_frame_search_") else 0.0
        ahead = None  # (start, Y, u, memberships) of the next batch, taken in the last E-step
        starts = range(0, X.shape[0], batch_size)
        # Every batch's mass in one transfer (not a host sync per batch), and no products with
        # unit weights (x · 1 = x): small batches are bound by the dispatch of each operation.
        if host:  # one sample a batch
            batch_masses, present = weight_rows.tolist(), (weight_rows > 0).tolist()
            unit_weights = bool((weight_rows == 1).all())
        else:
            batch_index = torch.arange(X.shape[0], device=sample_weight.device) // batch_size
            batch_masses = sample_weight.new_zeros(len(starts)).index_add_(0, batch_index, sample_weight).tolist()
            positive = (sample_weight > 0).to(sample_weight.dtype)
            present = positive.new_zeros(len(starts)).index_add_(0, batch_index, positive).tolist()
            unit_weights = bool((sample_weight == 1).all())
        for index, start in enumerate(starts):
            if not present[index]:
                continue  # a zero weight is an absent sample
            stop = start + batch_size
            batch, weights = X[start:stop], weight_rows[start:stop]
            batch_mass = batch_masses[index]
            since_search += batch_mass
            search = since_search >= FRAME_SEARCH_FRACTION * kept_mass
            kept_mass += batch_mass
            carried = ahead is not None and ahead[0] == start
            if search:
                write_local()
                since_search, u, Y = 0.0, None, Y_all[start:stop]
                kept, pending = _absorb(kept, pending), []
                monomials, order = monomial_features_any_order(Y)
            else:  # the local coordinates at the fixed frames
                Y = ahead[1] if carried else Y_rows[start:stop]
                u = ahead[2] if carried else fix_frames(Y)  # (a carried batch's frames have not moved since)
                local = local if local is not None else self._local_parameters(scale, host)
            resp = ahead[3] if carried else self._batch_memberships(batch, u, local, fuzziness)
            if search and isinstance(resp, np.ndarray):  # carried from the host's last E-step
                resp = torch.from_numpy(resp)
            if not unit_weights:
                resp = resp * (torch.as_tensor(weights) if search else weights)[:, None]
            # Small batches are bound by the dispatch of each operation: the E-step that checks
            # whether a round settled also gives the next batch's first memberships (the parameters
            # do not change between the two), in one call on both.
            following = starts[index + 1] if index + 1 < len(starts) and len(batch) <= LOOKAHEAD_ROWS else None
            for _ in range(INCREMENTAL_ROUNDS):
                ahead = None
                if search:
                    total = kept + raw_moment_sums(batch, resp, monomials, order=order)
                    self._moment_step(total, shift, scale, EMPTY_FRACTION * float(total[:, 0].sum()), True)
                    at_frames = local = None
                    updated = self._batch_memberships(batch, None, None, fuzziness)
                else:
                    total = at_frames + frame_moment_sums(u, resp)
                    # The total mass is the kept mass with this batch (no host sync for the sums' total).
                    local, written = self._fixed_frame_step(total, local, scale, EMPTY_FRACTION * kept_mass), False
                    if following is None:
                        updated = self._batch_memberships(batch, u, local, fuzziness)
                    else:
                        Y_next = Y_rows[following:following + batch_size]
                        u_next = mapped_local_coordinates(Y_next, coordinate_map)
                        stacked = np.concatenate([u, u_next]) if host else torch.cat([u, u_next])
                        both = self._batch_memberships(None, stacked, local, fuzziness)
                        updated, ahead = both[:len(batch)], (following, Y_next, u_next, both[len(batch):])
                if not unit_weights:
                    updated = updated * (torch.as_tensor(weights) if search else weights)[:, None]
                # The rounds stop once the batch's memberships settle (what they exist for); the
                # M-step itself keeps improving the whole objective, so no score settles.
                settled = float(abs(updated - resp).sum()) < MEMBERSHIP_TOL * batch_mass
                resp = updated
                if settled:
                    break
            if search:
                kept = kept + raw_moment_sums(batch, resp, monomials, order=order)
            else:  # the frames are those of `at_frames`: the batch joins them, and `kept` later
                at_frames = at_frames + frame_moment_sums(u, resp)
                pending.append((Y, resp))
        write_local()
        kept = _absorb(kept, pending)
        self._frame_sums_cache = None
        # A call that brings that much mass ends with a search (its model is the M-step's on all it
        # absorbed); smaller calls, a stream fed a few samples at a time, leave it to the call that
        # completes the fraction.
        threshold = FRAME_SEARCH_FRACTION * kept_mass
        if since_search >= threshold or (since_search > 0 and kept_mass - mass_before_call >= threshold):
            self._moment_step(kept, shift, scale, EMPTY_FRACTION * float(kept[:, 0].sum()), True)
            self._set_kept_statistics(shift, scale, kept)
        elif at_frames is None:  # no batch was absorbed at fixed frames (every one searched, or none had weight)
            self._set_kept_statistics(shift, scale, kept, since_search=since_search)
        else:  # the frames stayed: the sums there are those of everything kept, for Alg. 4's statistics and the next call
            self._set_kept_statistics(shift, scale, kept, frame=at_frames.normalised(), since_search=since_search)
            self._frame_sums_cache = FrameSumsCache(self.moment_sums_, self.centers_, self.rotations_, host, frames,
                                                    coordinate_map, at_frames)

    def _local_parameters(self, scale: float, host: bool = False) -> LocalParameters:
        """The variances, curvatures and weights in the kept statistics' standardised units and
        dtype (ndarrays with ``host``)."""
        if host:  # on views of the CPU tensors: the same quotients and products, without torch's dispatch
            weights, variances, curvatures = (value.detach().numpy().astype(np.float64)
                                              for value in (self.weights_, self.variances_, self.curvatures_))
            return LocalParameters(variances / scale ** 2, curvatures * scale, np.log(weights), weights)
        weights = self.weights_.to(STATISTICS_DTYPE)
        return LocalParameters(self.variances_.to(STATISTICS_DTYPE) / scale ** 2,
                               self.curvatures_.to(STATISTICS_DTYPE) * scale, weights.log(), weights)

    def _batch_memberships(self, batch: torch.Tensor | None, u: torch.Tensor | None, local, fuzziness) -> torch.Tensor:
        """A ``partial_fit`` batch's memberships: from its local coordinates ``u`` at fixed frames and
        the ``local`` parameters (standardised units, which shift every component's log-density by
        the same constant, so the memberships are the same), else from the samples. Host
        ndarrays ``u`` and ``local`` give an ndarray."""
        if u is None:
            return memberships(self._estimate_weighted_log_prob(batch), fuzziness, overwrite=True)[0]
        log_prob = curved_log_prob_local(u, local.variances, local.curvatures)
        if isinstance(log_prob, np.ndarray):
            return memberships(log_prob + local.log_weights, fuzziness)[0]
        return memberships(log_prob.add_(local.log_weights), fuzziness, overwrite=True)[0]

    def _fixed_frame_step(self, sums: FrameMomentSums, local: LocalParameters, scale: float,
                          empty: float) -> LocalParameters:
        """The M-step at the current frames from their frame moment sums (standardised units): π
        (Eq. 4.5), then ``a`` and ``S`` in closed form (:func:`~torchcgmm.kernels.curved_em.fixed_frame_update`).

        The frames ``(C_k, R_k)`` of the sums stay as they are; ``local`` is the current
        :meth:`_local_parameters`; returns the new ones, in its namespace. The estimator's own
        parameters are written by :meth:`_set_local_parameters`."""
        # A component that is empty, or whose update is not finite, keeps its parameters.
        counts, variances, curvatures = fixed_frame_update(sums, local.variances, local.curvatures, empty=empty,
                                                           reg_covar=self.reg_covar / scale ** 2,
                                                           variance_update=self.variance_update)
        host = isinstance(local.variances, np.ndarray)
        if host:  # (fixed_frame_update gives tensors viewing its ndarrays)
            counts, variances, curvatures = counts.numpy(), variances.numpy(), curvatures.numpy()
        floored = counts + component_floor(counts.dtype)
        weights = floored / floored.sum()
        return LocalParameters(variances, curvatures, np.log(weights) if host else weights.log(), weights)

    def _set_local_parameters(self, local: LocalParameters, scale: float) -> None:
        """Write :meth:`_fixed_frame_step`'s parameters to the estimator, in its units and dtype."""
        dtype = self.weights_.dtype
        values = (local.weights, local.variances * scale ** 2, local.curvatures / scale)
        if isinstance(local.weights, np.ndarray):
            values = tuple(torch.from_numpy(value) for value in values)
        self.weights_, self.variances_, self.curvatures_ = (value.to(dtype) for value in values)

    def _n_parameters(self) -> int:
        K, d = self.centers_.shape
        return int((K - 1) + K * d + K * d * (d + 1) // 2 + K * (d - 1))

    def _sample_components(self, labels: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        noise = self._standard_normal((labels.shape[0], self.centers_.shape[1]), generator)
        curved = noise * self.variances_[labels].sqrt()
        # Exact sampling through f⁻¹: z ~ N(0, S_k), x = f_k⁻¹(z) (f is volume preserving).
        return curved_map_inverse(curved, self.centers_[labels], self.rotations_[labels], self.curvatures_[labels])
