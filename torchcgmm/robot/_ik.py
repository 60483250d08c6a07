"""Batched null-space inverse kinematics (thesis Alg. 6, Eqs. 7.15–7.20; docs/concepts.md, "Robot motion")."""

from __future__ import annotations

import numbers
import warnings
from dataclasses import dataclass

import numpy as np
import torch
from scipy.interpolate import CubicSpline
from sklearn.base import BaseEstimator

from .._validation import BOOLEAN, NONE, InstanceOf, Interval, validate_parameters
from ._kinematics import (
    clip_step,
    interpolate_configurations,
    null_space_step,
    quaternion_to_rotation,
    rotation_error,
)
from ._sawyer import Sawyer


class UnreachableTargetWarning(UserWarning):
    """Some targets could not be reached within the tolerances; the closest feasible motion is returned."""


class DiscontinuousMotionWarning(UserWarning):
    """The joint path jumps between consecutive time steps (no continuous solution was found)."""


#: :meth:`NullSpaceIK._iterate` stops a pose whose task error (m + rad) plus STALL_ELBOW_WEIGHT times
#: its elbow distance (m) improved by less than STALL_PROGRESS over STALL_WINDOW iterations.
STALL_WINDOW = 20
STALL_PROGRESS = 1e-7
STALL_ELBOW_WEIGHT = 0.01
#: Costs of :func:`continuous_path`, in radians of joint travel: a metre of position miss beyond the
#: tolerance, a radian of orientation miss, a metre of elbow distance, and a radian of joint step
#: beyond ``jump_threshold``.
MISS_COST_PER_METRE = 1e5
MISS_COST_PER_RADIAN = 1e4
ELBOW_COST_PER_METRE = 10.0
JUMP_COST_PER_RADIAN = 1e4


def continuous_path(node_cost: torch.Tensor, candidates: torch.Tensor, start: torch.Tensor,
                    jump_threshold: float) -> torch.Tensor:
    """The candidate per time step minimising node costs plus joint travel (Viterbi).

    The cost of a path is ``Σ_t node_cost[t, m_t] + Σ_t ‖q_t − q_{t−1}‖ + JUMP_COST_PER_RADIAN ·
    Σ_{t≥1} max(0, max_j |q_t − q_{t−1}|_j − jump_threshold)``, with ``q_{−1} = start`` (the way
    from the start is an approach segment, counted as travel only).

    Parameters
    ----------
    node_cost : torch.Tensor of shape (B, T, M)
    candidates : torch.Tensor of shape (B, T, M, n)
        Candidate configurations per time step.
    start : torch.Tensor of shape (B, n)
    jump_threshold : float

    Returns
    -------
    torch.Tensor of shape (B, T), long
        The chosen candidate per time step.
    """
    B, T, M, _ = candidates.shape

    def travel(previous, current):  # (B, M', n), (B, M, n) -> (B, M', M)
        difference = current[:, None] - previous[:, :, None]
        return difference.norm(dim=-1) + JUMP_COST_PER_RADIAN * (difference.abs().amax(dim=-1) - jump_threshold).clamp_min(0)

    total = node_cost[:, 0] + (candidates[:, 0] - start[:, None]).norm(dim=-1)  # an approach, not a jump
    back = torch.zeros(B, T, M, dtype=torch.long, device=candidates.device)
    for t in range(1, T):
        options = total[:, :, None] + travel(candidates[:, t - 1], candidates[:, t])  # (B, M', M)
        total, back[:, t] = options.min(dim=1)
        total = total + node_cost[:, t]
    path = torch.empty(B, T, dtype=torch.long, device=candidates.device)
    path[:, -1] = total.argmin(dim=1)
    for t in range(T - 1, 0, -1):
        path[:, t - 1] = back[:, t].gather(1, path[:, t:t + 1])[:, 0]
    return path


