"""What the profile frame search (:func:`~torchcgmm.kernels.curved_em.search_frames`) evaluates.

The search needs, for candidate frames ``(R', C')`` of every component, the frame moments
``E[u]``, ``E[uuᵀ]``, ``E[u_1² u]`` and ``E[u_1⁴]`` of ``u = R'(x - C')`` (:class:`CurvedMoments`),
in three roles:

- ``local_model(centers, rotations, reg_covar)``: a function of candidate frames giving moments
  and a correction whose reduced profile objective has the exact value, gradient and Hessian at
  the current frames; the Newton step is taken on it.
- ``exact(centers, rotations, components=None)``: the exact moments at any frames (of some
  components only); the line search and the returned frame use them, so every accepted step is
  checked on the true objective.
- ``proposals(centers, rotations)``: moments for the axis-choice candidates (frames turned by
  90°), which only propose; the chosen one is checked with ``exact``.

Two sources provide them (see ``docs/concepts.md``, "Moment statistics" and "The frame search
on samples"):

- :class:`MomentFrameStatistics`: the raw moments up to order 4 (exact everywhere, no pass over
  the data; ``C(d+4, 4)`` numbers per component);
- :class:`SampleFrameStatistics`: passes over the samples. The local model comes from one pass
  (``E[u_1 uuᵀ]`` from one GEMM on the quadratic features, ``E[u_1³ u]``, ``E[u_1⁴]``) and a
  second-order term ``6 μ E[u_1² uuᵀ] + E[(λᵀu) uuᵀ]`` on an evenly strided subsample; the exact
  moments of ``S`` candidate frames come from one ``(S K, N)`` projection
  (:func:`~torchcgmm.kernels.em.sample_frame_moments`), the proposals from the subsample.

Every sum over samples goes through :func:`~torchcgmm._distributed.reduce_sum` (through
:func:`~torchcgmm.kernels.em.pass_moments` and the chunk loops below), so a distributed fit
evaluates the same objective on every rank.
"""

from __future__ import annotations

import weakref
from typing import Callable, NamedTuple

import torch

from .._distributed import reduce_sum, row_offset
from .blocks import block_buffer, row_dots, weighted_column_sums
from .em import (
    BLOCK_ELEMENTS,
    CurvedMoments,
    Moments,
    Passes,
    component_floor,
    data_columns,
    frame_sums,
    pass_moments,
    sample_frame_moments,
)
from .moments import RawMoments, frame_moments
from .quadratic import unpack_symmetric

#: Rows of the evenly strided subsample on which :class:`SampleFrameStatistics` evaluates the
#: axis-choice proposals (the chosen proposal is then checked on all samples).
PROPOSAL_SAMPLES = 8192

#: The subsample rows of in-memory data, per live data tensor (see :func:`strided_subsample`):
#: ``id -> (weak reference, (first, stride, has features), rows, features)``.
_KEPT_ROWS: dict = {}

FrameEvaluator = Callable[[torch.Tensor, torch.Tensor], CurvedMoments]
#: ``model(moved, turned) -> (moments, correction or None)``: see :func:`local_frame_moments`.
LocalModel = Callable[[torch.Tensor, torch.Tensor], tuple]


class LocalFrameStatistics(NamedTuple):
    """Moments in each component's current frame ``u = R(x - C)``, normalised by ``n_k + 10 ε``.

    Attributes
    ----------
    mean : (K, d)               E[u]
    second : (K, d, d)          E[uuᵀ]
    linear : (K, d, d)          E[u_1 uuᵀ]  (row 0 is E[u_1² u])
    cubed : (K, d)              E[u_1³ u]   (entry 0 is E[u_1⁴])
    curvature : (K, d, d)       6 μ E[u_1² uuᵀ] + E[(λᵀu) uuᵀ], with λ and μ the gradients of the
                                reduced objective in E[u_1² u] and E[u_1⁴] (the second-order term)
    """

    mean: torch.Tensor
    second: torch.Tensor
    linear: torch.Tensor
    cubed: torch.Tensor
    curvature: torch.Tensor


