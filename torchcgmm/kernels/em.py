"""Sufficient statistics and M-step formulas (thesis Eqs. 3.9–3.26, 4.5–4.15, 4.20–4.26).

Everything a mixture's M-step needs comes from a few weighted moments that are computed in one
pass over the data (``update``) and turned into parameters by closed forms (``compute``):

- ``weighted_moments``: ``n_k = Σ r``, ``Σ r (x - c)``, ``Σ r (x - c)(x - c)ᵀ`` about a common
  shift ``c`` (one GEMM for all components; the shift keeps the algebra well conditioned);
- ``curved_moments``: in a component frame ``u = R(x - C)``, the moments ``E[u]``, ``E[uuᵀ]``,
  ``E[u_1² u]`` and ``E[u_1⁴]`` that the curved updates of Eqs. 4.8–4.13 need. The first two are
  algebra on ``weighted_moments``; the last two need one ``(N, K)`` projection and one GEMM.

Because ``z = A(u) = u + a u_1²`` is polynomial in ``u``, ``E[z] = E[u] + a E[u_1²]`` and
``E[zzᵀ] = E[uuᵀ] + a E[u_1²u]ᵀ + E[u_1²u] aᵀ + E[u_1⁴] aaᵀ``: the curved centre (4.8), the
curved-space covariance (4.9), the variances (4.10) and the curvatures (4.13) follow without
forming any ``(N, K, d)`` tensor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from .._distributed import active, reduce_sum
from .._distributed import local as _local
from ._namespace import clip_min, is_numpy, namespace, to_numpy
from .blocks import block_buffer, row_dots, weighted_column_sums
from .linalg import continuous_rotations, sorted_eigh
from .quadratic import unpack_symmetric


def component_floor(dtype) -> float:
    """The ``10 ε`` that scikit-learn adds to every ``n_k`` so that an empty component divides by
    a tiny number instead of zero (``dtype``: a torch or a NumPy dtype)."""
    return 10.0 * (np.finfo(dtype) if isinstance(dtype, np.dtype) else torch.finfo(dtype)).eps


class Moments(NamedTuple):
    """Weighted moments about a common shift ``c``.

    Attributes
    ----------
    counts : (K,)       Σ_i r_ik
    first : (K, d)      Σ_i r_ik (x_i - c)
    second : (K, d, d)  Σ_i r_ik (x_i - c)(x_i - c)ᵀ
    """

    counts: torch.Tensor
    first: torch.Tensor
    second: torch.Tensor


def weighted_moments(X_shifted: torch.Tensor, resp: torch.Tensor, features: torch.Tensor | None = None) -> Moments:
    """Zeroth, first and second weighted moments of every component (the E-step statistics).

    Parameters
    ----------
    X_shifted : torch.Tensor of shape (N, d)
        The data minus a common shift ``c`` (e.g. the data mean).
    resp : torch.Tensor of shape (N, K)
        Memberships times sample weights.
    features : torch.Tensor of shape (N, d + d(d+1)/2), optional
        ``quadratic_features(X_shifted)``: then all moments come from one GEMM ``respᵀ T(X)``;
        otherwise from an ``(N, K d)`` product.

    Returns
    -------
    Moments
    """
    n_samples, n_features = X_shifted.shape
    n_components = resp.shape[1]
    counts = resp.sum(dim=0)
    if features is not None:
        statistics = resp.T @ features
        if active() is not None:  # one all-reduce for every statistic
            packed = reduce_sum(torch.cat([counts[:, None], statistics], dim=1))
            counts, statistics = packed[:, 0], packed[:, 1:]
        first = statistics[:, :n_features]
        second = unpack_symmetric(statistics[:, n_features:], n_features)
        return Moments(counts, first, second)
    first = resp.T @ X_shifted
    weighted = (resp[:, :, None] * X_shifted[:, None, :]).reshape(n_samples, n_components * n_features)
    second = (weighted.T @ X_shifted).reshape(n_components, n_features, n_features)
    if active() is not None:
        packed = reduce_sum(torch.cat([counts[:, None], first, second.reshape(n_components, -1)], dim=1))
        counts, first = packed[:, 0], packed[:, 1:1 + n_features]
        second = packed[:, 1 + n_features:].reshape(n_components, n_features, n_features)
    return Moments(counts, first, second)


def scatter_about(moments: Moments, points: torch.Tensor) -> torch.Tensor:
    """``Σ_i r_ik (x_i - p_k)(x_i - p_k)ᵀ`` for points ``p_k`` given relative to the shift.

    Parameters
    ----------
    moments : Moments
    points : torch.Tensor of shape (K, d)
        ``p_k - c``.

    Returns
    -------
    torch.Tensor of shape (K, d, d)
    """
    cross = moments.first[:, :, None] * points[:, None, :]
    outer = points[:, :, None] * points[:, None, :]
    return moments.second - cross - cross.mT + moments.counts[:, None, None] * outer


def gaussian_parameters(moments: Moments, shift: torch.Tensor, reg_covar: float, covariance_type: str = "full"):
    """Means and covariances of the flat M-step (Eqs. 4.14–4.15), scikit-learn's estimators.

    Parameters
    ----------
    moments : Moments
        About ``shift``.
    shift : torch.Tensor of shape (d,)
    reg_covar : float
        Added to the diagonal of each covariance.
    covariance_type : {"full", "tied", "diag", "spherical"}
        scikit-learn's estimators: ``"tied"`` pools every component's scatter,
        ``Σ = Σ_k S_k / Σ_k n_k + reg I``; ``"spherical"`` is the mean of the ``"diag"`` variances.

    Returns
    -------
    counts : torch.Tensor of shape (K,)
        ``n_k + 10 ε``.
    means : torch.Tensor of shape (K, d)
    covariances : torch.Tensor of shape (K, d, d) "full", (d, d) "tied", (K, d) "diag", (K,) "spherical"
    """
    counts = moments.counts + component_floor(moments.counts.dtype)
    means_shifted = moments.first / counts[:, None]
    scatter = scatter_about(moments, means_shifted)
    if covariance_type in ("diag", "spherical"):
        covariances = torch.diagonal(scatter, dim1=-2, dim2=-1) / counts[:, None] + reg_covar
        if covariance_type == "spherical":
            covariances = covariances.mean(dim=1)
    elif covariance_type == "tied":
        covariances = scatter.sum(dim=0) / counts.sum()
        covariances = covariances + reg_covar * torch.eye(
            covariances.shape[-1], dtype=covariances.dtype, device=covariances.device
        )
    else:
        covariances = scatter / counts[:, None, None]
        covariances = covariances + reg_covar * torch.eye(
            covariances.shape[-1], dtype=covariances.dtype, device=covariances.device
        )
    return counts, means_shifted + shift, covariances


class CurvedMoments(NamedTuple):
    """Moments of ``u = R(x - C)`` in each component frame, normalised by ``n_k + 10 ε``.

    Attributes
    ----------
    mean : (K, d)           E[u]
    second : (K, d, d)      E[u uᵀ]
    cubic : (K, d)          E[u_1² u]
    quartic : (K,)          E[u_1⁴]
    """

    mean: torch.Tensor
    second: torch.Tensor
    cubic: torch.Tensor
    quartic: torch.Tensor


def curved_moments(
    passes: "Passes",
    moments: Moments,
    centers_shifted: torch.Tensor,
    rotations: torch.Tensor,
    need_higher: bool = True,
) -> CurvedMoments:
    """Frame moments for the curved updates (Eqs. 4.8–4.13) at one frame per component.

    Parameters
    ----------
    passes : Passes
        The data (about the shift) with memberships: ``Passes.of(X_shifted, resp)`` in memory.
    moments : Moments
        ``pass_moments(passes)``.
    centers_shifted : torch.Tensor of shape (K, d)
        ``C_k - c``.
    rotations : torch.Tensor of shape (K, d, d)
    need_higher : bool
        Compute ``E[u_1² u]`` and ``E[u_1⁴]`` (one ``(K, N)`` projection and one GEMM per pass);
        when False they are returned as zeros and no pass over the data is made.

    Returns
    -------
    CurvedMoments
    """
    if not need_higher:
        counts = (moments.counts + component_floor(moments.counts.dtype))[:, None]
        first, second = frame_sums(moments, centers_shifted[:, None], rotations[:, None])
        mean = first[:, 0] / counts
        zeros = torch.zeros_like(mean)
        return CurvedMoments(mean, second[:, 0] / counts[..., None], zeros, zeros[:, 0])
    frames = sample_frame_moments(passes, moments, centers_shifted[:, None], rotations[:, None])
    return CurvedMoments(*(value[:, 0] for value in frames))


@dataclass(frozen=True)
class FrameMomentSums:
    """Membership-weighted sums in each component's frame ``u = R_k(y - C_k)`` (not normalised:
    the sums of two batches at the same frames add).

    Held packed, as the sums of the outer products of ``v = (1, u, u_1²)``: one ``(K, d+2, d+2)``
    tensor, so that adding two batches' sums, or normalising them, is one operation (``partial_fit``
    takes them once or twice per sample, where the dispatch of each operation is the cost). The
    named sums are views of it.

    Attributes
    ----------
    packed : (K, d + 2, d + 2)  Σ r v vᵀ
    counts : (K,)               Σ r
    mean : (K, d)               Σ r u
    second : (K, d, d)          Σ r uuᵀ
    cubic : (K, d)              Σ r u_1² u
    quartic : (K,)              Σ r u_1⁴
    """

    packed: torch.Tensor

    @classmethod
    def of(cls, counts, mean, second, cubic, quartic) -> "FrameMomentSums":
        """The packed sums from the named ones."""
        n_features = mean.shape[-1]
        packed = second.new_zeros(second.shape[0], n_features + 2, n_features + 2)
        packed[:, 0, 0] = counts
        packed[:, 0, 1:-1] = packed[:, 1:-1, 0] = mean
        packed[:, 1:-1, 1:-1] = second
        packed[:, 0, -1] = packed[:, -1, 0] = second[:, 0, 0]  # Σ r u_1²
        packed[:, -1, 1:-1] = packed[:, 1:-1, -1] = cubic
        packed[:, -1, -1] = quartic
        return cls(packed)

    @property
    def counts(self) -> torch.Tensor:
        return self.packed[:, 0, 0]

    @property
    def mean(self) -> torch.Tensor:
        return self.packed[:, 0, 1:-1]

    @property
    def second(self) -> torch.Tensor:
        return self.packed[:, 1:-1, 1:-1]

    @property
    def cubic(self) -> torch.Tensor:
        return self.packed[:, -1, 1:-1]

    @property
    def quartic(self) -> torch.Tensor:
        return self.packed[:, -1, -1]

    def __iter__(self):
        return iter((self.counts, self.mean, self.second, self.cubic, self.quartic))

    def __add__(self, other: "FrameMomentSums") -> "FrameMomentSums":
        return FrameMomentSums(self.packed + other.packed)

    def normalised(self) -> CurvedMoments:
        """The moments ``E[·]`` (Eqs. 4.8–4.13), divided by ``n_k + 10 ε`` as everywhere else."""
        counts = self.counts
        moments = self.packed / (counts + component_floor(counts.dtype))[:, None, None]
        return CurvedMoments(moments[:, 0, 1:-1], moments[:, 1:-1, 1:-1], moments[:, -1, 1:-1], moments[:, -1, -1])


def frame_moment_sums(u: torch.Tensor, resp: torch.Tensor) -> FrameMomentSums:
    """The sums behind Eqs. 4.8–4.13 at one fixed frame per component, taken on samples.

    :func:`~torchcgmm.kernels.moments.frame_moments` gives the same moments, normalised, from
    raw moment sums.

    Parameters
    ----------
    u : torch.Tensor or ndarray of shape (n, K, d)
        The samples' local coordinates ``u = R_k(y - C_k)``
        (:func:`~torchcgmm.kernels.curved.local_coordinates`).
    resp : torch.Tensor or ndarray of shape (n, K)
        Memberships times sample weights.

    Returns
    -------
    FrameMomentSums
        In the namespace of ``u``: for one sample, NumPy's are the same bits as torch's (an outer
        product), and ``partial_fit`` takes them on the host (see
        :func:`~torchcgmm.kernels.curved_em.fixed_frame_update`).
    """
    if is_numpy(u):
        with np.errstate(all="ignore"):  # an overflow is the callers' to handle, as with tensors (no warning)
            return _frame_moment_sums(u, resp, np)
    return _frame_moment_sums(u, resp, torch)


def _frame_moment_sums(u, resp, xp) -> FrameMomentSums:
    first = u[..., :1]
    lifted = xp.concatenate([xp.ones_like(first), u, first * first], axis=-1)  # v = (1, u, u_1²): (n, K, d+2)
    weighted = lifted * resp[..., None]
    if u.shape[0] == 1:  # one sample: the outer product itself
        return FrameMomentSums(weighted[0, :, :, None] * lifted[0, :, None, :])
    return FrameMomentSums(weighted.transpose(1, 2, 0) @ lifted.transpose(1, 0, 2) if xp is np
                           else torch.bmm(weighted.permute(1, 2, 0), lifted.transpose(0, 1)))


class Chunk(NamedTuple):
    """One pass item: data, memberships (times sample weights), weights and optional features."""

    X_shifted: torch.Tensor
    resp: torch.Tensor
    sample_weight: torch.Tensor | None = None
    features: torch.Tensor | None = None


class Passes:
    """A re-iterable over :class:`Chunk`: the whole data set in memory (one chunk), or chunks read and
    given memberships afresh on every pass (out-of-core fitting). ``n_samples`` is this process's
    total; ``in_memory`` says whether the passes are the one chunk of :meth:`of`."""

    def __init__(self, make_iterator, n_samples: int, in_memory: bool = False):
        self._make_iterator = make_iterator
        self.n_samples = n_samples
        self.in_memory = in_memory

    @classmethod
    def of(cls, X_shifted, resp, sample_weight=None, features=None) -> "Passes":
        chunk = Chunk(X_shifted, resp, sample_weight, features)
        return cls(lambda: iter((chunk,)), X_shifted.shape[0], in_memory=True)

    def __iter__(self):
        return self._make_iterator()


def pass_moments(passes: Passes, hard: bool = False):
    """:func:`weighted_moments` summed over the passes' chunks; with ``hard=True`` also the moments
    of the hard partition (one GEMM on the stacked memberships per chunk) and its point counts.

    Returns
    -------
    Moments, or (soft Moments, hard Moments, n_points (K,)) with ``hard=True``
    """
    total = None
    for chunk in passes:
        if hard:
            n_components = chunk.resp.shape[1]
            stacked = chunk.resp.new_zeros(2 * n_components, chunk.resp.shape[0])
            stacked[:n_components].copy_(chunk.resp.T)
            labels = chunk.resp.max(dim=1).indices
            stacked[n_components:].scatter_(0, labels[None, :], chunk.sample_weight[None, :].to(chunk.resp.dtype))
            with _local():
                both = weighted_moments(chunk.X_shifted, stacked.T, chunk.features)
            points = torch.bincount(labels[chunk.sample_weight > 0], minlength=n_components)
            item = (*both, points)
        else:
            with _local():
                item = tuple(weighted_moments(chunk.X_shifted, chunk.resp, chunk.features))
        total = item if total is None else tuple(a + b for a, b in zip(total, item))
    if active() is not None:  # in-memory data on a rank: all-reduce the per-rank totals
        total = tuple(reduce_sum(t) for t in total)
    if not hard:
        return Moments(*total)
    counts, first, second, points = total
    n_components = points.shape[0]
    soft = Moments(counts[:n_components], first[:n_components], second[:n_components])
    hard_moments = Moments(counts[n_components:], first[n_components:], second[n_components:])
    return soft, hard_moments, points


def curved_center(frame: CurvedMoments, centers: torch.Tensor, rotations: torch.Tensor, curvatures: torch.Tensor):
    """Centre update ``C := f⁻¹(E_r[f(x)])`` (Eqs. 3.10–3.11, 4.8, 4.23).

    Parameters
    ----------
    frame : CurvedMoments
        At the current ``(R, C)``.
    centers : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)
    curvatures : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (K, d)
    """
    curved_mean = frame.mean + curvatures * frame.second[:, :1, 0]
    local = curved_mean - curvatures * curved_mean[:, :1].square()
    return torch.einsum("ki,kij->kj", local, rotations) + centers


def curved_space_covariance(frame: CurvedMoments, curvatures: torch.Tensor) -> torch.Tensor:
    """``Σ_CS = E_r[f(x) f(x)ᵀ]`` (Eqs. 3.17, 4.9, 4.24).

    Parameters
    ----------
    frame : CurvedMoments
    curvatures : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (K, d, d)
    """
    cross = curvatures[:, :, None] * frame.cubic[:, None, :]
    outer = curvatures[:, :, None] * curvatures[:, None, :]
    return frame.second + cross + cross.mT + frame.quartic[:, None, None] * outer


def curved_variances(
    frame: CurvedMoments, curvatures: torch.Tensor, reg_covar: float, variance_update: str = "diagonal"
) -> torch.Tensor:
    """Variances ``s_k`` from the curved-space covariance (Eqs. 3.18, 4.10, 4.25).

    Parameters
    ----------
    frame : CurvedMoments
    curvatures : torch.Tensor of shape (K, d)
    reg_covar : float
        Added to every variance.
    variance_update : {"diagonal", "eigen"}
        ``"diagonal"``: ``diag(Σ_CS)``, the maximum-likelihood diagonal S given f (docs/concepts.md, "Estimation");
        ``"eigen"``: the eigenvalues of ``Σ_CS``, largest first (the thesis).

    Returns
    -------
    torch.Tensor of shape (K, d)
    """
    if variance_update != "eigen":
        # The diagonal of curved_space_covariance alone, term by term in its order (the same bits).
        product = curvatures * frame.cubic
        variances = ((namespace(product).linalg.diagonal(frame.second) + product) + product
                     + frame.quartic[:, None] * (curvatures * curvatures))
        return clip_min(variances, 0.0) + reg_covar
    covariance = curved_space_covariance(frame, curvatures)
    variances = sorted_eigh(torch.from_numpy(covariance) if is_numpy(covariance) else covariance)[0]
    variances = to_numpy(variances) if is_numpy(covariance) else variances
    return clip_min(variances, 0.0) + reg_covar


#: Largest bend of a component, in units of its spread along the principal axis: ``|a_j| σ_1 ≤ MAX_BEND``
#: with ``σ_1² = E[u_1²] + reg_covar``, the spread its density and samples have along that axis. It
#: bounds the 0/0 of components holding a few points (whose unbounded estimate reaches 1e14–1e17)
#: or one point repeated (``E[u_1²]`` at rounding level, where the regularised spread is what the
#: samples have), and the folds of a parabola bent along a thin axis, while admitting the strongest
#: bends of the thesis's synthetic sets (``a σ_1`` up to 2.4).
MAX_BEND = 3.0


def curved_curvatures(frame: CurvedMoments, previous: torch.Tensor, *, reg_covar: float,
                      max_bend: float = MAX_BEND) -> torch.Tensor:
    """Curvatures ``a_kt = -E_r[u_1² u_{t+1}] / E_r[u_1⁴]`` (Eqs. 3.26, 4.13, 4.26), bounded.

    Exact maximiser of the EM objective in ``a`` for fixed ``(R, C)``, whatever ``S``, clipped to
    ``|a_j| ≤ max_bend / σ_1`` (``σ_1² = E[u_1²] + reg_covar``, see :data:`MAX_BEND`; the objective
    is unimodal in each ``a_j``, so the clipped value is the constrained maximiser). Where ``E[u_1⁴]``
    vanishes (an emptied component: the thesis's 0/0) the previous curvature is kept.

    Parameters
    ----------
    frame : CurvedMoments
    previous : torch.Tensor of shape (K, d)
    reg_covar : float
        The variances' regularisation, part of the spread ``σ_1`` the bound is in units of.
    max_bend : float
        The bound on ``|a_j| σ_1``; ``math.inf`` disables it.

    Returns
    -------
    torch.Tensor of shape (K, d)
        Column 0 is zero.
    """
    xp = namespace(frame.quartic)
    tiny = xp.finfo(frame.quartic.dtype).tiny
    defined = frame.quartic > tiny ** 0.5
    # Where E[u_1⁴] is not defined the previous curvature is returned (the last line), so any
    # finite divisor serves there: the clipped one saves a masked copy.
    curvatures = -frame.cubic / clip_min(frame.quartic, tiny ** 0.5)[:, None]
    bound = (max_bend / xp.sqrt(clip_min(frame.second[:, 0, 0], 0.0) + max(reg_covar, tiny)))[:, None]
    curvatures = xp.clip(curvatures, -bound, bound)
    curvatures[:, 0] = 0.0
    return xp.where(defined[:, None], curvatures, previous)


def expected_complete_log_likelihood(frame: CurvedMoments, counts: torch.Tensor, curvatures, variances):
    """Per-component ``Σ_i r_ik log N_c(x_i | θ_k)`` from frame moments (the Q of Eq. 4.1 less π).

    Parameters
    ----------
    frame : CurvedMoments
    counts : torch.Tensor of shape (K,)
        ``Σ_i r_ik``.
    curvatures, variances : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (K,)
    """
    second = torch.diagonal(curved_space_covariance(frame, curvatures), dim1=-2, dim2=-1)
    d = variances.shape[1]
    per_sample = (second / variances).sum(dim=1) + variances.log().sum(dim=1) + d * math.log(2 * math.pi)
    return -0.5 * counts * per_sample


def hard_memberships(resp: torch.Tensor, sample_weight: torch.Tensor):
    """Hard partition ``X_k = {x_i | r_ik ≥ r_ij}`` (Eqs. 4.6, 4.21).

    Parameters
    ----------
    resp : torch.Tensor of shape (N, K)
    sample_weight : torch.Tensor of shape (N,)

    Returns
    -------
    labels : torch.Tensor of shape (N,), int64
    one_hot : torch.Tensor of shape (N, K)
        One-hot memberships times sample weights (a view of component-major memory).
    """
    labels = resp.max(dim=1).indices  # (max is several times faster than argmax on CPU)
    one_hot = resp.new_zeros(resp.shape[1], resp.shape[0])
    one_hot.scatter_(0, labels[None, :], sample_weight[None, :].to(resp.dtype))
    return labels, one_hot.T


def partition_rotations(
    hard_moments: Moments, n_points: torch.Tensor, previous: torch.Tensor, min_points: int, match: bool = True
):
    """``R_k := evd_R[Cov(X_k)]`` on the hard partition (Eqs. 4.6–4.7), with axis continuity.

    A component with fewer than ``min_points`` points (d + 1 by default) keeps its previous rotation.

    Parameters
    ----------
    hard_moments : Moments
        ``weighted_moments`` of the hard memberships.
    n_points : torch.Tensor of shape (K,)
        Points in each partition.
    previous : torch.Tensor of shape (K, d, d)
    min_points : int
    match : bool
        Follow ``previous``'s axis order and signs (see :func:`~torchcgmm.kernels.linalg.continuous_rotations`).

    Returns
    -------
    torch.Tensor of shape (K, d, d)
    """
    moments = hard_moments
    counts = moments.counts + component_floor(moments.counts.dtype)
    covariance = scatter_about(moments, moments.first / counts[:, None]) / counts[:, None, None]
    keep = n_points < min_points
    return continuous_rotations(covariance, previous, keep, match)[1]


def freeze_components(active: torch.Tensor, new, old):
    """Keep the old parameters of inactive components and of any non-finite update.

    Parameters
    ----------
    active : torch.Tensor of shape (K,), bool
    new, old : CurvedParameters (or any NamedTuple of tensors with leading dimension K)

    Returns
    -------
    The type of ``new``.
    """
    # One finiteness test for all the fields: a component keeps all its old parameters or none.
    xp = namespace(active)
    values = xp.concatenate([value.reshape(value.shape[0], -1) for value in new], axis=1)
    keep = active & xp.isfinite(values).all(axis=1)
    return type(new)(*(xp.where(keep.reshape((-1,) + (1,) * (value.ndim - 1)), value, previous)
                       for value, previous in zip(new, old)))


#: Largest number of (frames × components, rows) products one block of a pass over the samples holds.
BLOCK_ELEMENTS = 1 << 19


def frame_sums(moments: Moments, centers: torch.Tensor, rotations: torch.Tensor):
    """``Σ w u`` and ``Σ w uuᵀ`` of ``u = R(x - C)`` from weighted moments about the shift.

    Parameters
    ----------
    moments : Moments with leading dimension (K,)
    centers : torch.Tensor of shape (K, S, d)
    rotations : torch.Tensor of shape (K, S, d, d)

    Returns
    -------
    first : torch.Tensor of shape (K, S, d)
    second : torch.Tensor of shape (K, S, d, d)
    """
    first = moments.first[:, None] - moments.counts[:, None, None] * centers
    cross = moments.first[:, None, :, None] * centers[..., None, :]
    scatter = (moments.second[:, None] - cross - cross.mT
               + moments.counts[:, None, None, None] * centers[..., :, None] * centers[..., None, :])
    return (rotations @ first[..., None])[..., 0], rotations @ scatter @ rotations.mT


def data_columns(chunk) -> torch.Tensor:
    """The chunk's (N, d) data, feature-major when its quadratic features hold it (faster ``w @ X``)."""
    return chunk.X_shifted if chunk.features is None else chunk.features[:, :chunk.X_shifted.shape[1]]


def sample_frame_moments(passes: Passes, moments: Moments, centers: torch.Tensor, rotations: torch.Tensor) -> CurvedMoments:
    """Frame moments of ``S`` frames per component from one pass over the samples (Eqs. 4.8–4.13).

    ``E[u]`` and ``E[uuᵀ]`` are algebra on ``moments``; ``E[u_1² u]`` and ``E[u_1⁴]`` need the
    ``(S K, N)`` projections ``u_1`` and one GEMM per chunk. Differentiable in the frames.

    Parameters
    ----------
    passes : Passes
        Chunks with memberships (times sample weights).
    moments : Moments
        ``pass_moments(passes)``.
    centers : torch.Tensor of shape (K, S, d)
        ``C - c`` of each candidate frame.
    rotations : torch.Tensor of shape (K, S, d, d)
        Rows are the axes.

    Returns
    -------
    CurvedMoments
        With leading dimensions (K, S), normalised by ``n_k + 10 ε``.
    """
    n_components, n_frames, n_features = centers.shape
    counts = (moments.counts + component_floor(moments.counts.dtype))[:, None]  # (K, 1)
    first, second = frame_sums(moments, centers, rotations)
    principal = rotations[..., 0, :].reshape(n_components * n_frames, n_features)
    offsets = (principal * centers.reshape(-1, n_features)).sum(dim=1)[:, None]
    differentiable = torch.is_grad_enabled() and (centers.requires_grad or rotations.requires_grad)
    # Rows in blocks of at most BLOCK_ELEMENTS (S K, rows) numbers, to bound the memory.
    block = max(1, BLOCK_ELEMENTS // (n_components * n_frames))
    totals = []
    for chunk in passes:
        columns = data_columns(chunk)
        for start in range(0, chunk.X_shifted.shape[0], block):
            rows = slice(start, start + block)
            resp = chunk.resp[rows].T[:, None, :]  # (K, 1, rows)
            if differentiable:
                projection = principal @ chunk.X_shifted[rows].T  # component-major (S K, rows)
                u1_squared = (projection - offsets).square()
                weights = (u1_squared.view(n_components, n_frames, -1) * resp).view_as(u1_squared)
                quartic = (weights * u1_squared).sum(dim=1, keepdim=True)
            else:
                n_rows = resp.shape[-1]
                projection = block_buffer(principal, principal.shape[0], n_rows, "frame projections")
                u1_squared = torch.mm(principal, chunk.X_shifted[rows].T, out=projection).sub_(offsets).square_()
                weights = block_buffer(principal, principal.shape[0], n_rows, "frame weights")
                torch.mul(u1_squared.view(n_components, n_frames, -1), resp, out=weights.view(n_components, n_frames, -1))
                quartic = row_dots(weights, u1_squared)[:, None]
            totals.append(torch.cat([weighted_column_sums(weights, columns[rows]), weights.sum(dim=1, keepdim=True),
                                     quartic], dim=1))
    totals = reduce_sum(torch.stack(totals).sum(dim=0)).reshape(n_components, n_frames, n_features + 2)
    weighted_first = totals[..., :n_features] - totals[..., n_features:n_features + 1] * centers
    cubic = (rotations @ weighted_first[..., None])[..., 0] / counts[..., None]
    return CurvedMoments(first / counts[..., None], second / counts[..., None, None], cubic,
                         totals[..., -1] / counts)
