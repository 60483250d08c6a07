"""Thesis Ch. 5 online learning: RL curves (Figs. 5.4–5.5), likelihood tables (5.1–5.3), storage.

    python recipes/online_learning.py
    python recipes/online_learning.py 'fuzziness=[null,1.2]' 'data.names=[glyph_6]'
"""

from __future__ import annotations

import json
import logging
import statistics
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate, to_absolute_path
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchcgmm.apps.configs import command_line, register
from torchcgmm.experiments import online

logger = logging.getLogger("online_learning")


def run(cfg: DictConfig, output_dir: Path, docs_dir: Path, command: str = "python recipes/online_learning.py") -> dict:
    jobs = []
    for name in cfg.data.names:
        for model_name, spec in cfg.models.items():
            fuzzy = "fuzziness" in instantiate(spec).get_params()
            jobs += [(name, model_name, value) for value in (list(cfg.fuzziness) if fuzzy else [None])]
    splits = {name: online.split(name, cfg.data.new_fraction, cfg.random_state) for name in cfg.data.names}
    results = {}
    for name, model_name, value in tqdm(jobs, desc="online runs"):
        model = instantiate(cfg.models[model_name]).set_params(n_components=cfg.n_components)
        label = "posterior" if value is None else f"m={value:g}"
        if "fuzziness" in model.get_params():
            model.set_params(fuzziness=value)
        history, new = splits[name]
        results[(name, model_name, label)] = online.online_run(model, history, new, cfg.record_every)
    verdicts = online.claims(results)
    # Where a verdict may hang on the initialisation: the same runs over several seeds.
    spreads = {}
    for name in [n for n in cfg.seed_check.names if n in cfg.data.names]:
        for model_name, spec in tqdm(cfg.models.items(), desc=f"seed check {name}"):
            model = instantiate(spec).set_params(n_components=cfg.n_components)
            if "fuzziness" in model.get_params():
                model.set_params(fuzziness=None)
            spreads[(name, model_name)] = online.seed_spread(model, *splits[name], range(cfg.seed_check.n_seeds),
                                                             cfg.record_every)
    output_dir.mkdir(parents=True, exist_ok=True)
    serialisable = {"/".join(key): run for key, run in results.items()}
    (output_dir / "online_results.json").write_text(json.dumps(
        {"runs": serialisable, "claims": verdicts, "seed_check": {"/".join(key): v._asdict() for key, v in spreads.items()},
         "config": OmegaConf.to_container(cfg)}, indent=2))
    (docs_dir / "figures").mkdir(parents=True, exist_ok=True)
    (docs_dir / "results").mkdir(parents=True, exist_ok=True)
    figure = online.plot_rl(results, docs_dir / "figures" / "online_rl.png")
    (docs_dir / "results" / "online.md").write_text(online.summary_markdown(results, verdicts, figure, command, spreads))
    return {"runs": results, "claims": verdicts, "seed_check": spreads}


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="online_learning")
def main(cfg: DictConfig) -> None:
    command = command_line("online_learning")
    docs_dir = Path(to_absolute_path(cfg.docs_dir))
    out = run(cfg, Path(HydraConfig.get().runtime.output_dir), docs_dir, command)
    for key, verdict in out["claims"].items():
        print(f"{key:<34} RL(X_new) {verdict['rl_new']:6.3f} (>= {verdict['threshold']}: "
              f"{'held' if verdict['rl_new_held'] else 'NOT held'}), dL(X_his) {verdict['history_change']:+.3f} "
              f"(batch {verdict['batch_history_change']:+.3f})")
    for (name, model_name), check in out["seed_check"].items():
        for reference, values in (("Θ_all", check.rl_new), ("warm refit", check.rl_new_warm_refit)):
            print(f"seed check {name}/{model_name:<24} RL(X_new) against {reference:<10} median "
                  f"{statistics.median(values):6.3f} over {len(values)} seeds (min {min(values):.3f}, max {max(values):.3f})")
        against_all = sum(map(online.history_held, check.history_change, check.batch_history_change))
        against_warm = sum(map(online.history_held, check.history_change, check.warm_refit_history_change))
        print(f"seed check {name}/{model_name:<24} history kept at {against_all} of {len(check.history_change)} seeds "
              f"against Θ_all, {against_warm} against the warm refit")
    for c in online.level_comparisons(out["seed_check"]):
        print(f"seed check {c.dataset}: {c.model}'s Θ_M above {c.other}'s Θ_M at {c.above_online_new} of {c.n_seeds} seeds "
              f"on X_new and {c.above_online_history} on X_his; above {c.other}'s Θ_all at {c.above_batch_new} and "
              f"{c.above_batch_history}")
    print(f"summary: {docs_dir / 'results' / 'online.md'}")


if __name__ == "__main__":
    main()
