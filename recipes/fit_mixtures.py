"""Fit CGMM and GMM on bundled (or your) curved data; print BIC and log-likelihood.

    python recipes/fit_mixtures.py                       # bundled bent clusters
    python recipes/fit_mixtures.py n_components=4 data.path=points.csv
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from torchcgmm.apps.configs import register
from torchcgmm.datasets import load_bent_clusters
from torchcgmm.evaluation import compare_mixtures

logger = logging.getLogger("fit_mixtures")


def load_data(cfg: DictConfig) -> np.ndarray:
    """The bundled bent clusters, or a CSV whose rows are samples."""
    if cfg.path is None:
        return load_bent_clusters()[0]
    path = Path(hydra.utils.to_absolute_path(cfg.path))
    if not path.is_file():
        raise FileNotFoundError(f"data.path={cfg.path!r}: no such file. Pass a CSV with one sample per row.")
    X = np.loadtxt(path, delimiter=cfg.delimiter, skiprows=cfg.skip_header, ndmin=2)
    return X if cfg.columns is None else X[:, list(cfg.columns)]


def run(cfg: DictConfig, output_dir: Path) -> list[dict]:
    """Fit every configured model, write ``results.json`` to ``output_dir``, return the rows."""
    X = load_data(cfg.data)
    models = {name: instantiate(spec) for name, spec in cfg.models.items()}
    rows = [report.as_dict() for report in compare_mixtures(X, models)]
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "results.json").write_text(json.dumps({"n_samples": len(X), "results": rows}, indent=2))
    return rows


def format_table(rows: list[dict]) -> str:
    header = f"{'model':<14}{'K':>3}{'BIC':>12}{'AIC':>12}{'mean LL':>10}{'iters':>7}{'conv':>6}{'s':>7}"
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(
            f"{r['model']:<14}{r['n_components']:>3}{r['bic']:>12.1f}{r['aic']:>12.1f}"
            f"{r['mean_log_likelihood']:>10.4f}{r['n_iter']:>7}{str(r['converged']):>6}{r['seconds']:>7.2f}"
        )
    return "\n".join(lines)


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="fit_mixtures")
def main(cfg: DictConfig) -> None:
    logger.info("config:\n%s", OmegaConf.to_yaml(cfg))
    output_dir = Path(HydraConfig.get().runtime.output_dir)
    rows = run(cfg, output_dir)
    print(format_table(rows))
    print(f"results: {output_dir / 'results.json'}")


if __name__ == "__main__":
    main()
