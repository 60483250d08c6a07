"""Raw moments up to order four: the exact sufficient statistics of the curved M-step.

For fixed memberships ``r`` the whole profile M-step of a curved Gaussian (the frame search over
``(R_k, C_k)`` with ``a_k`` and ``S_k`` profiled out, then Eqs. 4.8–4.13) depends on the data only
through each component's weighted raw moments ``Σ_i r_ik y_i^α`` for every monomial ``y^α`` of
degree ``|α| ≤ 4`` (``y = x - c`` about a common shift ``c``). In the homogeneous coordinates
``z = (1, y)`` they are one symmetric tensor ``H = E[z ⊗ z ⊗ z ⊗ z]`` (an index 0 stands for the
constant, so ``H`` holds every lower degree too), and a frame ``u = R(y - (C - c))`` is the affine
map ``u = A z`` with ``A = [-w, R]``, ``w = R(C - c)``. Every frame moment the M-step needs is then
a contraction of ``H`` with ``A``'s rows, the shift included (no binomial expansion to write out):

- ``E[u] = A E[z]`` and ``E[uuᵀ] = A E[zzᵀ] Aᵀ``;
- with ``a`` the first row of ``A`` and ``p = a ⊗ a``: ``E[u_1⁴] = pᵀ H p`` and
  ``E[u_1² u] = A (pᵀ H)_{(0, ·)}``.

So one pass over the data (one GEMM ``rᵀ Φ(Y)`` on the ``C(d+4, 4)`` monomial features) yields
statistics from which the frame search runs exactly on ``K`` small tensors, without revisiting
the samples: the in-memory, out-of-core and distributed fits add the same ``(K, C(d+4, 4))``
sums, and ``partial_fit`` adds a new batch's sums to the kept ones (an incremental EM in the
sense of Neal & Hinton, 1998). See ``docs/concepts.md`` ("Moment statistics").

The contraction about a far point cancels digits: the relative error of ``E[u_1⁴]`` is about
``ε (|C - c| / σ)⁴``, harmless in float64, so the statistics are always accumulated in float64.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch

from ._namespace import cast, is_numpy, namespace
from .em import CurvedMoments, FrameMomentSums, component_floor

#: The statistics are always summed in this dtype (see the module docstring).
STATISTICS_DTYPE = torch.float64


def n_monomials(n_features: int, order: int = 4) -> int:
    """Number of monomials of degree ``≤ order`` in ``n_features`` variables: ``C(d + order, order)``."""
    return math.comb(n_features + order, order)


class MonomialBasis(NamedTuple):
    """The packed monomials of degree ≤ 4 in ``d`` variables and how to unpack them.

    Column ``offsets[p] + j`` of the packed features is the ``j``-th monomial of degree ``p`` in
    lexicographic order of its sorted variable indices (column 0 is the constant 1).

    Attributes
    ----------
    n_features : int
    prefixes : tuple of 4 tuples of d ints
        The features are built in a *grouped* order: the monomials of degree ``p`` sorted by their
        last (largest) variable ``j``, so those of degree ``p - 1`` whose last variable is ``≤ j``
        are a prefix of their block, ``prefixes[p - 1][j]`` rows long, and the block of ``j`` is
        that prefix times ``y_j`` (one product, no gather).
    canonical_order : LongTensor of shape (C(d+4, 4),)
        The grouped row of each packed (lexicographic) monomial.
    offsets : tuple of 6 ints
        Start column of each degree's block; ``offsets[5]`` is the total width.
    factors : tuple of 3 pairs of LongTensors
        For the degrees 2, 3, 4 in packed order: the packed row of each monomial's prefix (its
        variables but the last) and the row ``1 + j`` of its last variable ``y_j``, so that
        ``packed[block] = packed[prefix] * packed[variable]``: the same products, in the same
        order, as the grouped construction (bit for bit).
    homogeneous_index : LongTensor of shape ((d+1)², (d+1)²)
        The packed column of every multi-index ``(i, j, k, l)`` in ``0..d`` of the homogeneous
        coordinates ``z = (1, y)`` (index 0 is the constant), flattened as ``(ij, kl)``: so
        ``packed[:, homogeneous_index]`` is ``Σ r z ⊗ z ⊗ z ⊗ z``, which holds every moment of
        degree ≤ 4 at once.
    """

    n_features: int
    prefixes: tuple
    canonical_order: torch.Tensor
    offsets: tuple
    factors: tuple
    homogeneous_index: torch.Tensor


@lru_cache(maxsize=None)
def _basis_arrays(n_features: int):
    d = n_features
    levels = [np.zeros((1, 0), dtype=np.int64)]
    for degree in range(1, 5):
        previous = levels[-1]
        last = previous[:, -1] if degree > 1 else np.zeros(1, dtype=np.int64)
        rows = [np.append(monomial, j) for index, monomial in enumerate(previous) for j in range(int(last[index]), d)]
        levels.append(np.array(rows, dtype=np.int64).reshape(-1, degree))
    # The grouped order of the features (see MonomialBasis.prefixes).
    grouped, prefixes = [[()]], []
    for degree in range(1, 5):
        lasts = [monomial[-1] if monomial else -1 for monomial in grouped[-1]]  # ascending
        counts = tuple(int(np.searchsorted(lasts, j, side="right")) for j in range(d))
        grouped.append([monomial + (j,) for j, count in enumerate(counts) for monomial in grouped[-1][:count]])
        prefixes.append(counts)
    sizes = [len(level) for level in levels]
    offsets = tuple(int(x) for x in np.concatenate([[0], np.cumsum(sizes)]))
    # Homogeneous multi-indices: drop the constant coordinate 0, shift the others down by one, and
    # look the sorted remainder up among the monomials of its degree.
    grid = np.stack(np.meshgrid(*[np.arange(d + 1)] * 4, indexing="ij"), axis=-1).reshape(-1, 4)
    homogeneous = np.empty(len(grid), dtype=np.int64)
    degrees = (grid > 0).sum(axis=1)
    for degree in range(5):
        rows = degrees == degree
        if degree == 0:
            homogeneous[rows] = 0
            continue
        kept = np.sort(np.where(grid[rows] > 0, grid[rows] - 1, -1), axis=1)[:, 4 - degree:]
        codes = (levels[degree] * d ** np.arange(degree - 1, -1, -1)).sum(axis=1)
        homogeneous[rows] = np.searchsorted(codes, (kept * d ** np.arange(degree - 1, -1, -1)).sum(axis=1)) + offsets[degree]
    homogeneous = homogeneous.reshape((d + 1) ** 2, (d + 1) ** 2)
    packed = {tuple(int(v) for v in monomial): offsets[degree] + index
              for degree, level in enumerate(levels) for index, monomial in enumerate(level)}
    canonical_order = np.empty(offsets[-1], dtype=np.int64)
    canonical_order[[packed[monomial] for level in grouped for monomial in level]] = np.arange(offsets[-1])
    factors = tuple((np.array([packed[tuple(int(v) for v in monomial[:-1])] for monomial in levels[degree]], dtype=np.int64),
                     1 + levels[degree][:, -1]) for degree in range(2, 5))
    return tuple(prefixes), canonical_order, offsets, homogeneous, factors


@lru_cache(maxsize=None)
def _basis(n_features: int, device: str) -> MonomialBasis:
    prefixes, canonical_order, offsets, homogeneous, factors = _basis_arrays(n_features)
    factors = tuple((torch.as_tensor(prefix, device=device), torch.as_tensor(variable, device=device))
                    for prefix, variable in factors)
    return MonomialBasis(n_features, prefixes, torch.as_tensor(canonical_order, device=device), offsets, factors,
                         torch.as_tensor(homogeneous, device=device))


def monomial_basis(n_features: int, device=None) -> MonomialBasis:
    """The (cached) :class:`MonomialBasis` of degree ≤ 4 in ``n_features`` variables on ``device``."""
    return _basis(int(n_features), str(torch.device(device if device is not None else "cpu")))


def _grouped_monomial_features(Y: torch.Tensor, basis: MonomialBasis) -> torch.Tensor:
    """Every monomial of degree ≤ 4 of every sample, ``(C(d+4, 4), N)``, in the grouped order of
    :attr:`MonomialBasis.prefixes`: written into one buffer, each block a product of a prefix of
    the block before and one variable's row."""
    n_features = Y.shape[1]
    features = Y.new_empty(basis.offsets[-1], Y.shape[0])
    features[0] = 1.0
    features[1:n_features + 1] = Y.T
    for degree in range(2, 5):
        previous, start = basis.offsets[degree - 1], basis.offsets[degree]
        for j, count in enumerate(basis.prefixes[degree - 1]):
            torch.mul(features[previous:previous + count], features[1 + j], out=features[start:start + count])
            start += count
    return features


