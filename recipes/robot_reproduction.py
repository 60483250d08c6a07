"""Skill reproduction on the Sawyer (thesis Ch. 8.4: Figs. 8.12-8.13, Table 8.2) and the IK benchmark.

    python recipes/robot_reproduction.py
    python recipes/robot_reproduction.py benchmark.run=false 'skills=[CI,WA]'
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate, to_absolute_path
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchcgmm.apps.configs import command_line, register
from torchcgmm.experiments import robot as experiment

log = logging.getLogger(__name__)


def regressors(cfg: DictConfig) -> dict:
    """``{name: regressor}`` with each mixture at ``cfg.n_components``."""
    out = {}
    for name, spec in cfg.methods.items():
        mixture = instantiate(spec.mixture).set_params(n_components=cfg.n_components)
        out[name] = instantiate(spec.regressor, mixture=mixture)
    return out


def run(cfg: DictConfig, output_dir: Path, docs_dir: Path, command: str = "python recipes/robot_reproduction.py") -> dict:
    ik = instantiate(cfg.robot.ik)
    retargeting = instantiate(cfg.robot.retargeting, offset=tuple(cfg.robot.retargeting.offset))
    (docs_dir / "figures").mkdir(parents=True, exist_ok=True)
    (docs_dir / "results").mkdir(parents=True, exist_ok=True)
    output_dir.mkdir(parents=True, exist_ok=True)
    skills = tuple(cfg.skills)
    results = {"config": OmegaConf.to_container(cfg, resolve=True)}

    data = experiment.aligned_skills(cfg.n_demos, cfg.random_state, skills[:1])
    states = data[skills[0]][0][:: max(1, len(data[skills[0]][0]) // cfg.convergence_states), 1:][: cfg.convergence_states]
    trace = experiment.single_state_convergence(states, step_size=cfg.convergence_step_size)
    experiment.plot_convergence(trace, docs_dir / "figures" / "robot_convergence.png")
    results["convergence"] = {"final_position_error_mm": (1e3 * trace["position_error"][-1]).tolist(),
                              "final_elbow_error_mm": (1e3 * trace["elbow_error"][-1]).tolist(),
                              "iterations_to_0.1mm": [int(np.argmax(column < 1e-4)) if (column < 1e-4).any() else None
                                                      for column in trace["position_error"].T]}

    table, per_step = {}, {}
    for name, regressor in tqdm(regressors(cfg).items(), desc="reproduce skills"):
        outcome = experiment.skill_reproduction({name: regressor}, cfg.n_demos, cfg.random_state, ik, retargeting, skills)
        table.update(outcome["table"])
        per_step.update(outcome["ik"])
    results["table"] = table
    results["ik"] = {m: {s: {"converged": v["converged"], "max_position_error_mm": 1e3 * max(v["position_error"]),
                             "mean_elbow_error_mm": 1e3 * float(np.mean(v["elbow_error"]))} for s, v in per.items()}
                     for m, per in per_step.items()}
    first = next(iter(per_step))
    experiment.plot_skill_errors(per_step[first], docs_dir / "figures" / "robot_skill_errors.png")

    if cfg.benchmark.run:
        results["benchmark"] = experiment.ik_benchmark(cfg.benchmark.n_trajectories, cfg.benchmark.n_steps,
                                                       cfg.random_state, cfg.benchmark.with_pytorch_kinematics)
    (output_dir / "robot_results.json").write_text(json.dumps(results, indent=2))
    (docs_dir / "results" / "robot.md").write_text(report(results, skills, command))
    return results


def report(results: dict, skills, command: str) -> str:
    methods = list(results["table"])
    lines = ["# Skill reproduction on the Sawyer (thesis Ch. 8.4)", "", f"Produced by `{command}`.", "",
             "Reference trajectories are regressed from the ten synthetic skills (DTW-aligned demos, "
             f"K = {results['config']['n_components']}), retargeted (λ = {results['config']['robot']['retargeting']['scale']}, "
             "OpenVR → robot axes) and solved by `NullSpaceIK`; errors are between the achieved f_E(Φ), f_W(Φ) and "
             "every aligned demonstration, retargeted the same way (robot frame).", "",
             "## Table 8.2: end-to-end error, √Eq. 8.1 (mm)", "",
             "| skill | " + " | ".join(f"{m} hand | {m} elbow" for m in methods) + " |",
             "| --- |" + " --- | --- |" * len(methods)]
    for skill in skills:
        cells = []
        for m in methods:
            entry = results["table"][m][skill]
            cells += [f"{entry['hand_mm']:.1f}", f"{entry['elbow_mm']:.1f}"]
        lines.append(f"| {skill} | " + " | ".join(cells) + " |")
    if len(methods) >= 2:
        a, b = methods[:2]
        wins = sum(results["table"][a][s]["hand_mm"] < results["table"][b][s]["hand_mm"] for s in skills)
        lines += ["", f"{a} has the lower hand error on **{wins}/{len(skills)}** skills."]
    lines += ["", "## IK per skill (Fig. 8.13)", "", "| method | skill | steps reached | max p_E error (mm) | mean elbow distance (mm) |",
              "| --- | --- | --- | --- | --- |"]
    for m, per in results["ik"].items():
        for s, v in per.items():
            lines.append(f"| {m} | {s} | {v['converged']:.0%} | {v['max_position_error_mm']:.3g} | {v['mean_elbow_error_mm']:.1f} |")
    lines += ["", "![per-step errors](../figures/robot_skill_errors.png)", "",
              "## Single-state convergence (Fig. 8.12)", "",
              f"From the neutral pose with α = {results['config']['convergence_step_size']}: iterations to a 0.1 mm "
              f"position error {results['convergence']['iterations_to_0.1mm']}; final elbow distances (mm) "
              f"{[round(v, 1) for v in results['convergence']['final_elbow_error_mm']]}.", "",
              "![convergence](../figures/robot_convergence.png)", ""]
    if "benchmark" in results:
        bench = results["benchmark"]
        lines += [f"## IK benchmark: {bench['n_trajectories']} trajectories × {bench['n_steps']} steps", "",
                  "| solver | seconds | × vs per-pose loop | max p_E error (mm) | max elbow error (mm) | max joint step (rad) |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for name, row in bench["rows"].items():
            lines.append(f"| {name} | {row['seconds']:.2f} | {row['speedup_vs_per_pose_loop']:.1f} | "
                         f"{row['max_position_error_mm']:.2g} | {row['max_elbow_error_mm']:.3g} | {row['max_joint_step']:.3f} |")
        lines.append("")
    return "\n".join(lines)


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="robot_reproduction")
def main(cfg: DictConfig) -> None:
    docs_dir = Path(to_absolute_path(cfg.docs_dir))
    command = command_line("robot_reproduction")
    results = run(cfg, Path(HydraConfig.get().runtime.output_dir), docs_dir, command)
    for method, per in results["table"].items():
        hand = np.mean([v["hand_mm"] for v in per.values()])
        elbow = np.mean([v["elbow_mm"] for v in per.values()])
        print(f"{method:<10} mean hand error {hand:6.1f} mm   elbow {elbow:6.1f} mm")
    for name, row in results.get("benchmark", {}).get("rows", {}).items():
        print(f"{name:<62} {row['seconds']:7.2f} s  {row['speedup_vs_per_pose_loop']:6.1f}x vs per-pose loop")
    print(f"summary: {docs_dir / 'results' / 'robot.md'}")


if __name__ == "__main__":
    main()
