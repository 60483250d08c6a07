"""Distributed and out-of-core fitting.

**Distributed** (torch.distributed, gloo on CPUs, NCCL on GPUs). Start one process per shard with
``torchrun``; each initialises the process group and fits its own rows::

    # fit_sharded.py — torchrun --nproc_per_node=2 fit_sharded.py
    import torch.distributed as dist
    from torchcgmm import CurvedGaussianMixture
    dist.init_process_group("gloo")                 # "nccl" with one GPU per rank
    X_shard = load_my_rows(rank=dist.get_rank())    # any split of the rows
    model = CurvedGaussianMixture(4, random_state=0).fit(X_shard)
    # every rank now holds the model of the union of the shards

Every sum over samples of the EM (memberships, moments, curved-space moments, hard-partition
counts, the log-likelihood, the k-means initialisation) is all-reduced; the k-means++ draws use
the shared seed over the all-gathered per-sample weights (one scalar per sample, never the data),
so the fit equals the single-process fit on the shards concatenated in rank order, up to the
rounding of the summation order (tests/mixture/test_distributed.py). ``predict``, ``score`` and ``partial_fit``
stay per-process. ``FuzzyGaussianMixture`` does not support it. ``with local():`` fits only the
local rows while a process group is up.
"""

from ._distributed import local

__all__ = ["local"]
