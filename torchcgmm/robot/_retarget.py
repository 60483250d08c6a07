"""Human states → robot targets (thesis Ch. 6.1, Eqs. 6.1–6.3; docs/concepts.md, "Perception" and "Robot motion") and trajectory export."""

from __future__ import annotations

import csv
import io
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .._files import write_atomically
from ._kinematics import quaternion_to_rotation, rotation_to_quaternion
from ._sawyer import JOINT_NAMES, ROBOT_LOWER, ROBOT_UPPER, dh_to_robot, robot_to_dh
from ._timing import DEFAULT_START, JointLimits, approach_segment, finite_difference_accelerations, retime_path

#: Relative tolerance of :meth:`JointTrajectory.validate` on the speed and acceleration limits
#: (the retiming plans within LIMIT_SLACK of them).
VALIDATION_SLACK = 0.01

#: OpenVR axes (x right, y up, −z forward) → robot base axes (x forward, y left, z up).
OPENVR_TO_ROBOT = ((0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0))


@dataclass
class Retargeting:
    """Map arm states ``s_t = (p_E, q_E, p_W)`` (shoulder frame, OpenVR axes) onto Sawyer targets.

    The human shoulder becomes the robot's base origin (joint 1's axis at joint 2's height, the
    thesis's world frame), positions are scaled by λ (Eqs. 6.1, 6.3) and rotated into the robot's
    axes; orientations are rotated alike: ``R_robot = A · R_E`` with ``A`` = :data:`OPENVR_TO_ROBOT`.

    Parameters
    ----------
    scale : float
        λ. The default 1.4 puts the 0.32 m human upper arm at 0.45 m, inside the range of joint 4's
        distance from the base origin (0.37–0.52 m), and the hand within 0.78 m (the flange
        reaches 1.13 m); how it was chosen: docs/design_measurements.md. If the recordings were
        already scaled in perception (``ViveConfig.scale``), use 1.
    rotation : 3×3 nested sequence
        ``A``: robot base axes in terms of the states' axes.
    offset : sequence of 3 floats
        Where the human shoulder goes, in the robot's base frame (metres).
    """

    scale: float = 1.4
    rotation: tuple = OPENVR_TO_ROBOT
    offset: tuple = field(default=(0.0, 0.0, 0.0))

    def __post_init__(self):
        A = np.asarray(self.rotation, dtype=float)
        if A.shape != (3, 3) or not np.allclose(A @ A.T, np.eye(3), atol=1e-6) or np.linalg.det(A) < 0:
            raise ValueError("Retargeting.rotation must be a proper 3×3 rotation matrix.")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"Retargeting.scale must be a positive float; got {self.scale!r}.")
        offset = np.asarray(self.offset, dtype=float)
        if offset.shape != (3,) or not np.isfinite(offset).all():
            raise ValueError(f"Retargeting.offset must be 3 finite numbers (metres); got {self.offset!r}.")

    def __call__(self, states, dtype=torch.float64, device=None):
        """Targets for :meth:`NullSpaceIK.solve`.

        Parameters
        ----------
        states : array-like of shape (..., T, 10)
            ``(p_E, q_E (w, x, y, z), p_W)`` per time step.

        Returns
        -------
        ee_pos : torch.Tensor of shape (..., T, 3)
        ee_quat : torch.Tensor of shape (..., T, 4)
        elbow_pos : torch.Tensor of shape (..., T, 3)
        """
        s = torch.as_tensor(states, dtype=dtype, device=device)
        if s.ndim < 2 or s.shape[-1] != 10:
            raise ValueError(f"states must have shape (..., T, 10) = (p_E, q_E, p_W); got {tuple(s.shape)}.")
        if not torch.isfinite(s).all():
            raise ValueError("states contain NaN or infinity.")
        norms = s[..., 3:7].norm(dim=-1)
        if bool((norms < 1e-6).any()):
            index = tuple(int(i) for i in (norms < 1e-6).nonzero()[0])
            raise ValueError(f"states[{', '.join(map(str, index))}, 3:7] is a zero quaternion: q_E must be a unit "
                             "(w, x, y, z) quaternion at every step.")
        s = s.clone()
        s[..., 3:7] = s[..., 3:7] / norms[..., None]
        A = torch.as_tensor(self.rotation, dtype=dtype, device=s.device)
        offset = torch.as_tensor(self.offset, dtype=dtype, device=s.device)
        ee_pos = self.scale * s[..., 0:3] @ A.T + offset
        elbow_pos = self.scale * s[..., 7:10] @ A.T + offset
        ee_quat = rotation_to_quaternion(A @ quaternion_to_rotation(s[..., 3:7]))
        return ee_pos, ee_quat, elbow_pos

    def inverse_positions(self, positions):
        """Robot-frame positions back to the states' frame and scale.

        Parameters
        ----------
        positions : torch.Tensor of shape (..., 3)

        Returns
        -------
        torch.Tensor of shape (..., 3)
        """
        A = torch.as_tensor(self.rotation, dtype=positions.dtype, device=positions.device)
        offset = torch.as_tensor(self.offset, dtype=positions.dtype, device=positions.device)
        return (positions - offset) @ A / self.scale


