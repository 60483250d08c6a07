"""Time one EM iteration side by side with scikit-learn (float64, CPU) and print the ratios.

    python recipes/benchmark_em.py
    python recipes/benchmark_em.py 'sizes=[[10000,3,6]]' repeats=2
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from sklearn.mixture import GaussianMixture as SklearnGaussianMixture
from tqdm import tqdm

from torchcgmm import CurvedGaussianMixture, GaussianMixture
from torchcgmm.apps.configs import register
from torchcgmm.evaluation import em_flops_per_iteration, paired_seconds_per_em_iteration, seconds_per_em_iteration

logger = logging.getLogger("benchmark_em")


def make_data(n_samples: int, n_features: int, n_components: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centers = rng.normal(scale=4.0, size=(n_components, n_features))
    labels = rng.integers(0, n_components, size=n_samples)
    return centers[labels] + rng.normal(size=(n_samples, n_features))


def run(cfg: DictConfig) -> list[dict]:
    rows = []
    timing = dict(short=cfg.short_iterations, long=cfg.long_iterations, repeats=cfg.repeats)
    for n_samples, n_features, n_components in tqdm(cfg.sizes, desc="sizes"):
        X = make_data(n_samples, n_features, n_components, cfg.random_state)
        common = dict(random_state=cfg.random_state)
        # scikit-learn on its own (interleaved, NumPy's BLAS threads still spinning after its fits slow
        # the next ones), then torchcgmm's three with their timed fits interleaved, so that a slow
        # phase of the machine falls on all of them.
        seconds = {"sklearn GMM": seconds_per_em_iteration(SklearnGaussianMixture(n_components, **common), X, **timing)}
        seconds |= paired_seconds_per_em_iteration({
            "torchcgmm GMM": GaussianMixture(n_components, **common),
            "CGMM thesis": CurvedGaussianMixture(n_components, frame_update="thesis", n_iter_no_change=None, **common),
            "CGMM profile": CurvedGaussianMixture(n_components, n_iter_no_change=None, **common),
        }, X, **timing)
        flops = em_flops_per_iteration(n_samples, n_features, n_components)
        rows.append(
            {
                "n_samples": n_samples, "n_features": n_features, "n_components": n_components,
                "seconds": seconds,
                "sklearn_over_gmm": seconds["sklearn GMM"] / seconds["torchcgmm GMM"],
                "cgmm_thesis_over_gmm": seconds["CGMM thesis"] / seconds["torchcgmm GMM"],
                "cgmm_profile_over_gmm": seconds["CGMM profile"] / seconds["torchcgmm GMM"],
                "gmm_gflops_per_second": flops / seconds["torchcgmm GMM"] / 1e9,
            }
        )
    return rows


def format_table(rows: list[dict]) -> str:
    header = (f"{'N':>8}{'d':>4}{'K':>4} | {'sklearn':>9}{'GMM':>9}{'CGMM-th':>9}{'CGMM-pr':>9} ms | "
              f"{'sk/GMM':>7}{'th/GMM':>7}{'pr/GMM':>7} | {'GMM GF/s':>8}")
    lines = [header, "-" * len(header)]
    for r in rows:
        s = {k: v * 1e3 for k, v in r["seconds"].items()}
        lines.append(
            f"{r['n_samples']:>8}{r['n_features']:>4}{r['n_components']:>4} | {s['sklearn GMM']:>9.2f}"
            f"{s['torchcgmm GMM']:>9.2f}{s['CGMM thesis']:>9.2f}{s['CGMM profile']:>9.2f} ms | "
            f"{r['sklearn_over_gmm']:>6.1f}x{r['cgmm_thesis_over_gmm']:>6.2f}x{r['cgmm_profile_over_gmm']:>6.2f}x | "
            f"{r['gmm_gflops_per_second']:>8.1f}"
        )
    return "\n".join(lines)


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="benchmark_em")
def main(cfg: DictConfig) -> None:
    logger.info("torch %s, %d threads", torch.__version__, torch.get_num_threads())
    rows = run(cfg)
    output = Path(HydraConfig.get().runtime.output_dir) / cfg.output
    output.write_text(json.dumps(rows, indent=2))
    print(format_table(rows))
    print(f"results: {output}")


if __name__ == "__main__":
    main()
