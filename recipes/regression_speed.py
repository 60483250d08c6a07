"""Time CGMR / GMR prediction against the ``gmr`` package (1000 queries, K=10, d=10 by default).

    python recipes/regression_speed.py
"""

from __future__ import annotations

import time
import warnings

import hydra
import numpy as np
from omegaconf import DictConfig
from sklearn.exceptions import ConvergenceWarning

from torchcgmm import CGMR, GMR, CurvedGaussianMixture, GaussianMixture
from torchcgmm.apps.configs import register


def best_time(function, repeats: int) -> float:
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def run(cfg: DictConfig) -> dict:
    from gmr import GMM as PackageGMM

    rng = np.random.default_rng(cfg.random_state)
    X = rng.normal(size=(5000, cfg.n_features)) + rng.integers(0, 4, size=(5000, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        cgmm = CurvedGaussianMixture(cfg.n_components, random_state=0, max_iter=10).fit(X)
        gmm = GaussianMixture(cfg.n_components, random_state=0).fit(X)
    reference = PackageGMM(cfg.n_components, priors=np.asarray(gmm.weights_), means=np.asarray(gmm.means_),
                           covariances=np.asarray(gmm.covariances_))
    T = rng.normal(size=(cfg.n_queries, 1))
    cgmr = CGMR(cgmm, prefit=True).fit(None)
    newton = CGMR(cgmm, prefit=True, solver="newton").fit(None)
    gmr = GMR(gmm, prefit=True).fit(None)
    seconds = {
        "gmr package GMR": best_time(lambda: reference.predict(np.array([0]), T), cfg.repeats),
        "torchcgmm GMR": best_time(lambda: gmr.predict(T), cfg.repeats),
        "CGMR exact": best_time(lambda: cgmr.predict(T), cfg.repeats),
        "CGMR newton": best_time(lambda: newton.predict(T), max(1, cfg.repeats // 3)),
    }
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        newton.predict(T)
    return {"seconds": seconds, "newton_warned_unconverged": any(issubclass(w.category, ConvergenceWarning) for w in caught)}


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="regression_speed")
def main(cfg: DictConfig) -> None:
    result = run(cfg)
    base = result["seconds"]["gmr package GMR"]
    print(f"{cfg.n_queries} queries, K={cfg.n_components}, d={cfg.n_features}")
    for name, seconds in result["seconds"].items():
        print(f"{name:<18} {seconds * 1e3:8.2f} ms  ({seconds / base:5.2f}x the gmr package)")


if __name__ == "__main__":
    main()