#: :func:`monomial_features` of at most this many rows gathers each degree's prefixes in one product
#: (sequential ``partial_fit``); more rows take the grouped construction (no gathered copies).
GATHERED_MONOMIAL_ROWS = 256


def monomial_features(Y: torch.Tensor, basis: MonomialBasis | None = None) -> torch.Tensor:
    """Every monomial of degree ≤ 4 of every sample, monomial-major.

    Parameters
    ----------
    Y : torch.Tensor of shape (N, d)
        Samples about a common shift.
    basis : MonomialBasis, optional

    Returns
    -------
    torch.Tensor of shape (C(d+4, 4), N)
        Row ``m`` holds packed monomial ``m`` of every sample (rows contiguous).
    """
    basis = basis if basis is not None else monomial_basis(Y.shape[1], Y.device)
    if Y.shape[0] > GATHERED_MONOMIAL_ROWS:
        return _grouped_monomial_features(Y, basis)[basis.canonical_order]
    # A few rows: built in packed order, one gathered product per degree (the grouped construction's
    # products, bit for bit, without its ~3d small products, whose dispatch costs more than their work).
    n_features = Y.shape[1]
    features = Y.new_empty(basis.offsets[-1], Y.shape[0])
    features[0] = 1.0
    features[1:n_features + 1] = Y.T
    for degree, (prefix, variable) in zip(range(2, 5), basis.factors):
        torch.mul(features[prefix], features[variable], out=features[basis.offsets[degree]:basis.offsets[degree + 1]])
    return features


