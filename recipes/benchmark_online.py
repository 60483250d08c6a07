"""partial_fit throughput (sequential Alg. 4 and mini-batch) and peak memory while streaming.

    python recipes/benchmark_online.py
"""

from __future__ import annotations

import copy
import json
import resource
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchcgmm import CurvedGaussianMixture, GaussianMixture
from torchcgmm.apps.configs import register


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run(cfg: DictConfig) -> dict:
    rng = np.random.default_rng(cfg.random_state)
    centers = rng.normal(scale=4.0, size=(cfg.n_components, cfg.n_features))

    def chunk(n):
        return torch.as_tensor(centers[rng.integers(0, cfg.n_components, n)] + rng.normal(size=(n, cfg.n_features)))

    model_rows = chunk(5000)
    model = CurvedGaussianMixture(cfg.n_components, frame_update="thesis", max_iter=20,
                                  random_state=cfg.random_state).fit(model_rows)
    X = chunk(cfg.sequential_samples)
    sequential_rate = 0.0
    for _ in range(cfg.timing_repeats):  # the best run: a shared 2-core machine's slow phases fall on single runs
        sequential = copy.deepcopy(model).set_params(batch_size=1)
        start = time.perf_counter()
        sequential.partial_fit(X)
        sequential_rate = max(sequential_rate, len(X) / (time.perf_counter() - start))

    # A stream: one partial_fit call per sample, the CGMM beside torchcgmm's GaussianMixture
    # (its direct update) fitted on the same rows, their runs interleaved.
    per_call = {"cgmm": 0.0, "gmm": 0.0}
    flat = GaussianMixture(cfg.n_components, random_state=cfg.random_state).fit(model_rows)
    X = chunk(cfg.per_call_samples)
    for _ in range(cfg.timing_repeats):
        for name, fitted in (("cgmm", model), ("gmm", flat)):
            streaming = copy.deepcopy(fitted)
            start = time.perf_counter()
            for row in X:
                streaming.partial_fit(row[None])
            per_call[name] = max(per_call[name], len(X) / (time.perf_counter() - start))

    batched = copy.deepcopy(model).set_params(batch_size=cfg.minibatch_size)
    streamed, rates, peaks = 0, [], []
    for target in cfg.minibatch_samples:
        start, absorbed = time.perf_counter(), 0
        while streamed < target:
            n = min(cfg.chunk, target - streamed)
            batched.partial_fit(chunk(n))
            streamed += n
            absorbed += n
        rates.append(absorbed / (time.perf_counter() - start))
        peaks.append(peak_rss_mib())
    return {
        "n_features": cfg.n_features, "n_components": cfg.n_components,
        "sequential_samples_per_second": sequential_rate,
        "per_call_samples_per_second": per_call,
        "minibatch_size": cfg.minibatch_size,
        "minibatch_samples_per_second": rates,
        "samples_streamed": list(cfg.minibatch_samples),
        "peak_rss_mib": peaks,
        "state_bytes": int(sum(getattr(batched, n).element_size() * getattr(batched, n).numel()
                               for n in batched._parameter_names + batched._statistic_names)),
    }


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="benchmark_online")
def main(cfg: DictConfig) -> None:
    result = run(cfg)
    (Path(HydraConfig.get().runtime.output_dir) / cfg.output).write_text(json.dumps(result, indent=2))
    print(f"d={result['n_features']} K={result['n_components']}")
    print(f"sequential (batch_size=1): {result['sequential_samples_per_second']:,.0f} samples/s (target 2,000)")
    rates = result["per_call_samples_per_second"]
    print(f"one sample per call: CGMM {rates['cgmm']:,.0f} samples/s, GMM {rates['gmm']:,.0f} "
          f"({rates['cgmm'] / rates['gmm']:.2f}x the GMM's rate)")
    for n, rate, peak in zip(result["samples_streamed"], result["minibatch_samples_per_second"], result["peak_rss_mib"]):
        print(f"mini-batch {result['minibatch_size']}: {rate:,.0f} samples/s (target 100,000); "
              f"peak RSS {peak:.0f} MiB after {n:,} samples")
    print(f"state kept: {result['state_bytes']} bytes")


if __name__ == "__main__":
    main()
