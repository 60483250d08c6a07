"""Which components hold two clusters: the screen of the split-and-merge moves.

A component that EM left holding two clusters spans the gap between them, so its samples are
bimodal along some axis of its frame. Two univariate Gaussians against one on each axis
(:func:`axis_split_gains`, a few dozen batched EM steps on ``(K d, n)`` numbers) say how much a
split along that axis gains, in nats, for every component at once; only the components it flags
need the estimator's own one- and two-component fits.
"""

from __future__ import annotations

import math

import torch

#: EM steps of the two-Gaussian fit on each component's projections.
SCREEN_ITERATIONS = 30

#: Each univariate Gaussian's variance is at least this share of its component's (a spike on a
#: few tied samples would otherwise gain without bound).
SCREEN_VARIANCE_FLOOR = 1e-3


def eigen_coordinates(X: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Coordinates of padded partitions in each one's weighted covariance eigenbasis.

    Parameters
    ----------
    X : torch.Tensor of shape (K, n, d)
        Each component's rows (padding rows anywhere, with weight 0).
    weights : torch.Tensor of shape (K, n)
        Sample weights, 0 on padding.

    Returns
    -------
    torch.Tensor of shape (K, n, d)
        ``(x - mean) V`` (0 on padding).
    """
    total = weights.sum(dim=1, keepdim=True).clamp_min(torch.finfo(X.dtype).tiny)
    mean = (weights[..., None] * X).sum(dim=1, keepdim=True) / total[..., None]
    centred = (X - mean) * (weights[..., None] > 0)
    covariance = (centred * weights[..., None]).mT @ centred / total[..., None]
    return centred @ torch.linalg.eigh(covariance)[1]


def axis_split_gains(coordinates: torch.Tensor, weights: torch.Tensor, n_iter: int = SCREEN_ITERATIONS) -> torch.Tensor:
    """The largest :func:`bimodal_split_gains` over each partition's coordinate axes.

    Each axis is standardised (weighted mean 0, variance 1) first. In a curved component's own
    unbent coordinates ``z = u + a u_1²`` a bent cluster is Gaussian on every axis, and two
    clusters that one component spans are bimodal on some axis.

    Parameters
    ----------
    coordinates : torch.Tensor of shape (K, n, d)
    weights : torch.Tensor of shape (K, n)
        Sample weights, 0 on padding.
    n_iter : int

    Returns
    -------
    torch.Tensor of shape (K,)
    """
    n_components, n_rows, n_features = coordinates.shape
    total = weights.sum(dim=1, keepdim=True).clamp_min(torch.finfo(coordinates.dtype).tiny)[..., None]
    mean = (weights[..., None] * coordinates).sum(dim=1, keepdim=True) / total
    centred = (coordinates - mean) * (weights[..., None] > 0)
    spread = ((weights[..., None] * centred.square()).sum(dim=1, keepdim=True) / total).sqrt()
    standard = centred / spread.clamp_min(torch.finfo(coordinates.dtype).tiny)
    by_axis = standard.permute(0, 2, 1).reshape(n_components * n_features, n_rows)
    gains = bimodal_split_gains(by_axis, weights.repeat_interleave(n_features, dim=0), n_iter)
    return gains.reshape(n_components, n_features).amax(dim=1)


def bimodal_split_gains(projections: torch.Tensor, weights: torch.Tensor,
                        n_iter: int = SCREEN_ITERATIONS) -> torch.Tensor:
    """Log-likelihood gained by two univariate Gaussians over one, for every row of projections.

    EM from the split at 0 (each side's weighted share, mean and variance), ``n_iter`` steps, each variance floored at :data:`SCREEN_VARIANCE_FLOOR`; the one-Gaussian fit is the
    maximum-likelihood one (the projections are standardised, so its log-likelihood per unit
    weight is ``-½ (1 + log 2π)``).

    Parameters
    ----------
    projections : torch.Tensor of shape (K, n)
        Standardised: weighted mean 0, variance 1.
    weights : torch.Tensor of shape (K, n)
        Sample weights, 0 on padding.
    n_iter : int

    Returns
    -------
    torch.Tensor of shape (K,)
        ``Σ_n w_n [log p_2(t_n) - log p_1(t_n)]`` in nats (EM never lowers it, so it is at least
        the gain of the split at 0).
    """
    t = projections
    tiny = torch.finfo(t.dtype).tiny
    log_norm = 0.5 * math.log(2.0 * math.pi)
    upper = (t >= 0).to(t.dtype)  # the second Gaussian's memberships, from the split at 0
    for _ in range(n_iter + 1):
        log_probs = []
        for resp in (1.0 - upper, upper):  # (K, n) each: the two Gaussians' M-step and log-densities
            weighted = weights * resp
            mass = weighted.sum(dim=1, keepdim=True).clamp_min(tiny)
            mean = (weighted * t).sum(dim=1, keepdim=True) / mass
            deviation = (t - mean).square_()
            variance = ((weighted * deviation).sum(dim=1, keepdim=True) / mass).clamp_min(SCREEN_VARIANCE_FLOOR)
            share = mass / weights.sum(dim=1, keepdim=True).clamp_min(tiny)
            log_probs.append(deviation.div_(variance).mul_(-0.5).add_(share.log() - 0.5 * variance.log() - log_norm))
        log_two = torch.logaddexp(*log_probs)  # (K, n)
        upper = (log_probs[1] - log_two).exp_()
    log_one = -0.5 * t.square() - log_norm
    return (weights * (log_two - log_one)).sum(dim=1)
