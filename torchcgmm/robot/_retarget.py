"""Human states → robot targets (thesis Ch. 6.1, Eqs. 6.1–6.3; SPEC §7–8) and trajectory export."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..kernels.kinematics import quaternion_to_rotation, rotation_to_quaternion
from ._sawyer import JOINT_NAMES, ROBOT_LOWER, ROBOT_UPPER, dh_to_robot, robot_to_dh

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
        reaches 1.13 m). Measured on the ten synthetic skills (first demo each): λ = 1.4 reaches
        every step of 8 skills (SA 99 %, TH 50 %: the overhead throw needs more than the wrist's
        range) with mean elbow distances 40–146 mm; λ = 1.6 reaches TE 59 %, TH 44 %, SA 86 % and
        the elbow distances grow to 117–199 mm. If the recordings were already scaled in perception
        (``ViveConfig.scale``), use 1.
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
        if np.asarray(self.offset, dtype=float).shape != (3,):
            raise ValueError("Retargeting.offset must have 3 entries (metres).")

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
    """

    times: np.ndarray
    positions: np.ndarray
    joint_names: tuple = JOINT_NAMES

    @classmethod
    def from_dh(cls, q_dh, times) -> "JointTrajectory":
        """From IK output (DH angles).

        Parameters
        ----------
        q_dh : array-like of shape (T, 7)
        times : array-like of shape (T,)
        """
        q = q_dh.detach().cpu().numpy() if isinstance(q_dh, torch.Tensor) else np.asarray(q_dh, dtype=float)
        trajectory = cls(np.asarray(times, dtype=float).copy(), dh_to_robot(q))
        trajectory.validate()
        return trajectory

    def to_dh(self) -> np.ndarray:
        """DH angles, shape (T, 7)."""
        return robot_to_dh(self.positions)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the problem if the trajectory cannot be sent to the robot."""
        if tuple(self.joint_names) != JOINT_NAMES:
            raise ValueError(f"joint_names must be {list(JOINT_NAMES)}; got {list(self.joint_names)}.")
        if self.positions.ndim != 2 or self.positions.shape[1] != 7:
            raise ValueError(f"positions must have shape (T, 7); got {self.positions.shape}.")
        if self.times.shape != (self.positions.shape[0],):
            raise ValueError(f"times must have shape ({self.positions.shape[0]},); got {self.times.shape}.")
        if not (np.isfinite(self.times).all() and np.isfinite(self.positions).all()):
            raise ValueError("The trajectory contains NaN or infinity.")
        if self.times.size and (np.diff(self.times) <= 0).any():
            first = int(np.argmax(np.diff(self.times) <= 0)) + 1
            raise ValueError(f"times must be strictly increasing; point {first} is not.")
        low = self.positions < np.asarray(ROBOT_LOWER) - 1e-6
        high = self.positions > np.asarray(ROBOT_UPPER) + 1e-6
        if (low | high).any():
            t, j = np.argwhere(low | high)[0]
            raise ValueError(f"Point {t}: {JOINT_NAMES[j]} = {self.positions[t, j]:.4f} rad is outside the robot's "
                             f"limits [{ROBOT_LOWER[j]}, {ROBOT_UPPER[j]}].")

    def save(self, path) -> Path:
        """Write ``.csv`` (``time,right_j0,…``) or ``.json`` (``joint_names`` and ``points`` with
        ``positions`` and ``time_from_start``, as in ROS ``trajectory_msgs/JointTrajectory``)."""
        self.validate()
        path = Path(path)
        if path.suffix == ".csv":
            with path.open("w", newline="") as handle:
                writer = csv.writer(handle)
                writer.writerow(["time", *self.joint_names])
                for t, row in zip(self.times, self.positions):
                    writer.writerow([repr(float(t)), *(repr(float(v)) for v in row)])
        elif path.suffix == ".json":
            points = [{"positions": [float(v) for v in row], "time_from_start": float(t)}
                      for t, row in zip(self.times, self.positions)]
            path.write_text(json.dumps({"joint_names": list(self.joint_names), "points": points}, indent=1))
        else:
            raise ValueError(f"Unknown trajectory format {path.suffix!r}; use a .csv or .json path.")
        return path

    @classmethod
    def load(cls, path) -> "JointTrajectory":
        """Read a file written by :meth:`save` (validated; errors name the problem)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"Trajectory file {str(path)!r} does not exist.")
        try:
            if path.suffix == ".csv":
                with path.open(newline="") as handle:
                    rows = list(csv.reader(handle))
                if not rows or rows[0][0] != "time":
                    raise ValueError("the header must be 'time,right_j0,…,right_j6'")
                names = tuple(rows[0][1:])
                data = np.array([[float(v) for v in row] for row in rows[1:]], dtype=float).reshape(-1, len(rows[0]))
                times, positions = data[:, 0], data[:, 1:]
            elif path.suffix == ".json":
                content = json.loads(path.read_text())
                names = tuple(content["joint_names"])
                times = np.array([p["time_from_start"] for p in content["points"]], dtype=float)
                positions = np.array([p["positions"] for p in content["points"]], dtype=float).reshape(len(times), -1)
            else:
                raise ValueError(f"unknown format {path.suffix!r} (use .csv or .json)")
        except (ValueError, KeyError, TypeError, IndexError, json.JSONDecodeError) as exc:
            raise ValueError(f"{str(path)!r} is not a joint trajectory written by torchcgmm: {exc}") from exc
        trajectory = cls(times, positions, names)
        trajectory.validate()
        return trajectory
