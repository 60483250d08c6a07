"""Intra-op threads for small problems: one thread where the pool costs more than it gives.

On small tensors PyTorch's intra-op thread pool synchronises more than it computes, and when
another process holds a core its threads wait at every parallel region for one that is not
running. Large fits keep the pool, where two threads pay (the measurements: docs/design_measurements.md).
"""

from __future__ import annotations

from contextlib import contextmanager

import torch

#: Work ``N × (d + d(d+1)/2) × K`` below which fitting runs on one intra-op thread.
SMALL_WORK = 1_000_000


def fit_work(X, n_components: int) -> float | None:
    """``N × (d + d(d+1)/2) × K`` of an array or tensor ``X (N, d)``; None for other inputs (chunks)."""
    shape = getattr(X, "shape", None)
    if shape is None or len(shape) != 2:
        return None
    n_samples, n_features = int(shape[0]), int(shape[1])
    return float(n_samples) * (n_features + n_features * (n_features + 1) // 2) * max(int(n_components), 1)


@contextmanager
def threads_for(work: float | None):
    """Run the block on one intra-op thread when ``work`` is below :data:`SMALL_WORK` (restored after)."""
    previous = torch.get_num_threads()
    if work is None or work >= SMALL_WORK or previous == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