@dataclass
class IKResult:
    """What :meth:`NullSpaceIK.solve` returns; every tensor on the robot's device and dtype.

    Attributes
    ----------
    q : torch.Tensor of shape (B, T, 7)
        DH joint angles, inside the joint limits.
    position_error : torch.Tensor of shape (B, T)
        ‖p_E,target − f_E(q)‖ (metres).
    orientation_error : torch.Tensor of shape (B, T, 3)
        Axis-angle (x, y, z) of R_target R(q)ᵀ (radians), base frame.
    elbow_error : torch.Tensor of shape (B, T)
        ‖p_W,target − f_W(q)‖ (metres): the secondary, best-effort task.
    converged : torch.Tensor of shape (B, T), bool
        The iteration stopped (‖Δφ‖ ≤ tol) with the end-effector within the tolerances.
    iterations : torch.Tensor of shape (B, T), int
        Iterations spent on each step.
    """

    q: torch.Tensor
    position_error: torch.Tensor
    orientation_error: torch.Tensor
    elbow_error: torch.Tensor
    converged: torch.Tensor
    iterations: torch.Tensor

    @property
    def joint_steps(self) -> torch.Tensor:
        """Largest change of any joint between consecutive time steps ``(B, T − 1)``."""
        return (self.q[:, 1:] - self.q[:, :-1]).abs().amax(dim=-1)

    @property
    def max_joint_step(self) -> torch.Tensor:
        """Largest change of any joint between consecutive time steps, per trajectory ``(B,)``."""
        if self.q.shape[1] < 2:
            return self.q.new_zeros(self.q.shape[0])
        return self.joint_steps.amax(dim=1)


