"""Seeded k-means++ and Lloyd's k-means in torch (initialisation of Alg. 2 and of the GMM).

All randomness comes from a CPU :class:`torch.Generator`, so a seed gives the same centres on
every device. Seeding is sequential in the number of centres by nature (each draw depends on the
previous ones); every step inside is batched over samples.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable

import torch

from .._distributed import active, gather_values, reduce_sum, row_offset
from .blocks import weighted_column_sums


def squared_distances(X: torch.Tensor, centers: torch.Tensor, row_norms: torch.Tensor | None = None) -> torch.Tensor:
    """Squared Euclidean distances, clamped at 0.

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    centers : torch.Tensor of shape (K, d)
    row_norms : torch.Tensor of shape (N, 1), optional
        ``X.square().sum(dim=1, keepdim=True)``, when the caller keeps it between calls.

    Returns
    -------
    torch.Tensor of shape (N, K)
    """
    distances = (
        (_row_norms(X) if row_norms is None else row_norms)
        - 2.0 * (X @ centers.T)
        + centers.square().sum(dim=1)[None, :]
    )
    return distances.clamp_min_(0.0)


def canonical_order(blocks: "RowBlocks") -> torch.Tensor:
    """A permutation of the rows that depends on their values only (not on where they sit), so that
    draws over it treat an integer weight as that many repeated rows, in any order.

    The rows are sorted by a fixed projection ``x · r`` (``r_j = 1 / (j + π)``); identical rows tie,
    and which of them is drawn does not matter. In a distributed fit the projections are gathered
    (one scalar per row, never the data).

    Returns
    -------
    torch.Tensor of shape (N,), on the CPU
        Global row indices, sorted by projection.
    """
    projection = None
    keys = []
    for X in blocks():
        if projection is None:
            projection = 1.0 / (torch.arange(X.shape[1], dtype=torch.float64) + math.pi)
        keys.append(X.to(torch.float64) @ projection.to(X.device))
    keys = gather_values(torch.cat(keys)).to("cpu")
    return torch.argsort(keys, stable=True)


def weighted_draw(probabilities: torch.Tensor, generator: torch.Generator, n: int = 1,
                  order: torch.Tensor | None = None) -> torch.Tensor:
    """``n`` indices drawn with replacement from unnormalised ``probabilities (N,)`` by inverse CDF.

    The cumulative mass runs over the rows in ``order`` (:func:`canonical_order`; default the rows'
    own order), so a row of weight ``w`` covers the same interval as ``w`` repeated rows: the same
    seed draws the same values from weighted and from repeated data. Zero-probability rows are never
    drawn. In a distributed fit every rank draws from the same generator over all the rows.
    """
    weights = gather_values(probabilities.detach()).to("cpu", torch.float64)
    if not bool(weights.sum() > 0):
        weights = torch.ones_like(weights)
    if order is not None:
        weights = weights[order]
    cumulative = torch.cumsum(weights, dim=0)
    draws = torch.rand(n, generator=generator, dtype=torch.float64) * cumulative[-1]
    last = int((weights > 0).nonzero().max())
    positions = torch.searchsorted(cumulative, draws, right=True).clamp_max(last)
    return positions if order is None else order[positions]


RowBlocks = Callable[[], Iterable[torch.Tensor]]
"""The rows of a data set as ``(n_i, d)`` blocks, in order and the same on every call: ``lambda: (X,)``
in memory, one block per chunk out of core."""


def _concatenated(blocks: RowBlocks, per_block) -> torch.Tensor:
    return torch.cat([per_block(X) for X in blocks()])


def _row_norms(X: torch.Tensor) -> torch.Tensor:
    """``(n, 1)`` squared norms of a block's rows, as :func:`squared_distances` computes them."""
    return X.square().sum(dim=1, keepdim=True)


def _rows(blocks: RowBlocks, indices: torch.Tensor, n_features: int, like: torch.Tensor) -> torch.Tensor:
    """Rows ``X[indices]`` of the blocks' union (of every rank's, in a distributed fit)."""
    found = like.new_zeros(indices.shape[0], n_features)
    start, offset = 0, 0
    if active() is not None:  # this rank's first global row
        offset, _ = row_offset(sum(X.shape[0] for X in blocks()), like.device)
    for X in blocks():
        local = indices - offset - start
        inside = (local >= 0) & (local < X.shape[0])
        found[inside] = X[local[inside]]
        start += X.shape[0]
    return reduce_sum(found) if active() is not None else found


