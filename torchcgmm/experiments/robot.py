"""Thesis Ch. 8.4: skill reproduction on the Sawyer (Figs. 8.12–8.13, Table 8.2) and the IK benchmark."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import torch
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning

from ..datasets import SKILLS, make_skill_demonstrations
from ..metrics import root_mean_squared_norm_error
from ..pipeline import DTWAligner
from ..robot import NullSpaceIK, Retargeting, Sawyer, UnreachableTargetWarning, rotation_to_quaternion
from .density import pyplot, save_figure


def aligned_skills(n_demos: int = 10, random_state: int = 0, skills=SKILLS) -> dict:
    """``{skill: (n, T_ref, 11)}``: each skill's demos DTW-aligned to its first, time (s) in column 0."""
    demos = make_skill_demonstrations(n_demos, random_state=random_state)
    return {s: DTWAligner(time_step=1 / 60).fit(demos[s]).transform(demos[s]) for s in skills}


def reference_trajectory(regressor, aligned: np.ndarray) -> np.ndarray:
    """Fit ``regressor`` (CGMR, GMR or GMMGPR) on aligned demos ``(n, T, 11)``; states ŝ(t) ``(T, 10)``
    with unit quaternions."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = clone(regressor).fit(list(aligned))
    states = np.asarray(model.predict(aligned[0][:, :1]), dtype=float)
    states[:, 3:7] /= np.linalg.norm(states[:, 3:7], axis=1, keepdims=True)
    return states


def reproduce(states, ik: NullSpaceIK, retargeting: Retargeting):
    """Reference states ``(B, T, 10)`` → IK result and the achieved hand and elbow paths ``(B, T, 3)``
    (robot frame)."""
    robot = ik.robot if ik.robot is not None else Sawyer()
    ee_pos, ee_quat, elbow_pos = retargeting(states, dtype=robot.dtype, device=robot.device)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableTargetWarning)
        result = ik.solve(ee_pos, ee_quat, elbow_pos)
    T_ee, p_elbow = robot.fk(result.q)
    return result, T_ee[..., :3, 3], p_elbow, (ee_pos, ee_quat, elbow_pos)


def end_to_end_errors(hand, elbow, aligned: np.ndarray, retargeting: Retargeting) -> dict:
    """√Eq. 8.1 (mm, robot frame) of the reproduced hand and elbow paths ``(T, 3)`` against every aligned
    demo ``(n, T, 11)`` retargeted the same way."""
    demo_hand, _, demo_elbow = retargeting(aligned[:, :, 1:])
    hand, elbow = np.asarray(hand.cpu()), np.asarray(elbow.cpu())
    return {"hand_mm": 1e3 * root_mean_squared_norm_error(hand, demo_hand.numpy()),
            "elbow_mm": 1e3 * root_mean_squared_norm_error(elbow, demo_elbow.numpy())}


def skill_reproduction(regressors: dict, n_demos: int = 10, random_state: int = 0, ik: NullSpaceIK | None = None,
                       retargeting: Retargeting | None = None, skills=SKILLS) -> dict:
    """Table 8.2 and Fig. 8.13: per skill and method, the reference → IK → FK errors.

    Returns
    -------
    dict
        ``{"table": {method: {skill: {"hand_mm", "elbow_mm"}}}, "ik": {method: {skill: per-step errors}}}``
    """
    ik = NullSpaceIK(Sawyer()) if ik is None else ik
    retargeting = Retargeting() if retargeting is None else retargeting
    data = aligned_skills(n_demos, random_state, skills)
    table, per_step = {}, {}
    for method, regressor in regressors.items():
        table[method], per_step[method] = {}, {}
        for skill in skills:
            states = reference_trajectory(regressor, data[skill])
            result, hand, elbow, _ = reproduce(states[None], ik, retargeting)
            table[method][skill] = end_to_end_errors(hand[0], elbow[0], data[skill], retargeting)
            per_step[method][skill] = {
                "time": data[skill][0][:, 0].tolist(),
                "position_error": result.position_error[0].tolist(),
                "orientation_error": result.orientation_error[0].tolist(),
                "elbow_error": result.elbow_error[0].tolist(),
                "converged": float(result.converged.float().mean()),
            }
    return {"table": table, "ik": per_step}


def single_state_convergence(states: np.ndarray, n_iter: int = 100, step_size: float = 0.2) -> dict:
    """Fig. 8.12: errors per iteration of the inner loop of Alg. 6 on single states ``(N, 10)``,
    started at the neutral pose, with the thesis's small step (α = ``step_size``)."""
    robot = Sawyer()
    ee_pos, ee_quat, elbow_pos = Retargeting()(states)
    trace = NullSpaceIK(robot, step_size=step_size).trace(ee_pos, ee_quat, elbow_pos, n_iter=n_iter)
    return {key: value.cpu().numpy() for key, value in trace.items()}


