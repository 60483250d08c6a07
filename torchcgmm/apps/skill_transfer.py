"""The main job: human demonstrations → robot motion, every stage on a Rerun timeline.

    torchcgmm-skill-transfer                               # bundled synthetic skills, ~1 min
    python recipes/skill_transfer.py                       # the same, from a clone
    torchcgmm-skill-transfer data=lasa logger=none
    torchcgmm-skill-transfer -m model=cgmm,gmm model.n_components=2,3,4

The configuration is ``torchcgmm/conf/skill_transfer.yaml`` (installed with the package).

Writes to the Hydra run directory: ``skill_transfer.rrd`` (open with ``rerun skill_transfer.rrd``),
``metrics.json``, ``figures/``, ``library/`` (the saved skill models, loadable with
``LifelongSkillLearner.load``), ``trajectories/<skill>.json`` (joint trajectories in the robot's
convention) and ``recordings/`` (the input sessions as CSV).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchcgmm import CGMR, GMR, CurvedGaussianMixture, GaussianMixture
from torchcgmm._validation import validate_parameters
from torchcgmm.apps.configs import LoggerKind, SkillSource, register
from torchcgmm.experiments import robot as robot_experiment
from torchcgmm.experiments import skills as skills_experiment
from torchcgmm.experiments import transfer
from torchcgmm.pipeline import DTWAligner
from torchcgmm.robot import DEFAULT_START, Sawyer
from torchcgmm.viz import RerunLogger

log = logging.getLogger(__name__)


class ConfigError(ValueError):
    """A configuration that cannot run; raised before any work starts."""


def prepare(cfg: DictConfig) -> dict:
    """Validate the configuration and build every component (no data touched yet)."""
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ConfigError(f"{', '.join(missing)} must be set (e.g. data=recordings data.directory=/path/to/recordings).")
    try:
        size = cfg.model.get("n_components")
        if size == "auto":  # each skill's size by BIC over selection.n_components_range
            mixture = instantiate(cfg.model, n_components=1)
        else:
            mixture = instantiate(cfg.model)
        validate_parameters(mixture)
        if cfg.regression.get("auto", False):
            if isinstance(mixture, CurvedGaussianMixture):
                regressor = CGMR()
            elif isinstance(mixture, GaussianMixture):
                regressor = GMR()
            else:
                raise ConfigError(f"model={type(mixture).__name__} has no regressor in this recipe; use model=cgmm or "
                                  "model=gmm.")
        else:
            regressor = instantiate(cfg.regression)
        validate_parameters(regressor)
        if not isinstance(mixture, regressor._mixture_types):
            needed = " or ".join(t.__name__ for t in regressor._mixture_types)
            raise ConfigError(f"regression={type(regressor).__name__} needs a {needed} model, but model is "
                              f"{type(mixture).__name__}; use regression=auto (or pick a matching pair).")
        ik = instantiate(cfg.robot.ik)
        ik.set_params(robot=None)
        validate_parameters(ik)
        retargeting = instantiate(cfg.robot.retargeting, offset=tuple(cfg.robot.retargeting.offset))
        robot = Sawyer(tool_frame=OmegaConf.to_container(cfg.robot.tool_frame))
        limits = instantiate(cfg.robot.limits, _convert_="all")
        export = transfer.ExportSettings(limits=limits, sample_rate=float(cfg.robot.export.sample_rate),
                                         start=DEFAULT_START if cfg.robot.export.approach_from_neutral else None,
                                         keep_pace=bool(cfg.robot.export.keep_pace),
                                         path_tolerance=float(cfg.robot.export.path_tolerance))
    except ConfigError:
        raise
    except InstantiationException as exc:  # raised by a constructor: its own message names the field
        raise ConfigError(f"Invalid configuration: {exc.__cause__ or exc}") from exc
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"Invalid configuration: {exc}") from exc
    data = cfg.data  # its keys and types, and logger's, were checked at composition (torchcgmm/apps/configs.py)
    if data.kind == SkillSource.recordings:
        directory = Path(str(data.directory))
        if not directory.is_dir():
            raise ConfigError(f"data.directory={str(directory)!r} is not a directory; point it at <dir>/<skill>/*.csv.")
    if data.kind == SkillSource.synthetic_skills and (data.n_demos is None or data.n_demos < data.n_batch):
        raise ConfigError(f"data.n_demos={data.n_demos} must be at least data.n_batch={data.n_batch}.")
    if data.n_batch < 2:
        raise ConfigError(f"data.n_batch={data.n_batch}: the batch phase needs at least 2 demos per skill.")
    size_range = None
    if size == "auto":
        size_range = tuple(int(k) for k in cfg.selection.n_components_range)
        if len(size_range) != 2 or not 1 <= size_range[0] <= size_range[1]:
            raise ConfigError(f"selection.n_components_range={list(size_range)} must be [smallest, largest] with "
                              "1 <= smallest <= largest.")
    return {"mixture": mixture, "size_range": size_range, "regressor": regressor, "ik": ik,
            "retargeting": retargeting, "robot": robot,
            "export": export, "aligner": DTWAligner(time_step=data.time_step)}


def make_logger(cfg: DictConfig, output_dir: Path):
    if cfg.logger.kind == LoggerKind.none:
        return None
    return RerunLogger(output_dir / cfg.logger.path, spawn=cfg.logger.kind == LoggerKind.viewer, application_id="torchcgmm_skill_transfer")


def run(cfg: DictConfig, output_dir: Path) -> dict:
    parts = prepare(cfg)  # fails here, before any work, on a bad configuration
    output_dir.mkdir(parents=True, exist_ok=True)
    logger = make_logger(cfg, output_dir)
    stages = tqdm(total=4, desc="skill transfer", unit="stage")
    data_cfg = cfg.data
    recordings = transfer.load_recordings(
        SkillSource(data_cfg.kind).value, skills=data_cfg.get("skills"), names=data_cfg.get("names"), directory=data_cfg.get("directory"),
        n_demos=data_cfg.get("n_demos") or 10, random_state=cfg.random_state, write_to=output_dir / "recordings")
    data = transfer.split_demonstrations(recordings, data_cfg.n_batch, cfg.random_state)
    stages.update()
    stages.set_postfix_str("batch + incremental learning")
    learner, recognition = transfer.learn(data, parts["mixture"], parts["aligner"], logger, parts["size_range"])
    learner.save(output_dir / "library")
    stages.update()
    stages.set_postfix_str("CGMR + IK")
    all_demos = {label: demos + [d for l, d in data.new if l == label] for label, demos in data.batch.items()}
    ik = parts["ik"].set_params(robot=parts["robot"])
    reproduced = transfer.reproduce_skills(learner, parts["regressor"], ik, parts["retargeting"], all_demos, logger,
                                           output_dir / "trajectories", parts["export"])
    stages.update()
    correct = [t == p for t, p in zip(recognition["truth"], recognition["predicted"])]
    metrics = {
        "config": OmegaConf.to_container(cfg, resolve=True, enum_to_str=True),
        "n_skills": len(data.batch),
        "n_batch_demos": int(sum(len(d) for d in data.batch.values())),
        "n_new_demos": len(data.new),
        "recognition_accuracy": float(np.mean(correct)) if correct else None,
        "skills": {label: entry["metrics"] for label, entry in reproduced.items()},
    }
    for label, entry in metrics["skills"].items():
        entry["n_components"] = int(learner.skills_[label][1].n_components)
        if label in learner.bic_:
            entry["bic"] = {str(k): v for k, v in learner.bic_[label].items()}
    per_skill = metrics["skills"].values()
    metrics["mean"] = {key: float(np.mean([m[key] for m in per_skill])) for key in
                       ("reference_hand_mm", "robot_hand_mm", "tracking_mm", "robot_elbow_mm", "ik_reached", "slowdown")}
    (output_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    if cfg.figures:
        figures = output_dir / "figures"
        figures.mkdir(exist_ok=True)
        if len(recognition["truth"]):
            skills_experiment.plot_score_matrix(recognition["scores"], np.array(recognition["skills"]),
                                                np.array(recognition["truth"]), figures / "recognition_scores.png",
                                                "Score matrix of the new demonstrations (Eqs. 7.1-7.2)")
        transfer.plot_references(reproduced, figures / "hand_paths.png")
        robot_experiment.plot_skill_errors({label: {"time": entry["time"].tolist(),
                                                    "position_error": entry["errors"].position_error[0].tolist(),
                                                    "orientation_error": entry["errors"].orientation_error[0].tolist(),
                                                    "elbow_error": entry["errors"].elbow_error[0].tolist()}
                                            for label, entry in reproduced.items()}, figures / "ik_errors.png")
    if logger is not None:
        logger.close()
    stages.update()
    stages.close()
    return metrics


register()


@hydra.main(version_base=None, config_path="../conf", config_name="skill_transfer")
def main(cfg: DictConfig) -> None:
    output_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        metrics = run(cfg, output_dir)
    except (ConfigError, ValueError, FileNotFoundError) as exc:  # bad config or bad recordings: say why
        log.error("%s", exc)
        sys.exit(2)
    accuracy = metrics["recognition_accuracy"]
    print(f"skills: {metrics['n_skills']}, batch demos: {metrics['n_batch_demos']}, new demos: {metrics['n_new_demos']}, "
          f"recognised: {'n/a' if accuracy is None else f'{accuracy:.1%}'}")
    print("  hand errors (RMS, robot frame) against the aligned demos: the reference, its floor (the demos' pointwise "
          "mean), the robot; tracking: robot against the reference")
    print("  skill   K  reference  floor  robot hand  tracking  elbow    IK reached  speed/limit  slow-down  "
          "max IK step  export path error")
    for label, m in metrics["skills"].items():
        jump = "  JUMP" if m["max_joint_step_rad"] > cfg.robot.ik.jump_threshold else ""
        print(f"  {label:<6} {m['n_components']:2d}  {m['reference_hand_mm']:6.1f} mm {m['floor_hand_mm']:5.1f}  "
              f"{m['robot_hand_mm']:7.1f} mm  {m['tracking_mm']:5.2f} mm  {m['robot_elbow_mm']:5.1f} mm  "
              f"{m['ik_reached']:7.0%}  {m['export_max_speed_ratio']:10.2f}  {m['slowdown']:8.2f}x  "
              f"{m['max_joint_step_rad']:8.3f} rad{jump}  {m['export_path_error_mm']:8.3f} mm")
    written = [name for name in ("skill_transfer.rrd", "metrics.json", "figures/", "library/", "trajectories/")
               if (output_dir / name.rstrip("/")).exists()]
    print(f"outputs: {output_dir} ({', '.join(written)})")


if __name__ == "__main__":
    main()