def _packed_moments(chunk, weights: torch.Tensor, rows: slice) -> torch.Tensor:
    """``[Σ w, Σ w x, Σ w x⊗x]`` of component-major weights (J, n) on rows of one chunk, packed (J, ·):
    upper triangles from the quadratic features when the chunk has them, full matrices otherwise."""
    if chunk.features is None:
        X = chunk.X_shifted[rows]
        scaled = (weights[:, :, None] * X[None]).transpose(0, 1).reshape(X.shape[0], -1)  # (n, J d)
        second = (scaled.T @ X).reshape(weights.shape[0], -1)
        return torch.cat([weights.sum(dim=1, keepdim=True), weights @ X, second], dim=1)
    return torch.cat([weights.sum(dim=1, keepdim=True), weights @ chunk.features[rows]], dim=1)


def _unpack_moments(packed: torch.Tensor, n_features: int) -> Moments:
    """:class:`Moments` from the sums of :func:`_packed_moments`."""
    second = packed[:, 1 + n_features:]
    if second.shape[1] == n_features * n_features:
        second = second.reshape(-1, n_features, n_features)
    else:
        second = unpack_symmetric(second, n_features)
    return Moments(packed[:, 0], packed[:, 1:1 + n_features], second)


def local_frame_statistics(passes: Passes, moments: Moments | None, centers: torch.Tensor, rotations: torch.Tensor,
                           reg_covar: float, subsample=None):
    """The statistics of :func:`local_frame_moments` at the current frames.

    One pass over the samples takes the weighted moments of ``r u_1`` (with those of ``r`` when
    ``moments`` is None: one GEMM on the quadratic features for both) and ``Σ r u_1³ x``,
    ``Σ r u_1³``, ``Σ r u_1⁴``; then λ and μ, the gradients of the reduced objective
    (:func:`~torchcgmm.kernels.curved_em.reduced_profile`) in ``E[u_1² u]`` and ``E[u_1⁴]``, are
    known, and the second-order term ``6 μ E[u_1² uuᵀ] + E[(λᵀu) uuᵀ]`` is taken on ``subsample``
    (all samples if None). Value and gradient of the local model are therefore exact on all
    samples; its Hessian is exact but for that term's sampling error (the line search checks
    every step on all samples).

    Parameters
    ----------
    passes : Passes
    moments : Moments or None
        ``pass_moments(passes)``; None to compute them in the same pass.
    centers : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    reg_covar : float
    subsample : callable, optional
        ``subsample(moments) -> (Passes, Moments)``: where the second-order term is estimated.

    Returns
    -------
    statistics : LocalFrameStatistics
    moments : Moments
    """
    from .curved_em import reduced_profile  # here, not at the top: curved_em imports this module

    n_components, n_features = centers.shape
    principal = rotations[:, 0, :]
    offsets = (principal * centers).sum(dim=1)
    stacked_total, cubed_sums = None, None
    # Rows in blocks of at most BLOCK_ELEMENTS (2K, rows) numbers: the temporaries stay small
    # enough to be reused from the heap rather than mapped afresh (page faults) on every pass.
    block = max(1, BLOCK_ELEMENTS // (2 * n_components))
    for chunk in passes:
        columns = data_columns(chunk)
        for start in range(0, chunk.X_shifted.shape[0], block):
            rows = slice(start, start + block)
            resp = chunk.resp[rows].T  # component-major (K, rows)
            n_rows = resp.shape[1]
            u1 = torch.mm(principal, chunk.X_shifted[rows].T, out=block_buffer(principal, n_components, n_rows, "u1"))
            u1.sub_(offsets[:, None])
            if moments is None:  # [r; r u_1] in one (2K, rows) buffer: one GEMM for both
                stacked = block_buffer(principal, 2 * n_components, n_rows, "stacked memberships")
                stacked[:n_components].copy_(resp)
                weights = torch.mul(resp, u1, out=stacked[n_components:])
            else:
                stacked = weights = torch.mul(resp, u1, out=block_buffer(principal, n_components, n_rows, "stacked memberships"))
            item = _packed_moments(chunk, stacked, rows)
            stacked_total = item if stacked_total is None else stacked_total.add_(item)
            u1_cubed = torch.mul(weights, u1, out=block_buffer(principal, n_components, n_rows, "u1 cubed")).mul_(u1)
            sums = torch.cat([weighted_column_sums(u1_cubed, columns[rows]), u1_cubed.sum(dim=1, keepdim=True),
                              row_dots(u1_cubed, u1)[:, None]], dim=1)
            cubed_sums = sums if cubed_sums is None else cubed_sums + sums
    stacked_total = _unpack_moments(reduce_sum(stacked_total), n_features)
    cubed_sums = reduce_sum(cubed_sums)
    if moments is None:
        moments = Moments(*(value[:n_components] for value in stacked_total))
        linear_moments = Moments(*(value[n_components:] for value in stacked_total))
    else:
        linear_moments = stacked_total
    counts = (moments.counts + component_floor(moments.counts.dtype))[:, None, None]
    frames = (centers[:, None], rotations[:, None])
    first, second = frame_sums(moments, *frames)
    mean, second = first[:, 0] / counts[..., 0], second[:, 0] / counts
    linear = frame_sums(linear_moments, *frames)[1][:, 0] / counts
    cubed = (rotations @ (cubed_sums[:, :n_features] - cubed_sums[:, n_features:n_features + 1] * centers)[..., None])[..., 0]
    cubed = cubed / counts[..., 0]
    cubed[:, 0] = cubed_sums[:, -1] / counts[:, 0, 0]  # E[u_1⁴], summed directly
    with torch.enable_grad():
        cubic = linear[:, 0, :].detach().clone().requires_grad_(True)
        quartic = cubed[:, 0].detach().clone().requires_grad_(True)
        value = reduced_profile(CurvedMoments(mean, second, cubic, quartic), reg_covar).value
        value = torch.where(torch.isfinite(value), value, torch.zeros_like(value))
        gradient, slope = torch.autograd.grad(value.sum(), (cubic, quartic))
    # λᵀu = (Rᵀλ)·(x - C): the second-order weights 6 μ u_1² + λᵀu, on the subsample.
    contraction_axes = (gradient[:, None, :] @ rotations)[:, 0]
    contraction_offsets = (contraction_axes * centers).sum(dim=1)
    sub_passes, sub_moments = (passes, moments) if subsample is None else subsample(moments)
    total = None
    for chunk in sub_passes:
        u1_squared = (principal @ chunk.X_shifted.T).sub_(offsets[:, None]).square_()
        along = (contraction_axes @ chunk.X_shifted.T).sub_(contraction_offsets[:, None])
        weights = chunk.resp.T * u1_squared.mul_(6.0 * slope[:, None]).add_(along)
        item = _packed_moments(chunk, weights, slice(None))
        total = item if total is None else total.add_(item)
    sub_counts = (sub_moments.counts + component_floor(sub_moments.counts.dtype))[:, None, None]
    curvature = frame_sums(_unpack_moments(reduce_sum(total), n_features), *frames)[1][:, 0] / sub_counts
    return LocalFrameStatistics(mean, second, linear, cubed, curvature), moments


def local_frame_moments(statistics: LocalFrameStatistics, shifts: torch.Tensor,
                        turns: torch.Tensor) -> tuple[CurvedMoments, torch.Tensor]:
    """Frame moments of frames near the current ones and a second-order correction (the Newton model).

    A candidate frame ``u' = G(u - τ)`` (``G`` a rotation, ``τ`` a shift, both in the current
    frame's coordinates) has ``u'_1 = u_1 + δ`` with ``δ = αᵀu - g_1ᵀτ`` and ``α = g_1 - e_1``
    (``g_1`` the first row of ``G``), so ``δ`` is first order in the step. ``E[u']`` and
    ``E[u'u'ᵀ]`` are exact; ``E[u_1'⁴] = E[u_1⁴] + 4E[u_1³δ] + 6E[u_1²δ²] + O(δ³)`` and
    ``E[u_1'² u']`` are returned without their terms ``6E[u_1²(αᵀu)²]`` and ``E[(αᵀu)² u]``,
    which are second order and enter the reduced objective ``f`` only through
    ``μ·6E[u_1²(αᵀu)²] + λᵀE[(αᵀu)² u] = αᵀ(6μE[u_1² uuᵀ] + E[(λᵀu) uuᵀ])α`` (λ, μ the gradients
    of ``f`` in those moments): that is the correction. ``f(moments) + correction`` therefore has
    ``f``'s value, gradient and Hessian at ``G = I, τ = 0``.

    Parameters
    ----------
    statistics : LocalFrameStatistics
    shifts : torch.Tensor of shape (K, S, d)
        τ of each candidate.
    turns : torch.Tensor of shape (K, S, d, d)
        G of each candidate.

    Returns
    -------
    moments : CurvedMoments
        With leading dimensions (K, S); exact at ``G = I, τ = 0``.
    correction : torch.Tensor of shape (K, S)
        To add to the reduced objective of ``moments``.
    """
    mean, second, linear, cubed, curvature = (value[:, None] for value in statistics)
    g1 = turns[..., 0, :]
    alpha = g1.clone()
    alpha[..., 0] -= 1.0
    c1 = (g1 * shifts).sum(dim=-1)  # (K, S)

    def form(matrix, left, right):
        return (left[..., None, :] @ matrix @ right[..., :, None])[..., 0, 0]

    cubic0, u1_cubed = linear[..., 0, :], linear[..., 0, 0]
    quartic = (cubed[..., 0] + 4 * ((alpha * cubed).sum(-1) - c1 * u1_cubed)
               + 6 * (-2 * c1 * (alpha * cubic0).sum(-1) + c1.square() * second[..., 0, 0]))
    first_cross = (linear @ alpha[..., None])[..., 0] - c1[..., None] * second[..., 0, :]  # E[u_1 δ u]
    second_cross = -2 * c1[..., None] * (second @ alpha[..., None])[..., 0] + c1.square()[..., None] * mean
    u1_delta = (alpha * second[..., 0, :]).sum(-1) - c1 * mean[..., 0]
    delta_squared = form(second, alpha, alpha) - 2 * c1 * (alpha * mean).sum(-1) + c1.square()
    new_u1_squared = second[..., 0, 0] + 2 * u1_delta + delta_squared
    weighted = cubic0 + 2 * first_cross + second_cross - new_u1_squared[..., None] * shifts
    moved_mean = mean - shifts
    outer = mean[..., :, None] * shifts[..., None, :]
    moved_second = second - outer - outer.mT + shifts[..., :, None] * shifts[..., None, :]
    moments = CurvedMoments((turns @ moved_mean[..., None])[..., 0], turns @ moved_second @ turns.mT,
                            (turns @ weighted[..., None])[..., 0], quartic)
    return moments, form(curvature, alpha, alpha)


#: Lengths (in units of the component's spreads) of the damped, Levenberg–Marquardt steps
#: ``-(|H| + λ I)⁻¹ g`` the frame search's line search tries beside the Newton step's fractions.
#: Where the reduced objective is far from quadratic over a Newton step (a strongly bent component,
#: whose objective is thousands of times steeper towards its bend than its spreads' units assume),
#: every fraction of that step can fall while a short step along the gradient gains: without these
#: the search stalled there, short of the optimum (docs/design_measurements.md, "Strong bends").
DAMPED_LENGTHS = (2.0 ** -4, 2.0 ** -6, 2.0 ** -8, 2.0 ** -10, 2.0 ** -12)


class MomentFrameStatistics:
    """Frame statistics from raw moments up to order 4: every role is :func:`frame_moments`."""

    #: Rounds of Newton-step fractions the line search evaluates (one batched call: cheap here).
    line_search_rounds = ((0.25, 0.5, 1.0),)

    #: Lengths of the damped steps the line search adds (in the spreads' units, see
    #: ``search_frames``; :data:`DAMPED_LENGTHS`), here in the last round's batched call.
    damped_lengths = DAMPED_LENGTHS
    damped_round = False

    #: The best of a round's fractions is kept.
    fractions_in_order = False

    #: Proposals are exact: any improvement is checked.
    proposal_margin = 0.0

    #: The local model is the exact objective: the proposals join the stencil's evaluation.
    exact_model = True

    #: The line search costs no pass: every step above rounding is checked, whatever its share
    #: of the frame's sampling noise.
    step_noise_share = 0.0

    def __init__(self, raw: RawMoments):
        self.raw = raw
        self.dtype = raw.counts.dtype

    @property
    def counts(self):
        """Each component's summed memberships."""
        return self.raw.counts

    @property
    def n_points(self):
        """The rows behind the counts: unknown to moment sums, so the memberships count as points."""
        return self.raw.counts.sum()

    def local_model(self, centers: torch.Tensor, rotations: torch.Tensor, reg_covar: float) -> LocalModel:
        def model(moved: torch.Tensor, turned: torch.Tensor):
            return frame_moments(self.raw, moved, turned), None

        return model

    def exact(self, centers: torch.Tensor, rotations: torch.Tensor, components: torch.Tensor | None = None) -> CurvedMoments:
        raw = self.raw if components is None else RawMoments(*(value[components] for value in self.raw))
        return frame_moments(raw, centers, rotations)

    def proposals(self, centers: torch.Tensor, rotations: torch.Tensor) -> CurvedMoments:
        return frame_moments(self.raw, centers, rotations)


class SampleFrameStatistics:
    """Frame statistics from passes over the samples (see the module docstring).

    Parameters
    ----------
    passes : Passes
    dtype : torch.dtype
        The data's.
    moments : Moments, optional
        ``pass_moments(passes)`` (computed when first needed if not given).
    proposal_samples : int
        Rows of the strided subsample for the axis-choice proposals.
    """

    #: How much a proposal must beat the current frame on the subsample (in the reduced objective,
    #: twice the nats per sample) to be checked on all samples: about the subsample's sampling
    #: error for a component of a few hundred of its rows, so that ties do not cost a pass.
    proposal_margin = 0.05

    #: Rounds of Newton-step fractions the line search evaluates: each round is a pass over the
    #: samples for the components that no earlier round improved. The local model is exact to
    #: second order, so the full step is the one usually kept; the two backtracking fractions
    #: share one pass (taken in order: ¼ counts only where ½ did not improve).
    line_search_rounds = ((1.0,), (0.5, 0.25))

    #: The damped steps (:data:`DAMPED_LENGTHS`) are a round of their own, the longest counted
    #: first: a pass only for the components whose Newton fractions all fell.
    damped_lengths = DAMPED_LENGTHS
    damped_round = True

    #: Within a round, a fraction counts only where the round's earlier fractions did not improve
    #: the objective: the same steps as one round per fraction, in fewer passes.
    fractions_in_order = True

    #: The local model is exact to second order only: proposals are evaluated on their own.
    exact_model = False

    #: A step predicted to gain less than this share of its frame's sampling noise (``d/2`` nats,
    #: :func:`~torchcgmm.kernels.curved_em.frame_noise`) is not worth the line search's pass
    #: (docs/design_measurements.md, "Frame steps within the noise").
    step_noise_share = 0.1

    def __init__(self, passes: Passes, dtype: torch.dtype, moments: Moments | None = None,
                 proposal_samples: int = PROPOSAL_SAMPLES):
        self.passes = passes
        self.dtype = dtype
        self._moments = moments
        self.proposal_samples = proposal_samples
        self._proposal_statistics = None

    @property
    def moments(self) -> Moments:
        """The memberships' weighted moments (one pass, unless a local model already took them)."""
        if self._moments is None:
            self._moments = pass_moments(self.passes)
        return self._moments

    @property
    def counts(self) -> torch.Tensor:
        """Each component's summed memberships (times sample weights), over all ranks."""
        return self.moments.counts

    @property
    def n_points(self) -> int:
        """The rows the counts are summed over: all ranks' rows in a distributed fit, in memory or
        over chunks (the counts are all-reduced)."""
        return row_offset(self.passes.n_samples, None)[1]


    def local_model(self, centers: torch.Tensor, rotations: torch.Tensor, reg_covar: float) -> LocalModel:
        statistics, self._moments = local_frame_statistics(self.passes, self._moments, centers, rotations, reg_covar,
                                                           self._subsample)

        def model(moved: torch.Tensor, turned: torch.Tensor):
            shifts = (rotations[:, None] @ (moved - centers[:, None])[..., None])[..., 0]
            return local_frame_moments(statistics, shifts, turned @ rotations[:, None].mT)

        return model

    def exact(self, centers: torch.Tensor, rotations: torch.Tensor, components: torch.Tensor | None = None) -> CurvedMoments:
        single = centers.dim() == 2
        if single:
            centers, rotations = centers[:, None], rotations[:, None]
        passes, moments = self.passes, self.moments
        if components is not None:  # those components' memberships only
            source = passes
            passes = Passes(lambda: (chunk._replace(resp=chunk.resp.T[components].T) for chunk in source),
                            source.n_samples, source.in_memory)
            moments = Moments(*(value[components] for value in moments))
        frames = sample_frame_moments(passes, moments, centers, rotations)
        return CurvedMoments(*(value[:, 0] for value in frames)) if single else frames

    def _subsample(self, moments: Moments | None = None) -> tuple[Passes, Moments]:
        if moments is not None and self._moments is None:
            self._moments = moments
        if self._proposal_statistics is None:
            self._proposal_statistics = strided_subsample(self.passes, self.moments, self.proposal_samples)
        return self._proposal_statistics

    def proposals(self, centers: torch.Tensor, rotations: torch.Tensor) -> CurvedMoments:
        return sample_frame_moments(*self._subsample(), centers, rotations)


def subsamples_proposals(passes: Passes, max_samples: int = PROPOSAL_SAMPLES) -> bool:
    """Whether :class:`SampleFrameStatistics` screens the axis-swap proposals on a strict
    subsample of these passes' rows (more than ``max_samples`` rows, over all ranks in memory)."""
    n_total = row_offset(passes.n_samples, None)[1] if passes.in_memory else passes.n_samples
    return n_total > max_samples


def strided_subsample(passes: Passes, moments: Moments, max_samples: int) -> tuple[Passes, Moments]:
    """Every stride-th row of the data, at most ``max_samples``, as one chunk, and its moments.

    In memory the stride runs over the union of the ranks' rows (as in a distributed fit); over
    chunks, over this process's rows. Chunks are read once and only the kept rows are held.
    """
    if passes.in_memory:
        offset, n_total = row_offset(passes.n_samples, None)
    else:
        offset, n_total = 0, passes.n_samples
    if n_total <= max_samples:
        return passes, moments
    stride = -(-n_total // max_samples)
    if passes.in_memory:
        # The kept rows of in-memory data are the same in every M-step of a fit: keep them (with
        # their features) for as long as the data tensor lives; only the memberships change.
        chunk = next(iter(passes))
        first = (-offset) % stride
        key = (first, stride, chunk.features is not None)
        kept = _KEPT_ROWS.get(id(chunk.X_shifted))
        if kept is None or kept[0]() is not chunk.X_shifted or kept[1] != key:
            features = None if chunk.features is None else chunk.features[first::stride].T.contiguous().T
            identity = id(chunk.X_shifted)
            kept = (weakref.ref(chunk.X_shifted, lambda _: _KEPT_ROWS.pop(identity, None)), key,
                    chunk.X_shifted[first::stride].contiguous(), features)
            _KEPT_ROWS[identity] = kept
        subsample = Passes.of(kept[2], chunk.resp[first::stride].T.contiguous().T, None, kept[3])
        return subsample, pass_moments(subsample)
    rows, memberships = [], []
    features = []
    for chunk in passes:
        first = (-offset) % stride  # the chunk's first row whose global index is a multiple of the stride
        rows.append(chunk.X_shifted[first::stride])
        memberships.append(chunk.resp[first::stride])
        features.append(None if chunk.features is None else chunk.features[first::stride])
        offset += chunk.X_shifted.shape[0]
    # Memberships and features component- and feature-major, like the full data's.
    kept_features = None if any(f is None for f in features) else torch.cat([f.T for f in features], dim=1).T
    subsample = Passes.of(torch.cat(rows), torch.cat([r.T for r in memberships], dim=1).T, None, kept_features)
    return subsample, pass_moments(subsample)
