"""Posterior and fuzzy memberships, in log space (thesis Eqs. 4.4, 4.16–4.17; docs/concepts.md, "Conventions").

With ``ℓ_ik = log π_k + log N_c(x_i | θ_k)``:

- posterior  ``γ_ik = softmax_k(ℓ_ik)``                 (Eq. 4.4, with the π_k of Eq. 4.1)
- fuzzy      ``ψ_ik = softmax_k(ℓ_ik / (m - 1))``       (Eq. 4.17 with d²_ik = 1/exp(ℓ_ik))

``m = 2`` gives the posterior, ``m → 1⁺`` hard assignments, ``m > 2`` fuzzier ones; computed this
way ``m = 1.01`` is as safe as any other value.
"""

from __future__ import annotations

import math

import numpy as np
import torch

#: Log-memberships below ``log(tiny) + UNDERFLOW_MARGIN`` (about -700 in float64) give memberships of 0.
UNDERFLOW_MARGIN = 8.0


def _exp_without_underflow_(shifted: torch.Tensor) -> torch.Tensor:
    """``exp`` in place, with the results within ``e^8`` of the smallest normal number set to 0.

    The arguments are log-memberships (``≤ 0``). The CPU's ``exp`` takes a slow path for
    arguments from about -708 down, where its result is subnormal or zero: 1.6e6 such arguments
    took 9–87 ms against 1–2.5 ms for arguments of -705 and up, so a fit whose components are far
    apart in log-density (thin curved components) spent most of its E-step there
    (docs/design_measurements.md, "Memberships that underflow"). Clamping first keeps every
    argument on the fast path; the clamped entries, memberships below ``e^-700 ≈ 1e-304`` of
    their row's largest, are then set to 0. Where nothing is that small (one reduction tells,
    about 0.3 ms per ``(1e5, 16)`` E-step), the plain ``exp`` runs: the clamp and the mask would
    cost about 2 ms there.
    """
    floor = math.log(torch.finfo(shifted.dtype).tiny) + UNDERFLOW_MARGIN
    if not bool(shifted.amin() < floor):  # nothing underflows (one reduction): the plain exp
        return shifted.exp_()
    underflow = shifted < floor
    return shifted.clamp_min_(floor).exp_().masked_fill_(underflow, 0.0)