@lru_cache(maxsize=None)
def _host_factors(n_features: int) -> tuple:
    """The ``offsets`` and ``factors`` of :class:`MonomialBasis` as ndarrays."""
    _, _, offsets, _, factors = _basis_arrays(n_features)
    return offsets, factors


def _host_monomial_features(Y: np.ndarray) -> np.ndarray:
    """:func:`monomial_features` of a few ndarray rows (the packed order; the same products)."""
    n_features = Y.shape[1]
    offsets, factors = _host_factors(n_features)
    features = np.empty((offsets[-1], Y.shape[0]), dtype=Y.dtype)
    features[0] = 1.0
    features[1:n_features + 1] = Y.T
    for degree, (prefix, variable) in zip(range(2, 5), factors):
        np.multiply(features[prefix], features[variable], out=features[offsets[degree]:offsets[degree + 1]])
    return features


def monomial_features_any_order(Y: torch.Tensor, basis: MonomialBasis | None = None):
    """:func:`monomial_features` in whichever order is cheaper to build, and the permutation to the packed one.

    Beyond :data:`GATHERED_MONOMIAL_ROWS` rows the monomials stay in the grouped order of
    :attr:`MonomialBasis.prefixes`: gathering ``(C(d+4, 4), N)`` rows into the packed order costs
    more than building them, and a ``(K, C(d+4, 4))`` sum over them permutes afterwards for almost
    nothing (a ``partial_fit`` batch).

    Parameters
    ----------
    Y : torch.Tensor of shape (N, d)
    basis : MonomialBasis, optional

    Returns
    -------
    features : torch.Tensor of shape (C(d+4, 4), N)
    order : torch.Tensor of shape (C(d+4, 4),) or None
        ``raw_moment_sums(..., features, order=order)`` sums in the packed order; None where
        ``features`` already is.
    """
    basis = basis if basis is not None else monomial_basis(Y.shape[1], Y.device)
    if Y.shape[0] > GATHERED_MONOMIAL_ROWS:
        return _grouped_monomial_features(Y, basis), basis.canonical_order
    return monomial_features(Y, basis), None


#: From this many components on, :func:`raw_moment_sums` multiplies ``rᵀ Fᵀ`` rather than ``(F r)ᵀ``
#: (docs/design_measurements.md, "Moment sums").
TRANSPOSED_SUMS_COMPONENTS = 12


def _weighted_sums(features: torch.Tensor, resp: torch.Tensor) -> torch.Tensor:
    """``(K, C)`` sums ``Σ_i r_ik F_ci`` of monomial-major features; one orientation for every
    caller, so in-memory and chunked fits sum in the same order."""
    if resp.shape[1] >= TRANSPOSED_SUMS_COMPONENTS:
        return resp.T @ features.T
    return (features @ resp).T


