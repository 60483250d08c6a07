"""Recognition (LASA, ten synthetic skills) and lifelong learning; Figs. 8.5 and 8.8.

    python recipes/skill_recognition.py
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate, to_absolute_path
from omegaconf import DictConfig
from tqdm import tqdm

from torchcgmm.apps.configs import command_line, register
from torchcgmm.experiments import skills


def run(cfg: DictConfig, output_dir: Path, docs_dir: Path, command: str = "python recipes/skill_recognition.py") -> dict:
    models = {name: instantiate(spec).set_params(n_components=cfg.n_components) for name, spec in cfg.models.items()}
    (docs_dir / "figures").mkdir(parents=True, exist_ok=True)
    (docs_dir / "results").mkdir(parents=True, exist_ok=True)
    results, lines = {"lasa": {}, "lasa_against_k": {}, "lifelong": {}}, ["# Recognition and lifelong learning (thesis Chs. 7–8)", "",
                                                   f"Produced by `{command}`.", ""]
    if cfg.lasa:
        (raw_train, raw_test), (timed_train, timed_test), y_train, y_test = skills.lasa_split()
        multi = np.array([name.startswith("Multi_Models") for name in y_test])
        lines += ["## LASA (4 demos per shape to train, 3 held out)", "",
                  "| model | protocol | 26 shapes | Multi_Models_1–4 |", "| --- | --- | --- | --- |"]
        protocols = {"DTW per skill": (raw_train, raw_test, True), "time-indexed": (timed_train, timed_test, False)}
        for name, model in tqdm(models.items(), desc="LASA"):
            for protocol, (train, test, align) in protocols.items():
                correct, scores, classes = skills.recognise(train, y_train, test, y_test, model, align)
                results["lasa"][f"{name}/{protocol}"] = {"regular": float(correct[~multi].mean()),
                                                          "multi_models": float(correct[multi].mean()),
                                                          "correct": correct}
                lines.append(f"| {name} | {protocol} | {correct[~multi].mean():.1%} | {correct[multi].mean():.1%} |")
                if name == "CGMM" and protocol == "DTW per skill":
                    skills.plot_score_matrix(scores, classes, y_test, docs_dir / "figures" / "lasa_score_matrix.png",
                                             "CGMM score matrix on held-out LASA demos (Fig. 8.5)")
        lines += ["", "DTW per skill: `SkillRecognizer(mixture, aligner=DTWAligner())`, each skill's demos aligned to "
                  "that skill's first demo and every held-out demo aligned to each skill's reference before it is "
                  "scored there (thesis §6.3).", "",
                  f"### Against the number of components (26 shapes; the table above is K = {cfg.n_components})", "",
                  "| model | protocol | " + " | ".join(f"K = {k}" for k in cfg.lasa_components) + " | mean |",
                  "| --- | --- | " + " | ".join("---" for _ in cfg.lasa_components) + " | --- |"]
        for name, spec in cfg.models.items():
            for protocol, (train, test, align) in protocols.items():
                accuracies = []
                for k in tqdm(cfg.lasa_components, desc=f"LASA {name} {protocol} against K"):
                    correct = (results["lasa"][f"{name}/{protocol}"]["correct"] if k == cfg.n_components else
                               skills.recognise(train, y_train, test, y_test,
                                                instantiate(spec).set_params(n_components=k), align)[0])
                    accuracies.append(float(np.asarray(correct)[~multi].mean()))
                results["lasa_against_k"][f"{name}/{protocol}"] = dict(zip(map(int, cfg.lasa_components), accuracies))
                lines.append(f"| {name} | {protocol} | " + " | ".join(f"{a:.1%}" for a in accuracies)
                             + f" | {np.mean(accuracies):.1%} |")
        for value in results["lasa"].values():
            value.pop("correct")
        lines += ["", "![score matrix](../figures/lasa_score_matrix.png)", ""]
    lines += ["## Ten synthetic arm skills: lifelong learning (Fig. 8.8)", "",
              f"Batch phase on {cfg.skills_batch} demos per skill, then {cfg.skills_incremental} incremental cycles "
              "(one unlabelled demo per skill per cycle: recognised, aligned, absorbed with partial_fit, discarded).", "",
              "| model | recognition during the cycles | skills whose log-likelihood on all their demos rose |",
              "| --- | --- | --- |"]
    for name, model in tqdm(models.items(), desc="lifelong"):
        result = skills.lifelong_curve(model, cfg.skills_batch, cfg.skills_incremental)
        results["lifelong"][name] = result
        rose = sum(result["curve"][-1][s] > result["curve"][0][s] for s in skills.SKILLS)
        lines.append(f"| {name} | {result['recognition_accuracy']:.1%} | {rose}/{len(skills.SKILLS)} |")
    skills.plot_lifelong(results["lifelong"], docs_dir / "figures" / "lifelong_skills.png")
    lines += ["", "![lifelong learning](../figures/lifelong_skills.png)", ""]
    (docs_dir / "results" / "recognition.md").write_text("\n".join(lines))
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "recognition_results.json").write_text(json.dumps(results, indent=2))
    return results


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="skill_recognition")
def main(cfg: DictConfig) -> None:
    docs_dir = Path(to_absolute_path(cfg.docs_dir))
    command = command_line("skill_recognition")
    results = run(cfg, Path(HydraConfig.get().runtime.output_dir), docs_dir, command)
    for key, value in results["lasa"].items():
        print(f"LASA {key:<24} 26 shapes {value['regular']:.1%}   Multi_Models {value['multi_models']:.1%}")
    for key, value in results["lifelong"].items():
        print(f"lifelong {key}: recognition {value['recognition_accuracy']:.1%}")
    print(f"summary: {docs_dir / 'results' / 'recognition.md'}")


if __name__ == "__main__":
    main()
