"""Trajectory-reproduction errors (thesis Eq. 8.1, named for what it computes)."""

from __future__ import annotations

import numpy as np
import torch


def _as_numpy(value, name: str | None = None) -> np.ndarray:
    """``value`` as a float ndarray; with ``name``, a finite one (the error names the argument)."""
    if isinstance(value, torch.Tensor):
        array = value.detach().cpu().numpy()
    elif name is not None and isinstance(value, (list, tuple)) and len({np.shape(item) for item in value}) > 1:
        raise ValueError(f"The items of {name} have different shapes {sorted({np.shape(item) for item in value})}: "
                         "align them on the reproduction's T time steps first (e.g. torchcgmm.pipeline.DTWAligner).")
    else:
        array = np.asarray(value, dtype=np.float64)
    if name is not None and not np.isfinite(array).all():
        raise ValueError(f"NaN or infinity in {name}: the error would be NaN; drop or repair those time steps.")
    return array


def mean_squared_norm_error(reproduction, demonstrations) -> float:
    """Thesis Eq. 8.1 (called RMS there): ``(1 / N T) Σ_n Σ_t ‖ŝ_t - s_{n,t}‖²``.

    Parameters
    ----------
    reproduction : array-like of shape (T, d_out)
        The regressed trajectory ŝ.
    demonstrations : array-like of shape (N, T, d_out), or (T, d_out) for one demo
        Time-aligned demonstrations s_n.

    Returns
    -------
    float
        A mean squared norm, in squared units of the data.
    """
    reproduction = _as_numpy(reproduction, "reproduction")
    demonstrations = _as_numpy(demonstrations, "demonstrations")
    if demonstrations.ndim == 2:
        demonstrations = demonstrations[None]
    if demonstrations.shape[1:] != reproduction.shape:
        raise ValueError(
            f"Demonstrations of shape {demonstrations.shape} do not match the reproduction {reproduction.shape}: "
            "pass (N, T, d_out) demos aligned on the reproduction's T time steps."
        )
    return float(np.mean(np.sum((demonstrations - reproduction[None]) ** 2, axis=-1)))


def root_mean_squared_norm_error(reproduction, demonstrations) -> float:
    """Square root of :func:`mean_squared_norm_error`, in the units of the data."""
    return float(np.sqrt(mean_squared_norm_error(reproduction, demonstrations)))


def neg_mean_squared_norm_error(estimator, X, y=None) -> float:
    """Scorer for ``GridSearchCV(scoring=...)``: minus Eq. 8.1 of the outputs predicted from the
    inputs of joint data ``X`` (or of ``(T=X, S=y)``), one sample per row."""
    T, S = estimator._split(X, y)
    prediction = _as_numpy(estimator.predict(T))
    return -float(np.mean(np.sum((_as_numpy(S) - prediction) ** 2, axis=-1)))