def raw_moment_sums(
    Y: torch.Tensor | None,
    resp: torch.Tensor,
    features: torch.Tensor | None = None,
    *,
    order: torch.Tensor | None = None,
    block_elements: int = 1 << 21,
) -> torch.Tensor:
    """Weighted sums of every monomial of degree ≤ 4: ``Σ_i r_ik y_i^α`` (the update step).

    Parameters
    ----------
    Y : torch.Tensor of shape (N, d), or None with ``features``
        Samples about the common shift.
    resp : torch.Tensor of shape (N, K)
        Memberships times sample weights. ``Y`` and ``resp`` may be ndarrays instead
        (``partial_fit``'s one-sample batches on the host): up to :data:`GATHERED_MONOMIAL_ROWS`
        rows the sums are taken in NumPy, the same products; the result is a CPU tensor.
    features : torch.Tensor of shape (C(d+4, 4), N), optional
        ``monomial_features(Y)`` in float64, when the caller keeps them between iterations;
        otherwise they are built block by block (at most ``block_elements`` numbers at a time).
    order : torch.Tensor of shape (C(d+4, 4),), optional
        With ``features`` in another order, the permutation of their sums to the packed one
        (:func:`monomial_features_any_order`).
    block_elements : int

    Returns
    -------
    torch.Tensor of shape (K, C(d+4, 4)), float64
        Packed sums; column 0 is ``Σ_i r_ik``.
    """
    if isinstance(resp, np.ndarray):  # on the host (partial_fit's one-sample batches)
        Y64, resp64 = Y.astype(np.float64, copy=False), resp.astype(np.float64, copy=False)
        if Y.shape[0] <= GATHERED_MONOMIAL_ROWS:
            return torch.from_numpy(_weighted_sums(_host_monomial_features(Y64), resp64))
        Y, resp = torch.from_numpy(Y64), torch.from_numpy(resp64)  # more rows: torch's blocks
    resp64 = resp.to(STATISTICS_DTYPE)
    if features is not None:
        sums = _weighted_sums(features, resp64)
        return sums if order is None else sums[:, order]
    Y64 = Y.to(STATISTICS_DTYPE)
    basis = monomial_basis(Y.shape[1], Y.device)
    if 0 < Y.shape[0] <= GATHERED_MONOMIAL_ROWS:  # a few rows: built in the packed order (no permutation)
        return _weighted_sums(monomial_features(Y64, basis), resp64)
    width = basis.offsets[-1]
    rows = max(1, block_elements // width)
    total = None
    for start in range(0, Y.shape[0], rows):
        block = _grouped_monomial_features(Y64[start:start + rows], basis)
        sums = _weighted_sums(block, resp64[start:start + rows])
        total = sums if total is None else total.add_(sums)
    if total is None:
        return resp64.new_zeros(resp.shape[1], width)
    return total[:, basis.canonical_order]


class RawMoments(NamedTuple):
    """Every component's weighted raw moments up to order 4, as one tensor in homogeneous coordinates.

    With ``z = (1, y)``, ``E[z ⊗ z ⊗ z ⊗ z]`` holds every moment of degree ≤ 4 of ``y`` (an index 0
    contributes the constant): ``E[y_j] = E[z_0 z_0 z_0 z_j]``, ``E[y_j y_k] = E[z_0 z_0 z_j z_k]``
    and so on. A frame ``u = R(y - w')`` is then the affine map ``u = A z`` with
    ``A = [-R w', R]``, and every frame moment is a contraction of this one tensor with ``A``'s
    rows (:func:`frame_moments`), with no binomial expansion to write out.

    Attributes
    ----------
    counts : (K,)                          ``n_k = Σ_i r_ik``
    expectations : (K, (d+1)², (d+1)²)     ``Σ_i r_ik z_i⊗z_i⊗z_i⊗z_i / (n_k + 10 ε)``, flattened
        as ``(ij, kl)``
    """

    counts: torch.Tensor
    expectations: torch.Tensor


def unpack_moments(packed: torch.Tensor, n_features: int) -> RawMoments:
    """:class:`RawMoments` from packed sums.

    Parameters
    ----------
    packed : torch.Tensor or ndarray of shape (K, C(d+4, 4))
    n_features : int

    Returns
    -------
    RawMoments
        In the namespace of ``packed``.
    """
    counts = packed[:, 0]
    index = (_numpy_homogeneous_index(n_features) if is_numpy(packed)
             else monomial_basis(n_features, packed.device).homogeneous_index)
    return RawMoments(counts, packed[:, index] / (counts + component_floor(packed.dtype))[:, None, None])


@lru_cache(maxsize=None)
def _numpy_homogeneous_index(n_features: int) -> np.ndarray:
    return _basis_arrays(n_features)[3]


def frame_moments(raw: RawMoments, centers_shifted: torch.Tensor, rotations: torch.Tensor) -> CurvedMoments:
    """Moments of ``u = R_k(x - C_k)`` in every component frame from raw moments (Eqs. 4.8–4.13).

    With ``A = [-w, R]`` (``w = R(C - c)``) and its first row ``a``, ``u = A z`` for ``z = (1, y)``,
    so with ``H = E[z ⊗ z ⊗ z ⊗ z]`` flattened to ``((d+1)², (d+1)²)`` and ``p = a ⊗ a``:
    ``E[u_1⁴] = pᵀ H p``; ``E[u_1² z] = (pᵀ H)_{0·}`` (the rows ``(0, i)`` of ``H``, by its
    symmetry), hence ``E[u_1² u] = A E[u_1² z]``; ``E[uuᵀ] = A E[zzᵀ] Aᵀ`` and ``E[u] = A E[z]``.

    Parameters
    ----------
    raw : RawMoments
        About the common shift ``c``; tensors or ndarrays (the result is in the same namespace).
    centers_shifted : torch.Tensor of shape (K, d) or (K, S, d)
        ``C_k - c``; with a candidate dimension ``S``, the moments of ``S`` frames per component.
    rotations : torch.Tensor of shape (K, d, d) or (K, S, d, d)
        Rows are the axes.

    Returns
    -------
    CurvedMoments
        ``E[u]``, ``E[uuᵀ]``, ``E[u_1² u]`` and ``E[u_1⁴]``, normalised by ``n_k + 10 ε``, with the
        leading dimensions of ``centers_shifted``.
    """
    xp = namespace(raw.expectations)
    H = raw.expectations  # (K, (d+1)², (d+1)²)
    single = centers_shifted.ndim == 2
    centers = cast(centers_shifted, H)[:, None] if single else cast(centers_shifted, H)
    rotations = cast(rotations, H)[:, None] if single else cast(rotations, H)
    n_components, n_candidates, n_features = centers.shape
    width = n_features + 1
    w = (rotations * centers[..., None, :]).sum(axis=-1, keepdims=True)  # R (C - c): (K, S, d, 1)
    affine = xp.concatenate([-w, rotations], axis=-1)  # (K, S, d, d+1): u = A z
    principal = affine[..., 0, :]
    pairs = (principal[..., :, None] * principal[..., None, :]).reshape(n_components, n_candidates, width * width)
    contracted = pairs @ H  # (K, S, (d+1)²): Σ_kl a_k a_l H_{kl, ·}
    quartic = (contracted * pairs).sum(axis=-1)
    cubic = (affine * contracted[..., None, :width]).sum(axis=-1)  # A E[u_1² z]
    # A E[z zᵀ] as one batched product over the candidates; its column 0 is A E[z] (z_0 = 1).
    second_z = H[:, 0].reshape(n_components, width, width)  # E[z zᵀ]
    left = (affine.reshape(n_components, n_candidates * n_features, width) @ second_z).reshape(affine.shape)
    mean = left[..., 0]
    second = left @ affine.mT
    moments = CurvedMoments(mean, second, cubic, quartic)
    return CurvedMoments(*(value[:, 0] for value in moments)) if single else moments


def frame_moment_sums_from_raw(raw: RawMoments, centers_shifted: torch.Tensor, rotations: torch.Tensor) -> FrameMomentSums:
    """:class:`~torchcgmm.kernels.em.FrameMomentSums` at one frame per component from raw moments
    (:func:`frame_moments` times ``n_k + 10 ε``), to which the sums of later batches at the same
    frames add (:func:`~torchcgmm.kernels.em.frame_moment_sums`).

    Parameters
    ----------
    raw : RawMoments
    centers_shifted : torch.Tensor of shape (K, d)
    rotations : torch.Tensor of shape (K, d, d)

    Returns
    -------
    FrameMomentSums
    """
    moments = frame_moments(raw, centers_shifted, rotations)
    floored = raw.counts + component_floor(raw.counts.dtype)
    return FrameMomentSums.of(raw.counts, moments.mean * floored[:, None], moments.second * floored[:, None, None],
                              moments.cubic * floored[:, None], moments.quartic * floored)


def moment_covariance(raw: RawMoments) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted mean (about the shift) and covariance of each component from raw moments.

    Returns
    -------
    means_shifted : torch.Tensor of shape (K, d)
    covariances : torch.Tensor of shape (K, d, d)
    """
    width = raw.expectations.shape[-1]
    n_features = math.isqrt(width) - 1
    second_z = raw.expectations[:, 0].reshape(-1, n_features + 1, n_features + 1)
    means = second_z[:, 0, 1:]
    covariances = second_z[:, 1:, 1:] - means[:, :, None] * means[:, None, :]
    return means, covariances

