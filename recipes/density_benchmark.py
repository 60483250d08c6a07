"""Thesis Ch. 4 density experiments: BIC vs K, convergence, fuzziness; figures and a summary.

    python recipes/density_benchmark.py                            # default grid, a few minutes
    python recipes/density_benchmark.py experiment=ch4_density  # K = 1..10, 200 iterations
    python recipes/density_benchmark.py data=density_curved 'n_components=[2,3]'
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate, to_absolute_path
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchcgmm.apps.configs import command_line, register
from torchcgmm.datasets import load_density_dataset
from torchcgmm.experiments import density

logger = logging.getLogger("density_benchmark")


def run(cfg: DictConfig, output_dir: Path, docs_dir: Path, command: str = "python recipes/density_benchmark.py") -> dict:
    """Run the grid, write results (run dir), figures and the summary (docs dir)."""
    datasets = {name: load_density_dataset(name)[0] for name in cfg.data.names}
    models = {name: instantiate(spec) for name, spec in cfg.models.items()}
    total = sum(len([k for k in cfg.n_components if k <= len(X)]) for X in datasets.values()) * len(models)
    with tqdm(total=total, desc="BIC grid") as bar:
        rows = density.bic_grid(datasets, models, list(cfg.n_components), cfg.max_iter, progress=bar.update)
    best = density.best_rows(rows)
    fuzziness = {}
    for name in tqdm(list(cfg.fuzziness.datasets), desc="fuzziness"):
        if name not in datasets or "FE" not in models:
            continue
        K = best[(name, "FE")]["K"]
        base = models["FE"].set_params(n_components=K)
        fuzziness[name] = density.fuzziness_traces(datasets[name], base, list(cfg.fuzziness["values"]), cfg.fuzziness.max_iter)
    verdicts = density.claims(rows, fuzziness)
    output_dir.mkdir(parents=True, exist_ok=True)
    results = {"rows": rows, "fuzziness": fuzziness, "claims": verdicts, "config": OmegaConf.to_container(cfg)}
    (output_dir / "density_results.json").write_text(json.dumps(results, indent=2))
    with open(output_dir / "density_bic.csv", "w") as handle:
        handle.write("dataset,model,K,bic,mean_log_likelihood,n_iter,converged,seconds\n")
        for r in rows:
            handle.write(f"{r['dataset']},{r['model']},{r['K']},{r['bic']:.3f},{r['mean_log_likelihood']:.6f},"
                         f"{r['n_iter']},{r['converged']},{r['seconds']:.3f}\n")
    figures_dir, results_dir = docs_dir / "figures", docs_dir / "results"
    figures_dir.mkdir(parents=True, exist_ok=True)
    results_dir.mkdir(parents=True, exist_ok=True)
    figures = {
        "BIC against K (Fig. 4.1)": density.plot_bic(rows, figures_dir / "density_bic.png"),
        "Log-likelihood against iteration at the best K (Fig. 4.4)": density.plot_convergence(rows, figures_dir / "density_convergence.png"),
        "CGMM convergence against fuzziness (Fig. 4.5)": density.plot_fuzziness(fuzziness, figures_dir / "density_fuzziness.png"),
    }
    (results_dir / "density.md").write_text(density.summary_markdown(rows, fuzziness, verdicts, figures, command))
    return results


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="density_benchmark")
def main(cfg: DictConfig) -> None:
    output_dir = Path(HydraConfig.get().runtime.output_dir)
    command = command_line("density_benchmark")
    results = run(cfg, output_dir, Path(to_absolute_path(cfg.docs_dir)), command.strip())
    for dataset, verdict in results["claims"]["bic"].items():
        margins = ", ".join(f"K={k}: {m:+.0f}" for k, m in verdict["margin_per_K"].items())
        print(f"BIC claim {dataset:<14} {'held' if verdict['held'] else 'NOT held':<9} {margins}")
    for dataset, verdict in results["claims"]["fuzziness"].items():
        print(f"fuzziness {dataset:<14} m={verdict['m']:g}: {verdict['iterations_m']} it. vs posterior "
              f"{verdict['iterations_posterior']} it. -> {'held' if verdict['held'] else 'NOT held'}")
    print(f"results: {output_dir}; summary: {Path(to_absolute_path(cfg.docs_dir)) / 'results' / 'density.md'}")


if __name__ == "__main__":
    main()
