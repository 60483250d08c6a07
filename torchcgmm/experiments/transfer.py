"""End-to-end skill transfer (thesis Fig. 1.1, Chs. 6–8): recordings → perception → DTW → CGMM per
skill → recognition and incremental learning → CGMR → Sawyer null-space IK → metrics.

The stages are plain functions so that the Hydra recipe (``recipes/skill_transfer.py``), the tests
and users' scripts share them; every stage logs to an optional :class:`torchcgmm.viz.RerunLogger`.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning

from ..datasets import SKILLS, lasa_names, lasa_recording, skill_recording
from ..metrics import root_mean_squared_norm_error
from ..perception import ViveConfig, demonstrations, read_recording, write_recording
from ..pipeline import DTWAligner, LifelongSkillLearner
from ..robot import (
    DEFAULT_START,
    DiscontinuousMotionWarning,
    JointLimits,
    JointTrajectory,
    NullSpaceIK,
    Retargeting,
    Sawyer,
    UnreachableTargetWarning,
    finite_difference_accelerations,
    robot_to_dh,
)
from .density import pyplot, save_figure

log = logging.getLogger(__name__)


@dataclass
class SkillData:
    """Demonstrations per skill: ``batch`` (labelled, for the batch phase) and ``new`` (unlabelled,
    arriving one at a time), each a list of ``(T_i, 10)`` state arrays."""

    batch: dict = field(default_factory=dict)
    new: list = field(default_factory=list)  # (true label, demo)


def load_recordings(kind: str, *, skills=None, names=None, directory=None, n_demos: int = 10,
                    random_state: int = 0, write_to: Path | None = None, vive: ViveConfig | None = None) -> dict:
    """``{label: [Recording, …]}`` from the bundled synthetic skills, LASA drawing skills, or a directory
    ``directory/<label>/*.csv`` of the user's own recordings (the format of :mod:`torchcgmm.perception`)."""
    recordings: dict = {}
    if kind == "synthetic_skills":
        for skill in skills or SKILLS:
            recordings[skill] = [skill_recording(skill, n_demos, random_state=random_state, config=vive)]
    elif kind == "lasa":
        for name in names or lasa_names()[:5]:
            recordings[name] = [lasa_recording(name, random_state=random_state, config=vive)]
    elif kind == "recordings":
        root = Path(directory)
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            files = sorted(folder.glob("*.csv"))
            if files:
                recordings[folder.name] = [read_recording(f) for f in files]
        if not recordings:
            raise ValueError(f"{root} holds no recordings: put each skill's CSV files in {root}/<skill name>/.")
    else:
        raise ValueError(f"Unknown data kind {kind!r}; use synthetic_skills, lasa or recordings.")
    if write_to is not None and kind != "recordings":
        for label, items in recordings.items():
            for i, recording in enumerate(items):
                (write_to / label).mkdir(parents=True, exist_ok=True)
                write_recording(write_to / label / f"session_{i}.csv", recording)
    return recordings


def split_demonstrations(recordings: dict, n_batch: int, random_state: int = 0, vive: ViveConfig | None = None) -> SkillData:
    """Perception (Eqs. 6.1–6.9), then the first ``n_batch`` demos of each skill for the batch phase and
    the rest, shuffled across skills, as the stream of new demos."""
    data = SkillData()
    for label, items in recordings.items():
        demos = [demo for recording in items for demo in demonstrations(recording, vive)]
        if len(demos) < max(2, n_batch):
            raise ValueError(f"Skill {label!r} has {len(demos)} demonstrations; the batch phase needs at least "
                             f"{max(2, n_batch)} (data.n_batch).")
        data.batch[label] = demos[:n_batch]
        data.new += [(label, demo) for demo in demos[n_batch:]]
    order = np.random.default_rng(random_state).permutation(len(data.new))
    data.new = [data.new[i] for i in order]
    return data


def learn(data: SkillData, mixture, aligner: DTWAligner, logger=None, n_components_range=None
          ) -> tuple[LifelongSkillLearner, dict]:
    """Batch phase, then recognise and absorb each new demo (Fig. 7.2). Returns the learner and
    recognition results (score matrix over the new demos before absorbing, predictions, truth).
    With ``n_components_range = (smallest, largest)`` each skill's size is chosen by BIC."""
    labels = [label for label, demos in data.batch.items() for _ in demos]
    batch = [demo for demos in data.batch.values() for demo in demos]
    if logger is not None and "logger" in mixture.get_params():
        mixture = clone(mixture).set_params(logger=logger)  # the caller's estimator stays untouched
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sizes = {} if n_components_range is None else {"n_components": "bic",
                                                        "n_components_range": tuple(n_components_range)}
        learner = LifelongSkillLearner(mixture, aligner=aligner, **sizes).fit(batch, labels)
    skills = list(learner.skills_)
    if logger is not None:
        for label, (skill_aligner, model) in learner.skills_.items():
            view = logger.for_skill(label)
            view.log_demos("raw", data.batch[label], dims=(0, 1, 2))
            view.log_demos("aligned", skill_aligner.transform(data.batch[label]), dims=(1, 2, 3))
            view.log_mixture(model, dims=(1, 2, 3))
    scores = np.array([[learner.scores(demo)[s] for s in skills] for _, demo in data.new]).reshape(-1, len(skills))
    truth = [label for label, _ in data.new]
    predicted = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for _, demo in data.new:
            predicted.append(learner.observe(demo))
    if logger is not None and len(truth):
        logger.log_score_matrix(scores, truth, skills)
    return learner, {"skills": skills, "scores": scores, "truth": truth, "predicted": predicted}


@dataclass
class ExportSettings:
    """How :func:`reproduce_skills` turns IK solutions into controller trajectories.

    Attributes
    ----------
    limits : JointLimits
        What the exported trajectories must respect (default: the real robot's).
    sample_rate : float
        Points per second of the export.
    start : sequence of 7 floats or None
        Robot-convention configuration of the approach segment's start (default Intera's neutral
        pose); ``None``: no approach.
    keep_pace : bool
        Never faster than demonstrated.
    path_tolerance : float
        Between the IK points, the hand on the joint spline the retiming follows stays within this
        distance (m) of the reference (:meth:`NullSpaceIK.refine` adds IK points where it does not).
    """

    limits: JointLimits = field(default_factory=JointLimits)
    sample_rate: float = 100.0
    start: tuple | None = DEFAULT_START
    keep_pace: bool = True
    path_tolerance: float = 5e-5


def _reference_states(regressor, times: np.ndarray) -> np.ndarray:
    """The regressed arm states ``(N, 10)`` at demonstration times ``(N,)``, unit quaternions."""
    states = np.asarray(regressor.predict(np.asarray(times, dtype=float)[:, None]), dtype=float)
    states[:, 3:7] /= np.linalg.norm(states[:, 3:7], axis=1, keepdims=True)
    return states


def _path_error(robot: Sawyer, trajectory: JointTrajectory, reference) -> float:
    """Largest distance (m) of the exported hand path from the reference at the same demonstration
    time; ``reference`` maps demonstration times ``(N,)`` to hand targets ``(N, 3)``. The approach
    segment is not compared."""
    on_path = np.isfinite(trajectory.demonstration_times)
    q = torch.as_tensor(robot_to_dh(trajectory.positions[on_path]), dtype=robot.dtype, device=robot.device)
    hand = robot.fk(q)[0][:, :3, 3].cpu().numpy()
    return float(np.linalg.norm(hand - reference(trajectory.demonstration_times[on_path]), axis=1).max())


def reproduce_skills(learner: LifelongSkillLearner, regressor, ik: NullSpaceIK, retargeting: Retargeting,
                     all_demos: dict, logger=None, trajectory_dir: Path | None = None,
                     export: ExportSettings | None = None) -> dict:
    """For every skill: CGMR reference from the (incrementally updated) model, IK on the Sawyer, a
    joint trajectory retimed within the robot's limits (:meth:`JointTrajectory.timed`), and the
    errors (√Eq. 8.1) against the reference and all the skill's demos."""
    export = ExportSettings() if export is None else export
    robot = ik.robot if ik.robot is not None else Sawyer()
    velocity_limits = np.asarray(export.limits.velocity)
    results = {}
    for label, (aligner, model) in learner.skills_.items():
        times = aligner.time_[:, None]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            fitted = clone(regressor).set_params(mixture=model, prefit=True, standardize=False).fit(None)

        def targets_at(at):
            """Robot targets ``(ee_pos, ee_quat, elbow_pos)`` at any demonstration times (CGMR is continuous in time)."""
            return retargeting(_reference_states(fitted, at), dtype=robot.dtype, device=robot.device)

        states = _reference_states(fitted, aligner.time_)
        ee_pos, ee_quat, elbow_pos = retargeting(states[None], dtype=robot.dtype, device=robot.device)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UnreachableTargetWarning)
            warnings.simplefilter("always", DiscontinuousMotionWarning)
            result = ik.solve(ee_pos, ee_quat, elbow_pos)
        for warning in caught:
            log.warning("skill %s: %s", label, warning.message)
        T_ee, p_elbow = robot.fk(result.q)
        aligned = aligner.transform(all_demos[label])
        demo_hand, _, demo_elbow = retargeting(aligned[:, :, 1:], dtype=robot.dtype)
        hand, elbow = T_ee[0, :, :3, 3].cpu().numpy(), p_elbow[0].cpu().numpy()
        reference = ee_pos[0].cpu().numpy()
        path_q, path_times = ik.refine(result.q[0], aligner.time_, targets_at, tolerance=export.path_tolerance)
        trajectory = JointTrajectory.timed(path_q, path_times, export.limits, sample_rate=export.sample_rate,
                                           start=export.start, keep_pace=export.keep_pace)
        accelerations = finite_difference_accelerations(trajectory.times, trajectory.positions)
        entry = {
            "reference_hand_mm": 1e3 * root_mean_squared_norm_error(reference, demo_hand.numpy()),
            # The floor: the pointwise mean of the aligned demos, the best time-indexed reference on average.
            "floor_hand_mm": 1e3 * root_mean_squared_norm_error(demo_hand.numpy().mean(axis=0), demo_hand.numpy()),
            "reference_max_step_mm": 1e3 * float(np.linalg.norm(np.diff(reference, axis=0), axis=-1).max(initial=0.0)),
            "demo_max_step_mm": 1e3 * float(np.linalg.norm(np.diff(demo_hand.numpy(), axis=1), axis=-1).max(initial=0.0)),
            "robot_hand_mm": 1e3 * root_mean_squared_norm_error(hand, demo_hand.numpy()),
            "tracking_mm": 1e3 * root_mean_squared_norm_error(hand, reference),
            "robot_elbow_mm": 1e3 * root_mean_squared_norm_error(elbow, demo_elbow.numpy()),
            "ik_reached": float(result.converged.float().mean()),
            "ik_max_position_error_mm": 1e3 * float(result.position_error.max()),
            "ik_max_orientation_error_rad": float(result.orientation_error.norm(dim=-1).max()),
            "ik_mean_elbow_error_mm": 1e3 * float(result.elbow_error.mean()),
            "max_joint_step_rad": float(result.max_joint_step.max()),
            "n_steps": int(len(times)),
            "export_path_error_mm": 1e3 * _path_error(robot, trajectory, lambda at: targets_at(at)[0].cpu().numpy()),
            "export_max_speed_ratio": float((np.abs(trajectory.velocities) / velocity_limits).max()),
            "export_max_acceleration_rad_s2": float(np.abs(accelerations).max(initial=0.0)),
            "export_max_step_rad": float(np.abs(np.diff(trajectory.positions, axis=0)).max(initial=0.0)),
            "export_min_limit_margin_rad": float(np.minimum(trajectory.positions - np.asarray(export.limits.lower),
                                                            np.asarray(export.limits.upper) - trajectory.positions).min()),
            "slowdown": trajectory.slowdown,
            "approach_s": trajectory.approach_duration,
            "duration_s": float(trajectory.times[-1]),
        }
        results[label] = {"metrics": entry, "time": aligner.time_, "states": states, "q": result.q[0].cpu().numpy(),
                          "hand": hand, "elbow": elbow, "targets": (reference, elbow_pos[0].cpu().numpy()),
                          "demo_hand": demo_hand.numpy(), "errors": result, "trajectory": trajectory}
        if trajectory_dir is not None:
            trajectory_dir.mkdir(parents=True, exist_ok=True)
            trajectory.save(trajectory_dir / f"{label}.json")
        if logger is not None:
            view = logger.for_skill(label)
            view.log_reference(ee_pos[0], elbow_pos[0])
            view.log_robot(robot.joint_positions(result.q[0]), ee_pos[0], T_ee[0, :, :3, 3], elbow_pos[0], p_elbow[0],
                           {"position_mm": 1e3 * result.position_error[0],
                            "orientation_x": result.orientation_error[0, :, 0],
                            "orientation_y": result.orientation_error[0, :, 1],
                            "orientation_z": result.orientation_error[0, :, 2],
                            "elbow_mm": 1e3 * result.elbow_error[0]})
    return results


def plot_references(results: dict, path: Path) -> Path:
    """Robot hand paths (x–z) against the retargeted demos, one panel per skill."""
    plt = pyplot()
    labels = list(results)
    columns = min(5, len(labels))
    rows = (len(labels) + columns - 1) // columns
    fig, axes = plt.subplots(rows, columns, figsize=(3.4 * columns, 3.4 * rows + 0.8), squeeze=False)
    for ax, label in zip(axes.flat, labels):
        entry = results[label]
        for index, demo in enumerate(entry["demo_hand"]):
            ax.plot(demo[:, 0], demo[:, 2], color="0.75", lw=0.8, zorder=1, label="demos" if index == 0 else None)
        # The robot's hand underneath, wide and pale; the reference it tracks on top, so both show
        # where they coincide (they do to a fraction of a millimetre when the IK reaches every target).
        ax.plot(entry["hand"][:, 0], entry["hand"][:, 2], color="tab:green", lw=4.0, alpha=0.45, zorder=2,
                solid_capstyle="round", label="robot hand f_E(Φ)")
        ax.plot(entry["targets"][0][:, 0], entry["targets"][0][:, 2], color="tab:red", ls="--", lw=1.3, zorder=3,
                label="reference (regressed)")
        ax.set_title(label, fontsize=11)
        ax.tick_params(labelsize=8)
        ax.set_aspect("equal", adjustable="datalim")
    for ax in list(axes.flat)[len(labels):]:
        ax.axis("off")
    handles, names = axes.flat[0].get_legend_handles_labels()
    height = fig.get_figheight()
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=10, frameon=False)
    fig.suptitle("Hand paths in the robot frame, x–z (m)", fontsize=12)
    return save_figure(fig, path, dpi=110, rect=(0, 0.6 / height, 1, 1 - 0.45 / height))  # legend and title room
