"""Raw moments up to order four: the exact sufficient statistics of the curved M-step.

For fixed memberships ``r`` the whole profile M-step of a curved Gaussian (the frame search over
``(R_k, C_k)`` with ``a_k`` and ``S_k`` profiled out, then Eqs. 4.8–4.13) depends on the data only
through each component's weighted raw moments ``Σ_i r_ik y_i^α`` for every monomial ``y^α`` of
degree ``|α| ≤ 4`` (``y = x - c`` about a common shift ``c``). With ``u = R(x - C) = Ry - w``,
``w = R(C - c)``, every frame moment the M-step needs is a contraction of those tensors with
``R``'s rows followed by a binomial expansion in ``w``:

- ``E[u] = R E[y] - w`` and ``E[uuᵀ] = R E[yyᵀ] Rᵀ - E[v]wᵀ - wE[v]ᵀ + wwᵀ`` (``v = Ry``);
- ``E[u_1² u] = E[v_1² v] - 2w_1 E[v_1 v] + w_1² E[v] - w (E[v_1²] - 2w_1 E[v_1] + w_1²)``;
- ``E[u_1⁴] = Σ_{p=0}^{4} C(4, p) E[v_1^p] (-w_1)^{4-p}``.

So one pass over the data (one GEMM ``rᵀ Φ(Y)`` on the ``C(d+4, 4)`` monomial features) yields
statistics from which the frame search runs exactly on ``K`` small tensors, without revisiting
the samples: the in-memory, out-of-core and distributed fits add the same ``(K, C(d+4, 4))``
sums, and ``partial_fit`` adds a new batch's sums to the kept ones (an incremental EM in the
sense of Neal & Hinton, 1998). See ``docs/concepts.md`` ("Moment statistics").

The expansion about a far point cancels digits: the relative error of ``E[u_1⁴]`` is about
``ε (|C - c| / σ)⁴``, harmless in float64, so the statistics are always accumulated in float64.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch

from .em import CurvedMoments, component_floor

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
    parents : tuple of 4 LongTensors
        For degree ``p = 1..4``: the degree-``p-1`` monomial each degree-``p`` one extends.
    variables : tuple of 4 LongTensors
        The variable it is multiplied by.
    offsets : tuple of 6 ints
        Start column of each degree's block; ``offsets[5]`` is the total width.
    full_indices : tuple of 4 LongTensors
        For ``p = 1..4`` a tensor of shape ``(d,) * p`` holding the packed column of every
        (unsorted) multi-index, so ``packed[:, full_indices[p]]`` is the symmetric moment tensor.
    """

    n_features: int
    parents: tuple
    variables: tuple
    offsets: tuple
    full_indices: tuple


@lru_cache(maxsize=None)
def _basis_arrays(n_features: int):
    d = n_features
    levels = [np.zeros((1, 0), dtype=np.int64)]
    parents, variables = [], []
    for degree in range(1, 5):
        previous = levels[-1]
        last = previous[:, -1] if degree > 1 else np.zeros(1, dtype=np.int64)
        rows, parent, variable = [], [], []
        for index, monomial in enumerate(previous):
            for j in range(int(last[index]), d):
                rows.append(np.append(monomial, j))
                parent.append(index)
                variable.append(j)
        levels.append(np.array(rows, dtype=np.int64).reshape(-1, degree))
        parents.append(np.array(parent, dtype=np.int64))
        variables.append(np.array(variable, dtype=np.int64))
    sizes = [len(level) for level in levels]
    offsets = tuple(int(x) for x in np.concatenate([[0], np.cumsum(sizes)]))
    full = []
    for degree in range(1, 5):
        codes = (levels[degree] * d ** np.arange(degree - 1, -1, -1)).sum(axis=1)  # sorted, increasing
        grid = np.stack(np.meshgrid(*[np.arange(d)] * degree, indexing="ij"), axis=-1).reshape(-1, degree)
        grid_codes = (np.sort(grid, axis=1) * d ** np.arange(degree - 1, -1, -1)).sum(axis=1)
        position = np.searchsorted(codes, grid_codes) + offsets[degree]
        full.append(position.reshape((d,) * degree))
    return tuple(parents), tuple(variables), offsets, tuple(full)


@lru_cache(maxsize=None)
def _basis(n_features: int, device: str) -> MonomialBasis:
    parents, variables, offsets, full = _basis_arrays(n_features)
    parents, variables, full = (tuple(torch.as_tensor(a, device=device) for a in arrays)
                                for arrays in (parents, variables, full))
    return MonomialBasis(n_features, parents, variables, offsets, full)


