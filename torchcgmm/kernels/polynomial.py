"""Batched real roots of cubics (closed form), shared by the FGMM projection and CGMR's ridge."""

from __future__ import annotations

import math

import torch


def _real_cbrt(value: torch.Tensor) -> torch.Tensor:
    return torch.copysign(value.abs().pow(1.0 / 3.0), value)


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
    tiny = torch.finfo(c3.dtype).eps
    scale = (c2.abs() + c1.abs()).add_(c0.abs()).add_(torch.finfo(c3.dtype).tiny)
    cubic = c3.abs() > tiny * scale
    a = torch.where(cubic, c3, torch.ones_like(c3))
    inverse = 1.0 / a
    b, c, d = c2 * inverse, c1 * inverse, c0 * inverse
    # Depressed cubic u³ + p u + q = 0 with x = u - b/3.
    b3 = b / 3.0
    p = c - b * b3
    q = ((2.0 / 3.0) * b3.square() - c / 3.0).mul_(b).add_(d)
    half_q = q / 2.0
    discriminant = half_q.square().add_((p / 3.0).pow(3))
    root = discriminant.clamp_min(0.0).sqrt()
    one = _real_cbrt(root - half_q).add_(_real_cbrt(-half_q - root))
    safe_p = torch.where(p < 0, p, -1.0)
    radius = 2.0 * (-safe_p / 3.0).sqrt()
    angle = torch.arccos(((1.5 * q) / safe_p * (-3.0 / safe_p).sqrt()).clamp_(-1.0, 1.0)) / 3.0
    shifts = torch.tensor([0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0], dtype=c3.dtype, device=c3.device)
    three = radius[..., None] * torch.cos(angle[..., None] - shifts)
    roots = torch.where((discriminant > 0)[..., None], one[..., None], three).sub_(b3[..., None])
    linear = -c0 / torch.where(c1.abs() > 0, c1, torch.ones_like(c1))
    roots = torch.where(cubic[..., None] & torch.isfinite(roots), roots, linear[..., None])
    C3, C2, C1, C0 = (v[..., None] for v in (c3, c2, c1, c0))
    for _ in range(polish):
        value = ((C3 * roots + C2) * roots + C1) * roots + C0
        slope = (3.0 * C3 * roots + 2.0 * C2) * roots + C1
        usable = slope.abs() > tiny * (slope.abs() + value.abs() + torch.finfo(c3.dtype).tiny)
        roots = roots - torch.where(usable, value / torch.where(usable, slope, torch.ones_like(slope)), 0.0)
    return roots