class NullSpaceIK(BaseEstimator):
    """Human-like inverse kinematics: end-effector pose first, elbow in the null space (Alg. 6).

    Each iteration computes the pose error ż (position; axis-angle of ``R_target R(φ)ᵀ``) and the
    elbow error ṗ, the step φ̇* of Eq. 7.19 with damped pseudo-inverses, clips it, and applies
    φ ← φ + α φ̇* (Eq. 7.20) until ‖α φ̇*‖ ≤ ``tol``. Joints that would leave their limits are
    frozen for the step (their Jacobian columns removed and the step recomputed) and the result is
    clamped, so every returned configuration is feasible.

    Batching: all B trajectories are solved together. Time steps are solved in order with warm
    starts (Alg. 6) on a coarse subset (every ``coarse_stride``-th step and the last); all
    remaining steps are then solved at once, each started from the joint-space interpolation of
    its coarse neighbours, so consecutive solutions stay on the same branch. ``coarse_stride=1`` is
    the plain sequential Algorithm 6.

    Parameters
    ----------
    robot : Sawyer, optional
        Default: ``Sawyer()``.
    step_size : float in (0, 1]
        α of Eq. 7.20.
    damping : float ≥ 0
        λ of the end-effector pseudo-inverse.
    null_damping : float > 0
        λ of the elbow task's pseudo-inverse; ``J_W (I − J_E⁺J_E)`` has rank ≤ 1, so this must
        be positive.
    max_step : float > 0
        Largest joint step per iteration (Euclidean norm, radians).
    tol : float > 0
        ε: stop when ‖Δφ‖ ≤ ε.
    max_iter : int ≥ 1
        Iteration cap for a time step (the first step from ``q0`` gets ``4 × max_iter``).
    position_tolerance, orientation_tolerance : float > 0
        A step counts as converged (and as reached) within these errors (m, rad).
    null_space : bool
        ``False``: plain damped least squares on the end-effector task (no elbow term).
    joint_limits : bool
        Respect the robot's limits.
    coarse_stride : int ≥ 1
        Spacing of the sequentially solved time steps.
    restarts : int ≥ 0
        Trajectories with a step not reached within the tolerances, or with a joint step above
        ``jump_threshold``, are solved again as ``restarts`` further tracks, each tracked through the
        whole trajectory from its own start (the neutral pose and seeded random configurations
        inside the limits), and the joint path is chosen across all tracks by dynamic programming
        (:func:`~torchcgmm.robot.continuous_path`): task misses cost most, then joint jumps, joint
        travel and the elbow distance. A track switch is taken only where it is cheaper than what
        it avoids, so the path stays on one IK branch wherever one branch reaches the targets.
        0 disables.
    limit_margin : float ≥ 0
        Distance (rad) the solutions keep from every joint limit (the real robot's controller
        stops at its limits; a path that rides a limit cannot be tracked).
    jump_threshold : float > 0
        A change of any joint above this (rad) between consecutive time steps is a jump: it
        triggers the restarts, and one that remains is reported (:class:`DiscontinuousMotionWarning`,
        ``IKResult.max_joint_step``).
    random_state : int
        Seed of the restart configurations.

    Examples
    --------
    >>> robot = Sawyer()
    >>> ik = NullSpaceIK(robot)
    >>> T, p_w = robot.fk(robot.neutral + 0.1)
    >>> from torchcgmm.robot import rotation_to_quaternion
    >>> result = ik.solve(T[:3, 3].reshape(1, 1, 3), rotation_to_quaternion(T[:3, :3]).reshape(1, 1, 4),
    ...                   p_w.reshape(1, 1, 3))
    >>> bool(result.converged.all())
    True
    """

    _parameter_constraints = {
        "robot": [NONE, InstanceOf(Sawyer, "torchcgmm.robot.Sawyer")],
        "step_size": [Interval(numbers.Real, 0, 1, closed="right")],
        "damping": [Interval(numbers.Real, 0, None, closed="left")],
        "null_damping": [Interval(numbers.Real, 0, None, closed="neither")],
        "max_step": [Interval(numbers.Real, 0, None, closed="neither")],
        "tol": [Interval(numbers.Real, 0, None, closed="neither")],
        "max_iter": [Interval(numbers.Integral, 1, None, closed="left")],
        "position_tolerance": [Interval(numbers.Real, 0, None, closed="neither")],
        "orientation_tolerance": [Interval(numbers.Real, 0, None, closed="neither")],
        "null_space": [BOOLEAN],
        "joint_limits": [BOOLEAN],
        "coarse_stride": [Interval(numbers.Integral, 1, None, closed="left")],
        "restarts": [Interval(numbers.Integral, 0, None, closed="left")],
        "limit_margin": [Interval(numbers.Real, 0, 0.5, closed="both")],
        "jump_threshold": [Interval(numbers.Real, 0, None, closed="neither")],
        "random_state": [Interval(numbers.Integral, 0, None, closed="left")],
    }

    def __init__(self, robot=None, *, step_size=1.0, damping=1e-3, null_damping=0.05, max_step=0.3, tol=1e-7,
                 max_iter=100, position_tolerance=1e-4, orientation_tolerance=1e-3, null_space=True,
                 joint_limits=True, coarse_stride=10, restarts=16, limit_margin=0.05, jump_threshold=0.2,
                 random_state=0):
        self.robot = robot
        self.step_size = step_size
        self.damping = damping
        self.null_damping = null_damping
        self.max_step = max_step
        self.tol = tol
        self.max_iter = max_iter
        self.position_tolerance = position_tolerance
        self.orientation_tolerance = orientation_tolerance
        self.null_space = null_space
        self.joint_limits = joint_limits
        self.coarse_stride = coarse_stride
        self.restarts = restarts
        self.limit_margin = limit_margin
        self.jump_threshold = jump_threshold
        self.random_state = random_state

    # ------------------------------------------------------------------ inputs
    def _robot(self) -> Sawyer:
        validate_parameters(self)
        return self.robot if self.robot is not None else Sawyer()

    @staticmethod
    def _check_targets(robot, ee_pos, ee_quat, elbow_pos):
        tensors = []
        for name, value, width in (("ee_pos", ee_pos, 3), ("ee_quat", ee_quat, 4), ("elbow_pos", elbow_pos, 3)):
            tensor = torch.as_tensor(value, dtype=robot.dtype, device=robot.device)
            if tensor.ndim != 3 or tensor.shape[-1] != width:
                raise ValueError(f"{name} must have shape (B, T, {width}); got {tuple(tensor.shape)}. "
                                 "Add the batch axis with x[None] for a single trajectory.")
            if not torch.isfinite(tensor).all():
                raise ValueError(f"{name} contains NaN or infinity; clean the reference trajectory first.")
            tensors.append(tensor)
        shapes = {tuple(t.shape[:2]) for t in tensors}
        if len(shapes) != 1:
            raise ValueError(f"ee_pos, ee_quat and elbow_pos must share (B, T); got {sorted(shapes)}.")
        if tensors[0].shape[1] == 0:
            raise ValueError("The trajectories have no time steps (T = 0).")
        if tensors[0].shape[0] == 0:
            raise ValueError("There are no trajectories to solve (B = 0).")
        norms = tensors[1].norm(dim=-1)
        if (norms < 1e-6).any():
            raise ValueError("ee_quat contains a zero quaternion; orientations must be unit (w, x, y, z) quaternions.")
        tensors[1] = tensors[1] / norms[..., None]
        return tensors

    def _initial(self, robot, q0, batch):
        if q0 is None:
            return robot.neutral.expand(batch, 7).clone()
        q0 = torch.as_tensor(q0, dtype=robot.dtype, device=robot.device)
        if q0.shape == (7,):
            q0 = q0.expand(batch, 7)
        if q0.shape != (batch, 7):
            raise ValueError(f"q0 must have shape (7,) or (B, 7) = ({batch}, 7); got {tuple(q0.shape)}.")
        if not torch.isfinite(q0).all():
            raise ValueError("q0 contains NaN or infinity.")
        if self.joint_limits and not robot.within_limits(q0).all():
            raise ValueError("q0 lies outside the joint limits (DH convention; see Sawyer.lower/upper). "
                             "Use robot_to_dh() on angles in the robot's own convention.")
        return q0.clone()

    # ------------------------------------------------------------------ core
    def _errors(self, robot, q, position, rotation, elbow):
        T, J_E, p_W, J_W = robot.jacobians(q)
        task = torch.cat([position - T[..., :3, 3], rotation_error(rotation, T[..., :3, :3])], dim=-1)
        return task, elbow - p_W, J_E, J_W

    def _bounds(self, robot):
        """The joint limits the solutions keep to: the robot's, ``limit_margin`` inside."""
        return robot.lower + self.limit_margin, robot.upper - self.limit_margin

    def _step(self, robot, q, task, elbow, J_E, J_W):
        step = self.step_size * null_space_step(J_E, J_W, task, elbow, self.damping, self.null_damping, self.null_space)
        step = clip_step(step, self.max_step)
        if self.joint_limits:
            lower, upper = self._bounds(robot)
            leaving = ((q + step < lower) & (step < 0)) | ((q + step > upper) & (step > 0))
            if leaving.any():
                free = (~leaving).to(q.dtype)[..., None, :]
                step = self.step_size * null_space_step(J_E * free, J_W * free, task, elbow, self.damping,
                                                        self.null_damping, self.null_space)
                step = clip_step(step * free.squeeze(-2), self.max_step)
            new = torch.minimum(torch.maximum(q + step, lower), upper)
        else:
            new = q + step
        return new

    def _iterate(self, robot, q, position, rotation, elbow, max_iter):
        """Solve a flat batch of poses; returns (q, iterations, stopped)."""
        n = q.shape[0]
        iterations = torch.zeros(n, dtype=torch.long, device=q.device)
        stopped = torch.zeros(n, dtype=torch.bool, device=q.device)
        active = torch.arange(n, device=q.device)
        checkpoint = None
        for iteration in range(max_iter):
            if active.numel() == 0:
                break
            qa = q[active]
            task, elbow_error, J_E, J_W = self._errors(robot, qa, position[active], rotation[active], elbow[active])
            new = self._step(robot, qa, task, elbow_error, J_E, J_W)
            q[active] = new
            iterations[active] += 1
            done = (new - qa).norm(dim=-1) <= self.tol
            if iteration % STALL_WINDOW == 0:
                # A pose pressed against a joint limit keeps taking steps without progress: stop it
                # when its errors improved by less than STALL_PROGRESS over the last window.
                error = task.norm(dim=-1) + STALL_ELBOW_WEIGHT * elbow_error.norm(dim=-1)
                if checkpoint is not None:
                    done = done | (checkpoint - error < STALL_PROGRESS)
                checkpoint = error
            stopped[active[done]] = True
            active = active[~done]
            if checkpoint is not None:
                checkpoint = checkpoint[~done]
        return q, iterations, stopped

    def solve(self, ee_pos, ee_quat, elbow_pos, q0=None) -> IKResult:
        """Joint trajectories reaching the end-effector poses with the elbow closest to its targets.

        Parameters
        ----------
        ee_pos : array-like of shape (B, T, 3)
            End-effector positions p_E (metres, base frame).
        ee_quat : array-like of shape (B, T, 4)
            End-effector orientations q_E as ``(w, x, y, z)``.
        elbow_pos : array-like of shape (B, T, 3)
            Targets p_W of joint 4's origin.
        q0 : array-like of shape (7,) or (B, 7), optional
            First configuration (DH); default Intera's neutral pose (the thesis's φ = 0 is outside
            the real robot's limits).

        Returns
        -------
        IKResult

        Warns
        -----
        UnreachableTargetWarning
            When some steps end outside the tolerances (out of reach, at a joint limit or a
            singularity); their best feasible configurations are returned.
        """
        robot = self._robot()
        position, quaternion, elbow = self._check_targets(robot, ee_pos, ee_quat, elbow_pos)
        rotation = quaternion_to_rotation(quaternion)
        q_start = self._initial(robot, q0, position.shape[0])
        q, iterations, stopped = self._track(robot, q_start, position, rotation, elbow)
        if self.restarts:
            self._retrack(robot, q_start, q, position, rotation, elbow, iterations, stopped)
        return self._result(robot, q, position, rotation, elbow, iterations, stopped)

    def _track(self, robot, q_start, position, rotation, elbow, coarse_budget=None):
        """Follow the targets in time from ``q_start (B, 7)``: the coarse steps in order, the rest
        in parallel from the interpolation of their neighbours. Returns (q, iterations, stopped)."""
        coarse_budget = self.max_iter * max(1, min(self.coarse_stride, 4)) if coarse_budget is None else coarse_budget
        B, T = position.shape[:2]
        q = torch.empty(B, T, 7, dtype=robot.dtype, device=robot.device)
        iterations = torch.zeros(B, T, dtype=torch.long, device=robot.device)
        stopped = torch.zeros(B, T, dtype=torch.bool, device=robot.device)
        coarse = list(range(0, T, self.coarse_stride))
        if coarse[-1] != T - 1:
            coarse.append(T - 1)
        current = q_start
        for index, t in enumerate(coarse):
            budget = 4 * self.max_iter if index == 0 else coarse_budget
            current, its, done = self._iterate(robot, current.clone(), position[:, t], rotation[:, t], elbow[:, t], budget)
            q[:, t], iterations[:, t], stopped[:, t] = current, its, done
        if len(coarse) < T:
            known = torch.as_tensor(coarse, device=robot.device)
            fill = torch.ones(T, dtype=torch.bool, device=robot.device)
            fill[known] = False
            start = interpolate_configurations(q[:, known], known, T)[:, fill].reshape(-1, 7)
            if self.joint_limits:
                lower, upper = self._bounds(robot)
                start = torch.minimum(torch.maximum(start, lower), upper)
            solved, its, done = self._iterate(robot, start, position[:, fill].reshape(-1, 3),
                                              rotation[:, fill].reshape(-1, 3, 3), elbow[:, fill].reshape(-1, 3),
                                              self.max_iter)
            q[:, fill], iterations[:, fill], stopped[:, fill] = solved.reshape(B, -1, 7), its.reshape(B, -1), done.reshape(B, -1)
        return q, iterations, stopped

    def _reached(self, robot, q, position, rotation):
        T_ee, _ = robot.fk(q)
        position_error = (position - T_ee[..., :3, 3]).norm(dim=-1)
        orientation_error = rotation_error(rotation, T_ee[..., :3, :3]).norm(dim=-1)
        return (position_error <= self.position_tolerance) & (orientation_error <= self.orientation_tolerance), position_error

    def _node_cost(self, robot, q, position, rotation, elbow):
        """:func:`continuous_path`'s cost of each configuration: misses beyond the tolerances, then
        the elbow distance."""
        T_ee, p_W = robot.fk(q)
        position_miss = ((position - T_ee[..., :3, 3]).norm(dim=-1) - self.position_tolerance).clamp_min(0)
        orientation_miss = (rotation_error(rotation, T_ee[..., :3, :3]).norm(dim=-1) - self.orientation_tolerance).clamp_min(0)
        return (MISS_COST_PER_METRE * position_miss + MISS_COST_PER_RADIAN * orientation_miss
                + ELBOW_COST_PER_METRE * (elbow - p_W).norm(dim=-1))

    def _retrack(self, robot, q_start, q, position, rotation, elbow, iterations, stopped) -> None:
        """Solve the trajectories with a miss or a jump again from ``restarts`` starts and choose
        the path across all tracks (in place); see ``restarts``."""
        reached, _ = self._reached(robot, q, position, rotation)
        steps = (q[:, 1:] - q[:, :-1]).abs().amax(dim=-1) if q.shape[1] > 1 else q.new_zeros(q.shape[0], 0)
        retry = ((~reached).any(dim=1) | (steps > self.jump_threshold).any(dim=1)).nonzero()[:, 0]
        if retry.numel() == 0:
            return
        n_starts, n_retry, T = self.restarts, retry.numel(), q.shape[1]
        generator = torch.Generator().manual_seed(self.random_state)
        random = torch.rand(max(n_starts - 1, 0), 7, generator=generator, dtype=torch.float64).to(robot.device, robot.dtype)
        lower, upper = self._bounds(robot)
        starts = torch.cat([robot.neutral[None], lower + (upper - lower) * random])[:n_starts]

        def expand(x):  # one track per (trajectory, start)
            return x[retry].repeat_interleave(n_starts, dim=0)

        # A track stuck against a limit would spend every coarse step's whole budget: the extra
        # tracks get max_iter iterations per coarse step.
        tracks, its, done = self._track(robot, starts.repeat(n_retry, 1), expand(position), expand(rotation), expand(elbow),
                                        self.max_iter)
        # Candidates: the first solve, then every track; (B', T, M, 7).
        candidates = torch.cat([q[retry][:, None], tracks.view(n_retry, n_starts, T, 7)], dim=1).transpose(1, 2)
        its = torch.cat([iterations[retry][:, None], its.view(n_retry, n_starts, T)], dim=1).transpose(1, 2)
        done = torch.cat([stopped[retry][:, None], done.view(n_retry, n_starts, T)], dim=1).transpose(1, 2)
        M = n_starts + 1
        node_cost = self._node_cost(robot, candidates, position[retry][:, :, None].expand(-1, -1, M, -1),
                                    rotation[retry][:, :, None].expand(-1, -1, M, -1, -1),
                                    elbow[retry][:, :, None].expand(-1, -1, M, -1))
        path = continuous_path(node_cost, candidates, q_start[retry], self.jump_threshold)
        pick = path[..., None]
        q[retry] = candidates.gather(2, pick[..., None].expand(-1, -1, 1, 7))[:, :, 0]
        iterations[retry] = its.gather(2, pick)[..., 0]
        stopped[retry] = done.gather(2, pick)[..., 0]

    def _result(self, robot, q, position, rotation, elbow, iterations, stopped) -> IKResult:
        T_ee, p_W = robot.fk(q)
        position_error = (position - T_ee[..., :3, 3]).norm(dim=-1)
        orientation_error = rotation_error(rotation, T_ee[..., :3, :3])
        elbow_error = (elbow - p_W).norm(dim=-1)
        reached = (position_error <= self.position_tolerance) & (orientation_error.norm(dim=-1) <= self.orientation_tolerance)
        converged = stopped & reached
        result = IKResult(q, position_error, orientation_error, elbow_error, converged, iterations)
        jumps = result.joint_steps > self.jump_threshold
        if bool(jumps.any()):
            b, t = (int(i) for i in jumps.nonzero()[0])
            warnings.warn(
                f"The joint path jumps: {int(jumps.sum())} steps change a joint by more than {self.jump_threshold:g} rad "
                f"(largest {float(result.max_joint_step.max()):.3g} rad; first at trajectory {b}, step {t} -> {t + 1}). "
                "No IK branch follows the targets continuously there; the robot would whip between configurations. "
                "Move the targets into the workspace (Retargeting.scale, offset) or raise restarts.",
                DiscontinuousMotionWarning, stacklevel=3)
        if not reached.all():
            missed = int((~reached).sum())
            warnings.warn(
                f"{missed} of {reached.numel()} targets were not reached within {self.position_tolerance:g} m / "
                f"{self.orientation_tolerance:g} rad (largest position error {float(position_error.max()):.4g} m, "
                f"orientation error {float(orientation_error.norm(dim=-1).max()):.4g} rad): out of reach, at a joint "
                "limit or near a singularity. The closest feasible configurations are returned; scale the targets "
                "down (Retargeting.scale) or move them closer to the robot.",
                UnreachableTargetWarning, stacklevel=3)
        return result

    def refine(self, q, times, targets_at, *, tolerance: float = 5e-5, max_rounds: int = 4):
        """Add IK solutions between the points of a joint path until its cubic spline stays on the targets.

        The retiming (:func:`~torchcgmm.robot.retime_path`) follows the not-a-knot cubic spline through
        the path's points; between two points the hand on that spline can leave a curved target path.
        Each round evaluates the spline halfway between neighbouring points and, where the hand is
        more than ``tolerance`` off the target there, solves that midpoint's IK warm-started from the
        spline (so it stays on the path's branch) and inserts it.

        Parameters
        ----------
        q : torch.Tensor of shape (T, 7)
            DH joint path.
        times : array-like of shape (T,)
            Its (demonstration) times, strictly increasing.
        targets_at : callable
            ``targets_at(times (N,))`` → ``(ee_pos (N, 3), ee_quat (N, 4), elbow_pos (N, 3))`` tensors:
            the targets at any time.
        tolerance : float
            Metres.
        max_rounds : int

        Returns
        -------
        q : torch.Tensor of shape (T', 7)
        times : ndarray of shape (T',)
        """
        robot = self._robot()
        q = torch.as_tensor(q, dtype=robot.dtype, device=robot.device)
        times = np.asarray(times, dtype=float)
        for _ in range(max_rounds):
            if len(times) < 2:
                break
            middle = 0.5 * (times[1:] + times[:-1])
            spline = CubicSpline(times, q.cpu().numpy())(middle)
            position, quaternion, elbow = targets_at(middle)
            start = torch.as_tensor(spline, dtype=robot.dtype, device=robot.device)
            hand = robot.fk(start)[0][:, :3, 3]
            off = (hand - position).norm(dim=-1) > tolerance
            if not bool(off.any()):
                break
            rotation = quaternion_to_rotation(quaternion / quaternion.norm(dim=-1, keepdim=True))
            if self.joint_limits:
                lower, upper = self._bounds(robot)
                start = torch.minimum(torch.maximum(start, lower), upper)
            solved, _, _ = self._iterate(robot, start[off].clone(), position[off], rotation[off], elbow[off], self.max_iter)
            order = np.argsort(np.concatenate([times, middle[off.cpu().numpy()]]), kind="stable")
            times = np.concatenate([times, middle[off.cpu().numpy()]])[order]
            q = torch.cat([q, solved])[torch.as_tensor(order, device=q.device)]
        return q, times

    def trace(self, ee_pos, ee_quat, elbow_pos, q0=None, n_iter: int | None = None) -> dict:
        """Errors after every iteration for single poses (thesis Fig. 8.12).

        Parameters
        ----------
        ee_pos : array-like of shape (N, 3)
        ee_quat : array-like of shape (N, 4)
        elbow_pos : array-like of shape (N, 3)
        q0 : array-like of shape (7,) or (N, 7), optional
        n_iter : int, optional
            Iterations to run (default ``max_iter``); no early stop.

        Returns
        -------
        dict of torch.Tensor
            ``position_error (I + 1, N)``, ``orientation_error (I + 1, N, 3)``, ``elbow_error (I + 1, N)``
            and ``q (I + 1, N, 7)``; row 0 is the start.
        """
        robot = self._robot()
        position, quaternion, elbow = (t[:, 0] for t in self._check_targets(
            robot, torch.as_tensor(ee_pos)[:, None], torch.as_tensor(ee_quat)[:, None], torch.as_tensor(elbow_pos)[:, None]))
        rotation = quaternion_to_rotation(quaternion)
        q = self._initial(robot, q0, position.shape[0])
        history = {"q": [], "position_error": [], "orientation_error": [], "elbow_error": []}
        for _ in range((self.max_iter if n_iter is None else n_iter) + 1):
            task, elbow_error, J_E, J_W = self._errors(robot, q, position, rotation, elbow)
            history["q"].append(q)
            history["position_error"].append(task[:, :3].norm(dim=-1))
            history["orientation_error"].append(task[:, 3:])
            history["elbow_error"].append(elbow_error.norm(dim=-1))
            q = self._step(robot, q, task, elbow_error, J_E, J_W)
        return {key: torch.stack(value) for key, value in history.items()}
