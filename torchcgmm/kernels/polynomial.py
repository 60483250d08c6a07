"""Batched real roots of cubics (closed form), shared by the FGMM projection and CGMR's ridge."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

#: cos(θ - 2πj/3) = w_0j cos θ + w_1j sin θ for j = 0, 1, 2.
_THREE_ROOT_WEIGHTS = torch.tensor([[1.0, -0.5, -0.5], [0.0, 0.5 * math.sqrt(3.0), -0.5 * math.sqrt(3.0)]],
                                   dtype=torch.float64)


def _real_cbrt(value: torch.Tensor) -> torch.Tensor:
    # exp(log|x| / 3) costs a third of pow(|x|, 1/3); the callers polish the roots by Newton steps.
    return torch.copysign(value.abs().log_().div_(3.0).exp_(), value)


class _DepressedCubic(NamedTuple):
    """``c3 x³ + c2 x² + c1 x + c0`` as ``u³ + p u + q = 0`` with ``x = u - b/3``."""

    cubic: torch.Tensor  # where c3 is not negligible
    b3: torch.Tensor  # b / 3
    p: torch.Tensor
    q: torch.Tensor
    discriminant: torch.Tensor  # (q/2)² + (p/3)³: one real root where > 0, three otherwise
    linear: torch.Tensor  # -c0 / c1, the root used where c3 is negligible


def _depressed(c3, c2, c1, c0) -> _DepressedCubic:
    tiny = torch.finfo(c3.dtype).eps
    scale = (c2.abs() + c1.abs()).add_(c0.abs()).add_(torch.finfo(c3.dtype).tiny)
    cubic = c3.abs() > tiny * scale
    # Normalised by c3 in c3's own shape (a coefficient constant along a batch axis stays so);
    # where c3 is negligible the normal form may overflow, and the linear root replaces its roots
    # (:func:`_polish`).
    inverse = 1.0 / torch.where(c3 != 0, c3, 1.0)
    b, c, d = c2 * inverse, c1 * inverse, c0 * inverse
    b3 = b / 3.0
    p = c - b * b3
    q = ((2.0 / 3.0) * b3.square() - c / 3.0).mul_(b).add_(d)
    discriminant = (q / 2.0).square().add_((p / 3.0).pow(3))
    linear = -c0 / torch.where(c1 != 0, c1, 1.0)
    return _DepressedCubic(cubic, b3, p, q, discriminant, linear)


def _cardano(cubic: _DepressedCubic) -> torch.Tensor:
    """The real root ``u + v`` where the discriminant is positive: ``u³ = -q/2 - sign(q)√Δ`` (the
    larger cube, no cancellation) and ``v = -p / (3u)`` (as ``uv = -p/3``): one cube root."""
    half_q = cubic.q / 2.0
    root = cubic.discriminant.clamp_min(0.0).sqrt()
    large = _real_cbrt(torch.copysign(root, half_q).add_(half_q).neg_())
    return large - (cubic.p / 3.0) / torch.where(large != 0, large, torch.ones_like(large))


def _trigonometric(cubic: _DepressedCubic) -> tuple[torch.Tensor, torch.Tensor]:
    """``2√(-p/3) cos θ`` and ``2√(-p/3) sin θ`` for the three real roots
    ``2√(-p/3) cos(θ - 2πj/3)``, ``j = 0, 1, 2`` (largest, middle, smallest; θ ∈ [0, π/3])."""
    safe_p = torch.where(cubic.p < 0, cubic.p, -1.0)
    radius = 2.0 * (-safe_p / 3.0).sqrt()
    angle = torch.arccos(((1.5 * cubic.q) / safe_p * (-3.0 / safe_p).sqrt()).clamp_(-1.0, 1.0)) / 3.0
    return radius * angle.cos(), radius * angle.sin()


def _polish(roots: torch.Tensor, coefficients, cubic: _DepressedCubic, steps: int) -> torch.Tensor:
    """The linear root where ``c3`` is negligible (or the closed form is not finite), then ``steps``
    Newton steps; ``coefficients`` and ``cubic`` broadcast against ``roots``."""
    C3, C2, C1, C0 = coefficients
    limit = 1.0 / torch.finfo(roots.dtype).eps
    # |roots| < ∞ where the cubic term counts, and never elsewhere (NaN compares false).
    roots = torch.where(roots.abs() < torch.where(cubic.cubic, math.inf, 0.0), roots, cubic.linear)
    for _ in range(steps):
        value = ((C3 * roots + C2) * roots + C1) * roots + C0
        slope = (3.0 * C3 * roots + 2.0 * C2) * roots + C1
        # A step is taken where the slope is usable: |value / slope| < 1/eps (a zero or negligible
        # slope gives ±∞ or NaN, which compare false).
        step = value.div_(slope)
        roots = roots - torch.where(step.abs() < limit, step, 0.0)
    return roots


def cubic_real_roots(c3: torch.Tensor, c2: torch.Tensor, c1: torch.Tensor, c0: torch.Tensor, polish: int = 1):
    """Candidate real roots of ``c3 x³ + c2 x² + c1 x + c0 = 0``, elementwise over a batch.

    Cardano's formula where the cubic has one real root, the trigonometric form where it has
    three; every candidate is polished by ``polish`` Newton steps. Where ``c3`` is negligible the
    root of the remaining linear part ``c1 x + c0`` is used instead, so the result is finite
    whenever ``c1 ≠ 0`` or the cubic is well posed.

    Parameters
    ----------
    c3, c2, c1, c0 : torch.Tensor, broadcastable to a common shape (...)
        Coefficients that are constant along some batch axes may keep size 1 there (the work on
        them is then done once).

    Returns
    -------
    torch.Tensor of shape (..., 3)
        Three real candidates (a single real root is repeated); pick the one that suits the
        caller (e.g. the lowest cost).
    """
    cubic = _depressed(c3, c2, c1, c0)
    cosine, sine = _trigonometric(cubic)
    weights = _THREE_ROOT_WEIGHTS.to(dtype=c3.dtype, device=c3.device)
    three = torch.addcmul(cosine[..., None] * weights[0], sine[..., None], weights[1])
    roots = torch.where((cubic.discriminant > 0)[..., None], _cardano(cubic)[..., None], three)
    roots = roots.sub_(cubic.b3[..., None])
    last = _DepressedCubic(*(value[..., None] for value in cubic))
    return _polish(roots, [value[..., None] for value in (c3, c2, c1, c0)], last, polish)


def cubic_outer_roots(c3: torch.Tensor, c2: torch.Tensor, c1: torch.Tensor, c0: torch.Tensor, polish: int = 1):
    """The largest and the smallest real root of ``c3 x³ + c2 x² + c1 x + c0 = 0`` (the same root
    twice where there is one), elementwise over a batch.

    Where the cubic is the derivative of a quartic with a positive leading coefficient (``c3 > 0``),
    the quartic's global minimum is at one of the two: the middle root is a local maximum. Asking
    for two candidates instead of :func:`cubic_real_roots`' three spares a third of the work, and
    stacking them first keeps every operation on the batch's own contiguous shape.

    Parameters
    ----------
    c3, c2, c1, c0 : torch.Tensor, broadcastable to a common shape (...)
    polish : int
        Newton steps on each root.

    Returns
    -------
    torch.Tensor of shape (2, ...)
        The largest root, then the smallest; where ``c3`` is negligible, the root of ``c1 x + c0``
        twice.
    """
    cubic = _depressed(c3, c2, c1, c0)
    cosine, sine = _trigonometric(cubic)
    one = _cardano(cubic)
    half_sine = (0.5 * math.sqrt(3.0)) * sine
    largest = torch.where(cubic.discriminant > 0, one, cosine)
    smallest = torch.where(cubic.discriminant > 0, one, half_sine.add_(0.5 * cosine).neg_())
    roots = torch.stack([largest, smallest]).sub_(cubic.b3)
    return _polish(roots, (c3, c2, c1, c0), cubic, polish)
