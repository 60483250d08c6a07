"""Validation of demonstration lists shared by the pipeline stages."""

from __future__ import annotations

import numpy as np
import torch


def _as_demos(demos, name: str = "demos") -> list[np.ndarray]:
    """A list of finite 2-D float arrays (T_i, D) from a list or an (n, T, D) array."""
    if isinstance(demos, torch.Tensor):
        demos = demos.detach().cpu().numpy()
    if isinstance(demos, np.ndarray):
        if demos.ndim != 3:
            raise ValueError(f"{name} must be a list of (T_i, D) arrays or an (n, T, D) array; got an array of "
                             f"shape {demos.shape}.")
        demos = list(demos)
    if not isinstance(demos, (list, tuple)) or len(demos) == 0:
        raise ValueError(f"{name} must be a non-empty list of (T_i, D) arrays.")
    out = []
    for i, demo in enumerate(demos):
        demo = np.asarray(demo.detach().cpu().numpy() if isinstance(demo, torch.Tensor) else demo, dtype=np.float64)
        if demo.ndim != 2 or demo.shape[0] < 2:
            raise ValueError(f"{name}[{i}] must be a (T, D) array with T >= 2; got shape {demo.shape}.")
        if not np.isfinite(demo).all():
            raise ValueError(f"{name}[{i}] contains NaN or infinity; clean or drop that demonstration.")
        out.append(demo)
    widths = {demo.shape[1] for demo in out}
    if len(widths) != 1:
        raise ValueError(f"{name} have different widths {sorted(widths)}; every demo must have the same D.")
    return out