def _duration_message(seconds: float) -> dict:
    """``time_from_start`` as ROS 2's ``builtin_interfaces/Duration``."""
    nanoseconds = int(round(seconds * 1e9))
    return {"sec": nanoseconds // 1_000_000_000, "nanosec": nanoseconds % 1_000_000_000}


def _seconds(value) -> float:
    """Seconds from a ``time_from_start``: a Duration message or, as files before 0.3 wrote, a float."""
    if isinstance(value, dict):
        return float(value["sec"]) + 1e-9 * float(value["nanosec"])
    return float(value)


@dataclass
class JointTrajectory:
    """A joint trajectory in the robot's own convention, ready for a joint-trajectory controller.

    Attributes
    ----------
    times : ndarray of shape (T,)
        Seconds from the start, strictly increasing.
    positions : ndarray of shape (T, 7)
        Joint angles of ``joint_names`` in the robot's convention (radians).
    joint_names : tuple of str
    velocities, accelerations : ndarray of shape (T, 7) or None
        rad/s and rad/s² (a retimed trajectory has both).
    demonstration_times : ndarray of shape (T,) or None
        The demonstration time each point reproduces (NaN on an approach segment).

    Examples
    --------
    ``JointTrajectory.timed(ik_result.q[0], demo_times)`` retimes an IK solution within the real
    robot's limits, after an approach from the neutral pose; :meth:`save` writes it for a controller.
    """

    times: np.ndarray
    positions: np.ndarray
    joint_names: tuple = JOINT_NAMES
    velocities: np.ndarray | None = None
    accelerations: np.ndarray | None = None
    demonstration_times: np.ndarray | None = None

    @classmethod
    def from_dh(cls, q_dh, times) -> "JointTrajectory":
        """From IK output (DH angles), timed as given (positions only; see :meth:`timed`).

        Parameters
        ----------
        q_dh : array-like of shape (T, 7)
        times : array-like of shape (T,)
        """
        q = q_dh.detach().cpu().numpy() if isinstance(q_dh, torch.Tensor) else np.asarray(q_dh, dtype=float)
        trajectory = cls(np.asarray(times, dtype=float).copy(), dh_to_robot(q))
        trajectory.validate(limits=None)
        return trajectory

    @classmethod
    def timed(cls, q_dh, times, limits: JointLimits | None = None, *, sample_rate: float = 100.0,
              start=DEFAULT_START, keep_pace: bool = True) -> "JointTrajectory":
        """Retime an IK solution within the limits (TOPP-RA), after an approach from ``start``.

        Parameters
        ----------
        q_dh : array-like of shape (T, 7)
            DH joint angles at the demonstration's time steps.
        times : array-like of shape (T,)
            The demonstration's times.
        limits : JointLimits, optional
            Default: the real robot's (:class:`JointLimits`).
        sample_rate : float
            Points per second.
        start : sequence of 7 floats or None
            Robot-convention configuration the approach segment starts from (default Intera's
            neutral pose); ``None``: no approach, the trajectory starts at the path's first point.
        keep_pace : bool
            Never faster than demonstrated.

        Returns
        -------
        JointTrajectory
            Validated against ``limits``; :attr:`slowdown` and :attr:`approach_duration` tell how it was timed.
        """
        limits = JointLimits() if limits is None else limits
        path = cls.from_dh(q_dh, times)
        skill = retime_path(path.positions, path.times, limits, sample_rate=sample_rate, keep_pace=keep_pace)
        segments = [skill]
        if start is not None:
            start = np.asarray(start, dtype=float)
            if start.shape != (7,) or not np.isfinite(start).all():
                raise ValueError(f"start must be 7 finite joint angles (robot convention); got {start!r}.")
            segments.insert(0, approach_segment(start, path.positions[0], limits, sample_rate=sample_rate))
        offset, parts = 0.0, []
        for index, segment in enumerate(segments):
            keep = slice(1, None) if index else slice(None)  # the joint point appears once
            parts.append((segment.times[keep] + offset, *(value[keep] for value in segment[1:])))
            offset += segment.times[-1]
        times_, positions, velocities, accelerations, demo_times = (np.concatenate(column) for column in zip(*parts))
        trajectory = cls(times_, positions, JOINT_NAMES, velocities, accelerations, demo_times)
        trajectory.validate(limits)
        return trajectory

    @property
    def approach_duration(self) -> float:
        """Seconds before the first point that reproduces the demonstration (0 without an approach)."""
        if self.demonstration_times is None:
            return 0.0
        on_path = np.isfinite(self.demonstration_times)
        return float(self.times[np.argmax(on_path)] - self.times[0]) if on_path.any() else float(self.times[-1])

    @property
    def slowdown(self) -> float:
        """Duration of the reproduction over the demonstration's (1: as fast as demonstrated)."""
        if self.demonstration_times is None:
            return 1.0
        on_path = np.isfinite(self.demonstration_times)
        demonstrated = np.ptp(self.demonstration_times[on_path])
        return float(np.ptp(self.times[on_path]) / demonstrated) if demonstrated > 0 else 1.0

    def to_dh(self) -> np.ndarray:
        """DH angles, shape (T, 7)."""
        return robot_to_dh(self.positions)

    def validate(self, limits: JointLimits | None | str = "robot") -> None:
        """Raise ``ValueError`` naming the point, the joint and the limit if the trajectory cannot be sent.

        Parameters
        ----------
        limits : JointLimits, "robot" or None
            ``"robot"`` (default): the real robot's :class:`JointLimits`; ``None``: the layout and the
            position limits only. With limits, the velocities and accelerations (given, and by finite
            differences of the positions) and the step between points are checked too.
        """
        if tuple(self.joint_names) != JOINT_NAMES:
            raise ValueError(f"joint_names must be {list(JOINT_NAMES)}; got {list(self.joint_names)}.")
        if self.positions.ndim != 2 or self.positions.shape[1] != 7:
            raise ValueError(f"positions must have shape (T, 7); got {self.positions.shape}.")
        if self.times.shape != (self.positions.shape[0],):
            raise ValueError(f"times must have shape ({self.positions.shape[0]},); got {self.times.shape}.")
        if self.positions.shape[0] == 0:
            raise ValueError("The trajectory has no points.")
        for name in ("velocities", "accelerations"):
            value = getattr(self, name)
            if value is not None and value.shape != self.positions.shape:
                raise ValueError(f"{name} must have the shape of positions {self.positions.shape}; got {value.shape}.")
        arrays = [self.times, self.positions] + [v for v in (self.velocities, self.accelerations) if v is not None]
        if not all(np.isfinite(a).all() for a in arrays):
            raise ValueError("The trajectory contains NaN or infinity.")
        if self.times.size and (np.diff(self.times) <= 0).any():
            first = int(np.argmax(np.diff(self.times) <= 0)) + 1
            raise ValueError(f"times must be strictly increasing; point {first} is not.")
        limits = JointLimits() if isinstance(limits, str) and limits == "robot" else limits
        lower, upper = (np.asarray(ROBOT_LOWER), np.asarray(ROBOT_UPPER)) if limits is None else limits.arrays()[:2]
        low, high = self.positions < lower - 1e-6, self.positions > upper + 1e-6
        if (low | high).any():
            t, j = np.argwhere(low | high)[0]
            raise ValueError(f"Point {t} (t = {self.times[t]:.3f} s): {JOINT_NAMES[j]} = {self.positions[t, j]:.4f} rad "
                             f"is outside the limits [{lower[j]}, {upper[j]}].")
        if limits is None or len(self.times) < 2:
            return
        _, _, velocity, acceleration = limits.arrays()
        steps = np.abs(np.diff(self.positions, axis=0))
        finite_velocities = steps / np.diff(self.times)[:, None]
        checks = [("step", steps, limits.max_step, "rad", 1)]
        checks.append(("speed (finite difference)", finite_velocities, velocity, "rad/s", 1))
        checks.append(("acceleration (finite difference)", finite_difference_accelerations(self.times, self.positions),
                       acceleration, "rad/s²", 1))
        if self.velocities is not None:
            checks.append(("speed", self.velocities, velocity, "rad/s", 0))
        if self.accelerations is not None:
            checks.append(("acceleration", self.accelerations, acceleration, "rad/s²", 0))
        for name, values, limit, unit, shift in checks:
            over = np.abs(values) > np.broadcast_to(limit, (7,)) * (1.0 + VALIDATION_SLACK)
            if over.any():
                t, j = np.argwhere(over)[0]
                limit_j = float(np.broadcast_to(limit, (7,))[j])
                raise ValueError(
                    f"Point {t + shift} (t = {self.times[t + shift]:.3f} s): {JOINT_NAMES[j]} {name} "
                    f"{abs(values[t, j]):.4g} {unit} exceeds its limit {limit_j:.4g} {unit}. Retime the trajectory "
                    "(JointTrajectory.timed) or relax the limits (torchcgmm/conf/robot/sawyer.yaml).")

    def save(self, path) -> Path:
        """Write ``.json`` in the layout of ROS ``trajectory_msgs/JointTrajectory`` (``joint_names``;
        ``points`` with ``positions``, ``velocities``, ``accelerations`` and ``time_from_start`` as
        ``{sec, nanosec}``) or ``.csv`` (``time``, the positions, then ``<joint>_velocity`` and
        ``<joint>_acceleration`` columns when present)."""
        self.validate(limits=None)
        path = Path(path)
        extras = [(key, suffix, value) for key, suffix, value in (("velocities", "velocity", self.velocities),
                                                                   ("accelerations", "acceleration", self.accelerations))
                  if value is not None]
        # The whole file is formed in memory, then written through a temporary and a rename: a
        # failed or interrupted save leaves the previous file as it was.
        if path.suffix == ".csv":
            text = io.StringIO(newline="")
            writer = csv.writer(text)
            writer.writerow(["time", *self.joint_names,
                             *(f"{joint}_{suffix}" for _, suffix, _ in extras for joint in self.joint_names)])
            for index, (t, row) in enumerate(zip(self.times, self.positions)):
                writer.writerow([repr(float(t)), *(repr(float(v)) for v in row),
                                 *(repr(float(v)) for _, _, value in extras for v in value[index])])
            write_atomically(path, text.getvalue())
        elif path.suffix == ".json":
            points = []
            for index, (t, row) in enumerate(zip(self.times, self.positions)):
                point = {"positions": [float(v) for v in row]}
                point.update({key: [float(v) for v in value[index]] for key, _, value in extras})
                point["time_from_start"] = _duration_message(float(t))
                points.append(point)
            content = {"joint_names": list(self.joint_names), "points": points}
            if self.demonstration_times is not None:
                content["demonstration_times"] = [None if not np.isfinite(v) else float(v) for v in self.demonstration_times]
            write_atomically(path, json.dumps(content, indent=1))
        else:
            raise ValueError(f"Unknown trajectory format {path.suffix!r}; use a .csv or .json path.")
        return path

    @classmethod
    def load(cls, path) -> "JointTrajectory":
        """Read a file written by :meth:`save` (errors name the problem; a trajectory outside the
        real robot's speed or acceleration limits loads with a warning)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"Trajectory file {str(path)!r} does not exist.")
        velocities = accelerations = demonstration_times = None
        try:
            if path.suffix == ".csv":
                with path.open(newline="") as handle:
                    rows = list(csv.reader(handle))
                if not rows or rows[0][0] != "time":
                    raise ValueError("the header must be 'time,right_j0,…,right_j6'")
                header = rows[0]
                names = tuple(name for name in header[1:] if not name.endswith(("_velocity", "_acceleration")))
                data = np.array([[float(v) for v in row] for row in rows[1:]], dtype=float).reshape(-1, len(header))
                times, positions = data[:, 0], data[:, 1:1 + len(names)]
                columns = {name: index for index, name in enumerate(header)}
                for kind in ("velocity", "acceleration"):
                    if f"{JOINT_NAMES[0]}_{kind}" in columns:
                        value = data[:, [columns[f"{joint}_{kind}"] for joint in JOINT_NAMES]]
                        velocities, accelerations = (value, accelerations) if kind == "velocity" else (velocities, value)
            elif path.suffix == ".json":
                content = json.loads(path.read_text())
                names = tuple(content["joint_names"])
                points = content["points"]
                if not points:
                    raise ValueError("its 'points' list is empty")
                times = np.array([_seconds(p["time_from_start"]) for p in points], dtype=float)
                positions = np.array([p["positions"] for p in points], dtype=float).reshape(len(times), -1)
                if points and "velocities" in points[0]:
                    velocities = np.array([p["velocities"] for p in points], dtype=float).reshape(len(times), -1)
                if points and "accelerations" in points[0]:
                    accelerations = np.array([p["accelerations"] for p in points], dtype=float).reshape(len(times), -1)
                if "demonstration_times" in content:
                    demonstration_times = np.array([np.nan if v is None else v for v in content["demonstration_times"]],
                                                   dtype=float)
            else:
                raise ValueError(f"unknown format {path.suffix!r} (use .csv or .json)")
        except (ValueError, KeyError, TypeError, IndexError, json.JSONDecodeError) as exc:
            raise ValueError(f"{str(path)!r} is not a joint trajectory written by torchcgmm: {exc}") from exc
        trajectory = cls(times, positions, names, velocities, accelerations, demonstration_times)
        try:
            trajectory.validate(limits=None)
        except ValueError as exc:
            raise ValueError(f"{str(path)!r}: {exc}") from exc
        try:
            trajectory.validate()
        except ValueError as exc:
            warnings.warn(f"{str(path)!r} is outside the real robot's limits and cannot be executed as written: {exc}",
                          UserWarning, stacklevel=2)
        return trajectory
