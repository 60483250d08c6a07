"""Run under torchrun by test_distributed.py: fit on this rank's shard, rank 0 saves the parameters."""

import sys

import numpy as np
import torch
import torch.distributed as dist

# Shared with the test: models and data.
from distributed_cases import CASES, case_data  # noqa: E402

from torchcgmm import CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture
from torchcgmm.distributed import local


def main(out_path: str) -> None:
    dist.init_process_group("gloo")
    rank, world = dist.get_rank(), dist.get_world_size()
    results = {}
    for name, factory in CASES.items():
        X = case_data(name)
        bounds = np.linspace(0, len(X), world + 1).astype(int)
        bounds[1] += 37  # uneven shards
        model = factory().fit(X[bounds[rank]:bounds[rank + 1]])
        for attribute in model._parameter_names + ("lower_bound_", "n_iter_", "n_samples_seen_") + (
                ("feature_mean_", "feature_scale_") if hasattr(model, "feature_scale_") else ()):
            value = getattr(model, attribute)
            results[f"{name}/{attribute}"] = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
    try:
        FuzzyGaussianMixture(2).fit(case_data("gmm"))
        results["fgmm_error"] = np.asarray("")
    except NotImplementedError as exc:
        results["fgmm_error"] = np.asarray(str(exc))
    try:
        CurvedGaussianMixture(2, split_merge=1).fit(case_data("gmm"))
        results["split_merge_error"] = np.asarray("")
    except NotImplementedError as exc:
        results["split_merge_error"] = np.asarray(str(exc))
    bad = case_data("gmm")[:200].copy()
    if rank == 1:
        bad[3, 1] = np.nan
    try:  # one rank's invalid shard stops every rank, none hangs
        GaussianMixture(2, random_state=0).fit(bad)
        results["bad_shard_error"] = np.asarray("")
    except ValueError as exc:
        results["bad_shard_error"] = np.asarray(str(exc))
    try:
        from torchcgmm.datasets import chunks

        GaussianMixture(2).fit(chunks(case_data("gmm"), 100))
        results["chunks_error"] = np.asarray("")
    except NotImplementedError as exc:
        results["chunks_error"] = np.asarray(str(exc))
    with local():  # a local fit while the group is up
        results["local/n_samples_seen_"] = np.asarray(GaussianMixture(2, random_state=0).fit(
            case_data("gmm")[:100]).n_samples_seen_)
    if rank == 0:
        np.savez(out_path, **results)
    dist.barrier()
    dist.destroy_process_group()


if __name__ == "__main__":
    main(sys.argv[1])