def ik_benchmark(n_trajectories: int = 10, n_steps: int = 200, random_state: int = 0, with_pk: bool = True) -> dict:
    """Batched IK against a per-pose loop of the same solver and against pytorch-kinematics'
    PseudoInverseIK per pose, on trajectories made by FK of smooth random joint paths."""
    # The flange frame, so that pytorch-kinematics' solver on the same chain gets the same targets.
    robot = Sawyer(tool_frame=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    generator = torch.Generator().manual_seed(random_state)
    t = torch.linspace(0, 1, n_steps, dtype=robot.dtype)
    amplitude = 0.4 * torch.rand(n_trajectories, 1, 7, generator=generator, dtype=robot.dtype)
    phase = 2 * np.pi * torch.rand(n_trajectories, 1, 7, generator=generator, dtype=robot.dtype)
    q_true = robot.neutral + amplitude * torch.sin(2 * np.pi * t[None, :, None] + phase)
    margin = NullSpaceIK().limit_margin  # targets the solver may reach
    q_true = torch.minimum(torch.maximum(q_true, robot.lower + margin), robot.upper - margin)
    T_ee, p_elbow = robot.fk(q_true)
    position, quaternion = T_ee[..., :3, 3], rotation_to_quaternion(T_ee[..., :3, :3])
    q0 = q_true[:, 0]
    rows = {}

    def record(name, seconds, result_q):
        T_got, p_got = robot.fk(result_q)
        rows[name] = {"seconds": seconds,
                      "max_position_error_mm": 1e3 * float((T_got[..., :3, 3] - position).norm(dim=-1).max()),
                      "max_elbow_error_mm": 1e3 * float((p_got - p_elbow).norm(dim=-1).max()),
                      "max_joint_step": float((result_q[:, 1:] - result_q[:, :-1]).abs().max())}

    batched = NullSpaceIK(robot)
    batched.solve(position[:, :20], quaternion[:, :20], p_elbow[:, :20], q0=q0)  # warm-up
    start = time.perf_counter()
    result = batched.solve(position, quaternion, p_elbow, q0=q0)
    record("batched (trajectories and time)", time.perf_counter() - start, result.q)
    sequential = NullSpaceIK(robot, coarse_stride=1)
    start = time.perf_counter()
    result = sequential.solve(position, quaternion, p_elbow, q0=q0)
    record("batched over trajectories, steps in order", time.perf_counter() - start, result.q)
    start = time.perf_counter()
    q = torch.empty_like(q_true)
    for b in range(n_trajectories):
        current = q0[b]
        for step in range(n_steps):
            current = sequential.solve(position[b:b + 1, step:step + 1], quaternion[b:b + 1, step:step + 1],
                                       p_elbow[b:b + 1, step:step + 1], q0=current).q[0, 0]
            q[b, step] = current
    record("per-pose loop (same solver)", time.perf_counter() - start, q)
    if with_pk:
        import pytorch_kinematics as pk

        chain = robot._ee_chain
        limits = torch.stack([robot.lower, robot.upper])
        start = time.perf_counter()
        q = torch.empty_like(q_true)
        for b in range(n_trajectories):
            current = q0[b]
            for step in range(n_steps):
                solver = pk.PseudoInverseIK(chain, retry_configs=current[None], joint_limits=limits.T,
                                            pos_tolerance=1e-4, rot_tolerance=1e-3, max_iterations=100,
                                            early_stopping_any_converged=True)
                solution = solver.solve(pk.Transform3d(matrix=T_ee[b, step][None]))
                current = solution.solutions[0, 0]
                q[b, step] = current
        record("pytorch-kinematics PseudoInverseIK per pose (no elbow task)", time.perf_counter() - start, q)
    reference = rows["per-pose loop (same solver)"]["seconds"]
    for row in rows.values():
        row["speedup_vs_per_pose_loop"] = reference / row["seconds"]
    return {"n_trajectories": n_trajectories, "n_steps": n_steps, "rows": rows}


def plot_convergence(trace: dict, path: Path) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    iterations = np.arange(len(trace["position_error"]))
    axes[0].semilogy(iterations, 1e3 * trace["position_error"])
    axes[0].set_title("end-effector position error (mm)")
    for j, label in enumerate("xyz"):
        axes[1].plot(iterations, trace["orientation_error"][:, :, j], label=f"R{label}")
    axes[1].set_title("orientation error components (rad)")
    axes[2].plot(iterations, 1e3 * trace["elbow_error"])
    axes[2].set_title("joint-4 distance to the elbow target (mm)")
    for ax in axes:
        ax.set_xlabel("iteration")
    fig.suptitle("Single-state approximation from the neutral pose (Fig. 8.12)")
    return save_figure(fig, path, dpi=90)


def plot_skill_errors(per_step: dict, path: Path) -> Path:
    plt = pyplot()
    skills = list(per_step)
    fig, axes = plt.subplots(3, len(skills), figsize=(2.2 * len(skills), 6), sharey="row", squeeze=False)
    for column, skill in enumerate(skills):
        entry = per_step[skill]
        time_axis = np.asarray(entry["time"])
        axes[0, column].plot(time_axis, 1e3 * np.asarray(entry["position_error"]))
        axes[1, column].plot(time_axis, np.asarray(entry["orientation_error"]))
        axes[2, column].plot(time_axis, 1e3 * np.asarray(entry["elbow_error"]))
        axes[0, column].set_title(skill)
        axes[2, column].set_xlabel("t (s)")
    axes[0, 0].set_ylabel("p_E error (mm)")
    axes[1, 0].set_ylabel("R_E error x, y, z (rad)")
    axes[2, 0].set_ylabel("joint-4 distance (mm)")
    fig.suptitle("Per-step errors of the reproduced skills, CGMM-CGMR reference (Fig. 8.13)")
    return save_figure(fig, path, dpi=80)
