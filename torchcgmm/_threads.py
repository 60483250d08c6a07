"""Intra-op threads for small problems: one thread where the pool costs more than it gives.

On small tensors PyTorch's intra-op thread pool synchronises more than it computes, and when
another process holds a core its threads wait at every parallel region for one that is not
running. Measured on 2 cores: three ``CurvedGaussianMixture(3, max_iter=30)`` fits on the
bundled bent clusters took 0.23 s with 2 threads and with 1 on a quiet machine, and 0.69 s
(2 threads) against 0.23 s (1 thread) beside one busy-looping process. At 100,000 × 10, K = 16
two threads are 1.3–1.6× faster, so large fits keep them (``docs/performance.md``).
"""

from __future__ import annotations

from contextlib import contextmanager

import torch

#: Work ``N × (d + d(d+1)/2) × K`` below which fitting runs on one intra-op thread (at 10,000 × 3,
#: K = 6, work 540,000, two threads gave the same time as one).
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
