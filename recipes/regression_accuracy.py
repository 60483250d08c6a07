"""Thesis Ch. 8.3 regression benchmark on LASA handwriting (and synthetic trajectories).

    python recipes/regression_accuracy.py
    python recipes/regression_accuracy.py 'data.names=[GShape,Angle]' 'n_components=[3]'
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchcgmm.apps.configs import command_line, register
from torchcgmm.datasets import lasa_names
from torchcgmm.experiments import regression


def run(cfg: DictConfig, output_dir: Path, docs_dir: Path, command: str = "python recipes/regression_accuracy.py") -> dict:
    names = list(cfg.data.names) if cfg.data.names is not None else lasa_names()
    if cfg.data.synthetic:
        names.append("synthetic")
    rows, examples, predictions = [], {}, {}
    for name in tqdm(names, desc="shapes"):
        shape_rows, demos = regression.evaluate_shape(name, list(cfg.n_components), cfg.data.n_train,
                                                      cfg.data.n_steps, cfg.random_state, cfg.use_gmr_package,
                                                      None if cfg.bic_range is None else list(cfg.bic_range))
        rows += shape_rows
        if name in cfg.examples:
            K = 3 if 3 in cfg.n_components else cfg.n_components[0]
            examples[name] = demos
            predictions[name] = {}
            for method in ("CGMR-laplace", "GMR"):
                model = regression.methods(K, cfg.random_state)[method].fit(demos["train"])
                predictions[name][f"{method} K={K}"] = model.predict(demos["t"])
    summary = regression.summarise(rows)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "regression_results.json").write_text(json.dumps(
        {"rows": rows, "summary": summary, "config": OmegaConf.to_container(cfg)}, indent=2))
    (docs_dir / "figures").mkdir(parents=True, exist_ok=True)
    (docs_dir / "results").mkdir(parents=True, exist_ok=True)
    figures = {"Median held-out error against K (Fig. 8.9)": regression.plot_medians(rows, docs_dir / "figures" / "regression_medians.png")}
    if examples:
        figures["Reproductions (Figs. 8.10-8.11)"] = regression.plot_examples(examples, predictions, docs_dir / "figures" / "regression_examples.png")
    (docs_dir / "results" / "regression.md").write_text(regression.summary_markdown(rows, summary, figures, command))
    return {"rows": rows, "summary": summary}


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="regression_accuracy")
def main(cfg: DictConfig) -> None:
    docs_dir = Path(to_absolute_path(cfg.docs_dir))
    command = command_line("regression_accuracy")
    out = run(cfg, Path(HydraConfig.get().runtime.output_dir), docs_dir, command)
    for key, value in sorted(out["summary"]["median_test"].items()):
        print(f"median held-out error {key:<22} {value:8.3f}")
    for key, value in sorted(out["summary"]["wins_vs_gmr"].items()):
        print(f"{key:<22} beats GMR on {value} shapes (median x{out['summary']['median_ratio_vs_gmr'].get(key, float('nan')):.3f})")
    print(f"summary: {docs_dir / 'results' / 'regression.md'}")


if __name__ == "__main__":
    main()
