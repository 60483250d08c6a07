"""Seeded k-means++ and Lloyd's k-means in torch (initialisation of Alg. 2 and of the GMM).

All randomness comes from a CPU :class:`torch.Generator`, so a seed gives the same centres on
every device. Seeding is sequential in the number of centres by nature (each draw depends on the
previous ones); every step inside is batched over samples.
"""

from __future__ import annotations

import torch

from .._distributed import active, gather_values, global_rows, reduce_sum, row_offset


def squared_distances(X: torch.Tensor, centers: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean distances, clamped at 0.

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    centers : torch.Tensor of shape (K, d)

    Returns
    -------
    torch.Tensor of shape (N, K)
    """
    distances = (
        X.square().sum(dim=1, keepdim=True)
        - 2.0 * (X @ centers.T)
        + centers.square().sum(dim=1)[None, :]
    )
    return distances.clamp_min_(0.0)


def weighted_draw(probabilities: torch.Tensor, generator: torch.Generator, n: int = 1) -> torch.Tensor:
    """Indices drawn with replacement from unnormalised ``probabilities (N,)`` on the CPU."""
    # In a distributed fit every rank draws from the same generator over all the samples' weights.
    weights = gather_values(probabilities.detach()).to("cpu", torch.float64)
    if not bool(weights.sum() > 0):
        weights = torch.ones_like(weights)
    return torch.multinomial(weights, n, replacement=True, generator=generator)


def kmeans_plusplus(
    X: torch.Tensor,
    n_clusters: int,
    generator: torch.Generator,
    sample_weight: torch.Tensor | None = None,
    n_local_trials: int | None = None,
):
    """Greedy k-means++ seeding (Arthur & Vassilvitskii 2007, with scikit-learn's local trials).

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
    n_clusters : int
    generator : torch.Generator
        CPU generator for every draw.
    sample_weight : torch.Tensor of shape (N,), optional
    n_local_trials : int, optional
        Candidates per centre; default ``2 + int(log(K))``.

    Returns
    -------
    centers : torch.Tensor of shape (K, d)
    indices : torch.Tensor of shape (K,)
        Rows of ``X`` chosen as centres.
    """
    n_samples = X.shape[0]
    weights = torch.ones(n_samples, dtype=X.dtype, device=X.device) if sample_weight is None else sample_weight
    if n_local_trials is None:
        n_local_trials = 2 + int(torch.log(torch.tensor(float(n_clusters))).item())
    indices = torch.empty(n_clusters, dtype=torch.long, device=X.device)
    first = weighted_draw(weights, generator).to(X.device)
    indices[0] = first[0]
    centers = X.new_empty(n_clusters, X.shape[1])
    centers[0] = global_rows(X, first)[0]
    closest = squared_distances(X, centers[:1]).squeeze(1)
    for c in range(1, n_clusters):
        candidates = weighted_draw(weights * closest, generator, n_local_trials).to(X.device)
        candidate_rows = global_rows(X, candidates)
        candidate_distances = torch.minimum(closest[:, None], squared_distances(X, candidate_rows))
        candidate_potentials = reduce_sum((weights[:, None] * candidate_distances).sum(dim=0))
        best = int(torch.argmin(candidate_potentials))
        indices[c] = candidates[best]
        centers[c] = candidate_rows[best]
        closest = candidate_distances[:, best]
    return centers, indices


def kmeans(
    X: torch.Tensor,
    n_clusters: int,
    generator: torch.Generator,
    sample_weight: torch.Tensor | None = None,
    max_iter: int = 100,
    tol: float = 1e-4,
):
    """Lloyd's k-means from a k-means++ seeding.

    An empty cluster keeps its previous centre. Stops when the centres move less than
    ``tol`` times the mean per-feature variance of ``X`` (scikit-learn's criterion).

    Parameters
    ----------
    X : torch.Tensor of shape (N, d)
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
    weights = torch.ones(X.shape[0], dtype=X.dtype, device=X.device) if sample_weight is None else sample_weight
    centers, _ = kmeans_plusplus(X, n_clusters, generator, weights)
    if active() is None:
        threshold = tol * X.var(dim=0, unbiased=False).mean()
    else:  # the same two-pass variance over all the shards
        _, n_total = row_offset(X.shape[0], X.device)
        mean = reduce_sum(X.sum(dim=0)) / n_total
        threshold = tol * (reduce_sum((X - mean).square().sum(dim=0)) / n_total).mean()
    labels = squared_distances(X, centers).argmin(dim=1)
    for _ in range(max_iter):
        one_hot = torch.nn.functional.one_hot(labels, n_clusters).to(X.dtype) * weights[:, None]
        counts = reduce_sum(one_hot.sum(dim=0))
        sums = reduce_sum(one_hot.T @ X)
        updated = torch.where(counts[:, None] > 0, sums / counts.clamp_min(1e-300)[:, None], centers)
        shift = (updated - centers).square().sum()
        centers = updated
        labels = squared_distances(X, centers).argmin(dim=1)
        if bool(shift <= threshold):
            break
    return centers, labels