def kmeans_plusplus_blocks(
    blocks: RowBlocks,
    n_clusters: int,
    generator: torch.Generator,
    sample_weight: torch.Tensor | None = None,
    n_local_trials: int | None = None,
):
    """Greedy k-means++ seeding (Arthur & Vassilvitskii 2007, with scikit-learn's local trials).

    The same seeding for data in memory and out of core: every step is a pass over the blocks, and
    only per-row vectors (the distances to the closest centre) are kept.

    Parameters
    ----------
    blocks : RowBlocks
        The rows, as ``(n_i, d)`` blocks.
    n_clusters : int
    generator : torch.Generator
        CPU generator for every draw.
    sample_weight : torch.Tensor of shape (N,), optional
        Over the blocks' rows in order; default ones.
    n_local_trials : int, optional
        Candidates per centre; default ``2 + int(log(K))``.

    Returns
    -------
    centers : torch.Tensor of shape (K, d)
    indices : torch.Tensor of shape (K,)
        Rows of the blocks' union chosen as centres.
    """
    like = next(iter(blocks()))
    n_features, device = like.shape[1], like.device
    closest = _concatenated(blocks, lambda X: X.new_zeros(X.shape[0]))
    weights = torch.ones_like(closest) if sample_weight is None else sample_weight
    if n_local_trials is None:
        n_local_trials = 2 + int(torch.log(torch.tensor(float(n_clusters))).item())
    indices = torch.empty(n_clusters, dtype=torch.long, device=device)
    order = canonical_order(blocks)
    first = weighted_draw(weights, generator, order=order).to(device)
    indices[0] = first[0]
    centers = like.new_empty(n_clusters, n_features)
    centers[0] = _rows(blocks, first, n_features, like)[0]
    row_norms = _concatenated(blocks, _row_norms)  # once: every round's distances reuse them
    closest = _concatenated(blocks, lambda X: squared_distances(X, centers[:1]).squeeze(1))
    for c in range(1, n_clusters):
        candidates = weighted_draw(weights * closest, generator, n_local_trials, order).to(device)
        candidate_rows = _rows(blocks, candidates, n_features, like)
        start = 0
        candidate_distances = []
        for X in blocks():
            rows = slice(start, start + X.shape[0])
            candidate_distances.append(torch.minimum(closest[rows, None], squared_distances(X, candidate_rows, row_norms[rows])))
            start += X.shape[0]
        candidate_distances = torch.cat(candidate_distances)
        candidate_potentials = reduce_sum((weights[:, None] * candidate_distances).sum(dim=0))
        best = int(torch.argmin(candidate_potentials))
        indices[c] = candidates[best]
        centers[c] = candidate_rows[best]
        closest = candidate_distances[:, best]
    return centers, indices


def kmeans_plusplus(
    X: torch.Tensor,
    n_clusters: int,
    generator: torch.Generator,
    sample_weight: torch.Tensor | None = None,
    n_local_trials: int | None = None,
):
    """:func:`kmeans_plusplus_blocks` on ``X (N, d)`` in memory: returns ``centers (K, d)`` and
    ``indices (K,)``."""
    return kmeans_plusplus_blocks(lambda: (X,), n_clusters, generator, sample_weight, n_local_trials)


def kmeans_blocks(
    blocks: RowBlocks,
    n_clusters: int,
    generator: torch.Generator,
    sample_weight: torch.Tensor | None = None,
    max_iter: int = 100,
    tol: float = 1e-4,
):
    """Lloyd's k-means from a k-means++ seeding, one pass over the blocks per iteration.

    An empty cluster keeps its previous centre. Stops when the centres move less than
    ``tol`` times the mean per-feature variance of the data (scikit-learn's criterion; the
    variance in two passes, as ``torch.var``).

    Parameters
    ----------
    blocks : RowBlocks
        The rows, as ``(n_i, d)`` blocks.
    n_clusters : int
    generator : torch.Generator
    sample_weight : torch.Tensor of shape (N,), optional
    max_iter : int
    tol : float

    Returns
    -------
    centers : torch.Tensor of shape (K, d)
    labels : torch.Tensor of shape (N,)
    """
    centers, _ = kmeans_plusplus_blocks(blocks, n_clusters, generator, sample_weight)
    weights = _concatenated(blocks, lambda X: X.new_ones(X.shape[0])) if sample_weight is None else sample_weight
    n_local = sum(X.shape[0] for X in blocks())
    _, n_total = row_offset(n_local, centers.device)
    mean = reduce_sum(sum(X.sum(dim=0) for X in blocks())) / n_total
    threshold = tol * (reduce_sum(sum((X - mean).square().sum(dim=0) for X in blocks())) / n_total).mean()
    # The rows' squared norms once (a per-row vector, like the labels): every iteration's distances reuse them.
    row_norms = _concatenated(blocks, _row_norms)

    def nearest():
        start, labels = 0, []
        for X in blocks():
            labels.append(squared_distances(X, centers, row_norms[start:start + X.shape[0]]).argmin(dim=1))
            start += X.shape[0]
        return torch.cat(labels)

    labels = nearest()
    cluster_ids = torch.arange(n_clusters, device=centers.device)[:, None]
    for _ in range(max_iter):
        counts, sums, start = centers.new_zeros(n_clusters), torch.zeros_like(centers), 0
        for X in blocks():
            rows = slice(start, start + X.shape[0])
            # Cluster-major (K, n) weighted indicators: the sums are a reduction over the rows
            # (kernels.blocks.weighted_column_sums), not a GEMM with an inner dimension of n.
            members = (labels[None, rows] == cluster_ids).to(X.dtype).mul_(weights[None, rows])
            counts += members.sum(dim=1)
            sums += weighted_column_sums(members, X)
            start += X.shape[0]
        counts, sums = reduce_sum(counts), reduce_sum(sums)
        updated = torch.where(counts[:, None] > 0, sums / counts.clamp_min(1e-300)[:, None], centers)
        shift = (updated - centers).square().sum()
        centers = updated
        labels = nearest()
        if bool(shift <= threshold):
            break
    return centers, labels


def kmeans(
    X: torch.Tensor,
    n_clusters: int,
    generator: torch.Generator,
    sample_weight: torch.Tensor | None = None,
    max_iter: int = 100,
    tol: float = 1e-4,
):
    """:func:`kmeans_blocks` on ``X (N, d)`` in memory: returns ``centers (K, d)`` and ``labels (N,)``."""
    return kmeans_blocks(lambda: (X,), n_clusters, generator, sample_weight, max_iter, tol)