def monomial_basis(n_features: int, device=None) -> MonomialBasis:
    """The (cached) :class:`MonomialBasis` of degree ≤ 4 in ``n_features`` variables on ``device``."""
    return _basis(int(n_features), str(torch.device(device if device is not None else "cpu")))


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
        Row ``m`` holds monomial ``m`` of every sample (rows contiguous: built degree by degree
        as one row gather and one product per degree).
    """
    basis = basis if basis is not None else monomial_basis(Y.shape[1], Y.device)
    columns = Y.T.contiguous()
    blocks = [columns.new_ones(1, Y.shape[0])]
    previous = blocks[0]
    for parents, variables in zip(basis.parents, basis.variables):
        previous = previous[parents] * columns[variables]
        blocks.append(previous)
    return torch.cat(blocks, dim=0)


def raw_moment_sums(
    Y: torch.Tensor,
    resp: torch.Tensor,
    features: torch.Tensor | None = None,
    *,
    block_elements: int = 1 << 19,
) -> torch.Tensor:
    """Weighted sums of every monomial of degree ≤ 4: ``Σ_i r_ik y_i^α`` (the update step).

    Parameters
    ----------
    Y : torch.Tensor of shape (N, d)
        Samples about the common shift.
    resp : torch.Tensor of shape (N, K)
        Memberships times sample weights.
    features : torch.Tensor of shape (C(d+4, 4), N), optional
        ``monomial_features(Y)`` in float64, when the caller keeps them between iterations;
        otherwise they are built block by block (at most ``block_elements`` numbers at a time).
    block_elements : int

    Returns
    -------
    torch.Tensor of shape (K, C(d+4, 4)), float64
        Packed sums; column 0 is ``Σ_i r_ik``.
    """
    resp64 = resp.to(STATISTICS_DTYPE)
    if features is not None:
        return (features @ resp64).T
    Y64 = Y.to(STATISTICS_DTYPE)
    basis = monomial_basis(Y.shape[1], Y.device)
    width = basis.offsets[-1]
    rows = max(1, block_elements // width)
    total = None
    for start in range(0, Y.shape[0], rows):
        block = monomial_features(Y64[start:start + rows], basis)
        sums = (block @ resp64[start:start + rows]).T  # the layout of the kept-features GEMM
        total = sums if total is None else total.add_(sums)
    if total is None:
        total = resp64.new_zeros(resp.shape[1], width)
    return total


class RawMoments(NamedTuple):
    """Symmetric weighted raw moment tensors of every component (unnormalised sums).

    Attributes
    ----------
    counts : (K,)             Σ r
    first : (K, d)            Σ r y
    second : (K, d, d)        Σ r y ⊗ y
    third : (K, d, d, d)      Σ r y ⊗ y ⊗ y
    fourth : (K, d, d, d, d)  Σ r y ⊗ y ⊗ y ⊗ y
    """

    counts: torch.Tensor
    first: torch.Tensor
    second: torch.Tensor
    third: torch.Tensor
    fourth: torch.Tensor


def unpack_moments(packed: torch.Tensor, n_features: int) -> RawMoments:
    """The symmetric tensors of :class:`RawMoments` from packed sums.

    Parameters
    ----------
    packed : torch.Tensor of shape (K, C(d+4, 4))
    n_features : int

    Returns
    -------
    RawMoments
    """
    basis = monomial_basis(n_features, packed.device)
    tensors = [packed[:, index] for index in basis.full_indices]
    return RawMoments(packed[:, 0], *tensors)


def frame_moments(raw: RawMoments, centers_shifted: torch.Tensor, rotations: torch.Tensor) -> CurvedMoments:
    """Moments of ``u = R_k(x - C_k)`` in every component frame from raw moments (Eqs. 4.8–4.13).

    Parameters
    ----------
    raw : RawMoments
        About the common shift ``c``.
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
    dtype = raw.counts.dtype
    single = centers_shifted.dim() == 2
    centers = centers_shifted.to(dtype)[:, None] if single else centers_shifted.to(dtype)
    rotations = rotations.to(dtype)[:, None] if single else rotations.to(dtype)
    n_components, n_features = raw.first.shape
    counts = (raw.counts + component_floor(dtype))[:, None]
    principal = rotations[:, :, 0, :]  # (K, S, d)
    # Moments of v = R y, normalised; contractions with r_1 ⊗ r_1 as batched GEMMs on flattened
    # index pairs (K S d⁴ flops, nothing larger than (K, S, d²) in memory).
    mean_v = (rotations @ (raw.first / counts)[:, None, :, None])[..., 0]
    second_v = rotations @ (raw.second / counts[..., None])[:, None] @ rotations.mT
    pairs = (principal[..., :, None] * principal[..., None, :]).reshape(n_components, -1, n_features * n_features)
    third_11 = pairs @ raw.third.reshape(n_components, n_features * n_features, n_features)  # Σ r (r_1·y)² y
    cubic_v = (rotations @ third_11[..., None])[..., 0] / counts[..., None]  # E[v_1² v]
    fourth = raw.fourth.reshape(n_components, n_features * n_features, n_features * n_features)
    quartic_v = ((pairs @ fourth) * pairs).sum(dim=-1) / counts  # E[v_1⁴]
    # Shift by w = R (C - c): u = v - w.
    w = (rotations @ centers[..., None])[..., 0]
    w1 = w[..., :1]
    mean = mean_v - w
    outer = mean_v[..., :, None] * w[..., None, :]
    second = second_v - outer - outer.mT + w[..., :, None] * w[..., None, :]
    v1, v1v, v11 = mean_v[..., :1], second_v[..., 0, :], second_v[..., 0, :1]
    u1_squared = v11 - 2 * w1 * v1 + w1.square()  # E[u_1²]
    cubic = cubic_v - 2 * w1 * v1v + w1.square() * mean_v - w * u1_squared
    w1, v1, v11, v111 = w1[..., 0], v1[..., 0], v11[..., 0], cubic_v[..., 0]
    quartic = quartic_v - 4 * w1 * v111 + 6 * w1.square() * v11 - 4 * w1.pow(3) * v1 + w1.pow(4)
    moments = CurvedMoments(mean, second, cubic, quartic)
    return CurvedMoments(*(value[:, 0] for value in moments)) if single else moments


def moment_covariance(raw: RawMoments) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted mean (about the shift) and covariance of each component from raw moments.

    Returns
    -------
    means_shifted : torch.Tensor of shape (K, d)
    covariances : torch.Tensor of shape (K, d, d)
    """
    counts = raw.counts + component_floor(raw.counts.dtype)
    means = raw.first / counts[:, None]
    covariances = raw.second / counts[:, None, None] - means[:, :, None] * means[:, None, :]
    return means, covariances
