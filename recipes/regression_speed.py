"""Time CGMR / GMR prediction against the ``gmr`` package (1000 queries, K=10, d=10 by default), and
whole CGMR / GMR fits and predictions on the LASA shapes (each part timed).

    python recipes/regression_speed.py
    python recipes/regression_speed.py 'lasa.names=[GShape,Angle]' 'lasa.n_components=[3]'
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
from torchcgmm.datasets import lasa_names
from torchcgmm.experiments.regression import load_shape


def best_time(function, repeats: int) -> float:
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def lasa_fits(cfg: DictConfig) -> list[dict]:
    """``CGMR(CurvedGaussianMixture(K)).fit(demos)`` and its ``predict`` against the same with
    ``GMR(GaussianMixture(K))``, summed over the shapes, for each K of ``cfg.n_components``."""
    names = list(cfg.names) if cfg.names is not None else lasa_names()
    shapes = []
    for name in names:
        demos = load_shape(name, cfg.n_steps)
        shapes.append((demos[: cfg.n_train], demos[0][:, :1]))
    rows = []
    for K in cfg.n_components:
        seconds = dict.fromkeys(("cgmr_fit", "cgmr_predict", "gmr_fit", "gmr_predict"), 0.0)
        for train, t in shapes:
            for kind, regressor in (("cgmr", CGMR(CurvedGaussianMixture(K, random_state=0))),
                                    ("gmr", GMR(GaussianMixture(K, random_state=0)))):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ConvergenceWarning)
                    start = time.perf_counter()
                    regressor.fit(train)
                    fitted = time.perf_counter()
                    regressor.predict(t)
                    seconds[f"{kind}_fit"] += fitted - start
                    seconds[f"{kind}_predict"] += time.perf_counter() - fitted
        rows.append({"n_components": K, "n_shapes": len(shapes), **seconds})
    return rows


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
    return {"seconds": seconds, "newton_warned_unconverged": any(issubclass(w.category, ConvergenceWarning) for w in caught),
            "lasa": lasa_fits(cfg.lasa)}


def lasa_lines(rows: list[dict]) -> list[str]:
    """One line per K: both parts of CGMR and of GMR, and their ratio."""
    lines = []
    for row in rows:
        cgmr, gmr = row["cgmr_fit"] + row["cgmr_predict"], row["gmr_fit"] + row["gmr_predict"]
        shapes = f"{row['n_shapes']} shape" + ("s" if row["n_shapes"] != 1 else "")
        lines.append(f"LASA, {shapes}, K = {row['n_components']}: CGMR fit {row['cgmr_fit']:.2f} s + predict "
                     f"{1e3 * row['cgmr_predict']:.0f} ms, GMR fit {row['gmr_fit']:.2f} s + predict "
                     f"{1e3 * row['gmr_predict']:.0f} ms: CGMR / GMR = {cgmr / gmr:.2f}× (fit {row['cgmr_fit'] / row['gmr_fit']:.2f}×, "
                     f"predict {row['cgmr_predict'] / row['gmr_predict']:.2f}×)")
    return lines


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="regression_speed")
def main(cfg: DictConfig) -> None:
    result = run(cfg)
    base = result["seconds"]["gmr package GMR"]
    print(f"{cfg.n_queries} queries, K={cfg.n_components}, d={cfg.n_features}")
    for name, seconds in result["seconds"].items():
        print(f"{name:<18} {seconds * 1e3:8.2f} ms  ({seconds / base:5.2f}x the gmr package)")
    for line in lasa_lines(result["lasa"]):
        print(line)


if __name__ == "__main__":
    main()