def log_sum_exp(values: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """``torch.logsumexp`` along ``dim``, its exponentials taken by :func:`_exp_without_underflow_`.

    ``torch.logsumexp`` takes the slow ``exp`` on terms far below their row's largest (4.5 ms for
    a ``(1e5, 16)`` tensor with gaps of a few nats, 18–22 ms with gaps of hundreds); terms below
    ``e^-700`` of the largest change the sum by less than 1e-300 of it and are left out. Rows whose
    largest entry is infinite give ``±inf`` as ``torch.logsumexp`` does, and NaN propagates.

    Parameters
    ----------
    values : torch.Tensor
    dim : int

    Returns
    -------
    torch.Tensor
        ``values`` reduced along ``dim``.
    """
    maximum = values.amax(dim=dim, keepdim=True)
    floor = math.log(torch.finfo(values.dtype).tiny) + UNDERFLOW_MARGIN
    if not bool(values.amin() < maximum.amin() + floor):  # no term underflows: torch's fused kernel
        return torch.logsumexp(values, dim=dim)
    shift = torch.where(torch.isfinite(maximum), maximum, torch.zeros_like(maximum))
    total = _exp_without_underflow_(values - shift).sum(dim=dim, keepdim=True)
    return (shift + total.log()).squeeze(dim)


def log_posterior(weighted_log_prob: torch.Tensor):
    """Log posterior memberships and the per-sample log mixture density.

    Parameters
    ----------
    weighted_log_prob : torch.Tensor of shape (N, K)
        ``log π_k + log p(x_i | θ_k)``.

    Returns
    -------
    log_resp : torch.Tensor of shape (N, K)
    log_prob_norm : torch.Tensor of shape (N,)
        ``log Σ_k π_k p(x_i | θ_k)``.
    """
    log_prob_norm = log_sum_exp(weighted_log_prob, dim=1)
    return weighted_log_prob - log_prob_norm[:, None], log_prob_norm


def log_fuzzy_memberships(weighted_log_prob: torch.Tensor, fuzziness: float) -> torch.Tensor:
    """Log fuzzy memberships ``log ψ_ik`` (Eq. 4.17) for fuzziness ``m > 1``.

    Parameters
    ----------
    weighted_log_prob : torch.Tensor of shape (N, K)
    fuzziness : float
        ``m > 1``.

    Returns
    -------
    torch.Tensor of shape (N, K)
    """
    if not fuzziness > 1.0:
        raise ValueError(f"fuzziness must be > 1, got {fuzziness!r}.")
    return torch.log_softmax(weighted_log_prob / (fuzziness - 1.0), dim=1)


def _host_memberships(weighted_log_prob: np.ndarray, fuzziness: float | None):
    """:func:`memberships` of an ndarray (a few rows, on the host): the same formulas, and the same
    rule for terms within ``e^8`` of the smallest normal number (they give 0)."""
    maximum = weighted_log_prob.max(axis=1, keepdims=True)
    shifted = weighted_log_prob - maximum
    floor = math.log(np.finfo(shifted.dtype).tiny) + UNDERFLOW_MARGIN

    def exp(values):
        if not values.min() < floor:
            return np.exp(values)
        return np.where(values < floor, 0.0, np.exp(np.maximum(values, floor)))

    with np.errstate(invalid="ignore"):  # NaN propagates, as in torch, without a warning
        if fuzziness is None:
            resp = exp(shifted)
            total = resp.sum(axis=1, keepdims=True)
            return resp / total, (maximum + np.log(total))[:, 0]
        log_prob_norm = maximum[:, 0] + np.log(exp(shifted).sum(axis=1))
        resp = exp(shifted * (1.0 / (fuzziness - 1.0)))
        return resp / resp.sum(axis=1, keepdims=True), log_prob_norm


def memberships(weighted_log_prob: torch.Tensor, fuzziness: float | None = None, overwrite: bool = False):
    """Memberships for the M-step and the per-sample log mixture density.

    Parameters
    ----------
    weighted_log_prob : torch.Tensor or ndarray of shape (N, K)
        Any memory layout; the outputs keep it. An ndarray (``partial_fit``'s one-sample batches
        on the host, where torch's dispatch costs more than the work) gives ndarrays.
    fuzziness : float or None
        ``None`` for the posterior γ, else the fuzziness ``m > 1`` of ψ.
    overwrite : bool
        Reuse ``weighted_log_prob``'s memory for the result (it is destroyed).

    Returns
    -------
    resp : torch.Tensor of shape (N, K)
        γ or ψ; each row sums to one.
    log_prob_norm : torch.Tensor of shape (N,)
        The log mixture density of each sample (independent of ``fuzziness``).
    """
    if fuzziness is not None and not fuzziness > 1.0:
        raise ValueError(f"fuzziness must be > 1, got {fuzziness!r}.")
    if isinstance(weighted_log_prob, np.ndarray):
        return _host_memberships(weighted_log_prob, fuzziness)
    maximum = weighted_log_prob.amax(dim=1, keepdim=True)
    shifted = weighted_log_prob.sub_(maximum) if overwrite else weighted_log_prob - maximum
    if fuzziness is None:
        resp = _exp_without_underflow_(shifted)
        total = resp.sum(dim=1, keepdim=True)
        log_prob_norm = (maximum + total.log()).squeeze(1)
        return resp.div_(total), log_prob_norm
    log_prob_norm = maximum.squeeze(1) + log_sum_exp(shifted, dim=1)
    # softmax(ℓ / (m - 1)): the row maximum of ℓ/(m-1) is maximum/(m-1), so exp(0) = 1 is the
    # largest term and the normaliser never vanishes, for any m > 1.
    resp = _exp_without_underflow_(shifted.mul_(1.0 / (fuzziness - 1.0)))
    return resp.div_(resp.sum(dim=1, keepdim=True)), log_prob_norm
