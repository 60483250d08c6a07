"""The Sawyer's kinematic model from the thesis's Denavit–Hartenberg table (Table 8.1; docs/concepts.md, "Robot motion").

The model is a URDF generated from the DH table by :func:`sawyer_urdf` (the copy shipped as
:data:`URDF_PATH` is this function's output, checked by the tests) and loaded with
pytorch-kinematics, which gives the batched forward kinematics and Jacobians; nothing here
multiplies DH matrices by hand. The end-effector frame is a tool frame on the DH flange, by
default the real robot's ``right_hand`` (:data:`RIGHT_HAND`).

Frames. Standard DH: link ``i`` is ``Rz(θ_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)``. The base frame has z
up and its origin on joint 1's axis at the height of joint 2 (``d_1 = 0``: the thesis moves the
world origin there, 0.317 m above the real robot's base). The URDF link ``dh_link{i}`` is the frame
after joint ``i`` rotated; joint ``i + 1`` sits at ``dh_link{i}``'s DH offset. ``W``, the point the
human elbow is mapped onto, is joint 4's origin (frame 3 of the DH chain; it depends on joints 1–3
only), and ``dh_ee`` is the flange frame after link 7.

Joint angles. The DH angles relate to the robot's own (``right_j0`` … ``right_j6``) as
``q_dh = [q0, q1 − π/2, q2, π − q3, q4, q5 + π, q6]``, found against the kinematic joints of
Rethink Robotics' ``sawyer_base.urdf.xacro`` (docs/design_measurements.md); the hand frame then
differs from the real one by a constant rotation about the flange axis (:data:`RIGHT_HAND`). The robot's joint
limits are mapped into the DH convention with it, so some DH intervals exclude 0: the thesis's
start ``φ = 0`` is outside the real robot's range, and :data:`NEUTRAL` (Intera's neutral pose)
is the default start instead.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from .._device import resolve_device, resolve_dtype
from ._kinematics import _pytorch_kinematics

#: Table 8.1: (a, α, d, θ-offset) per link, metres and radians.
DH_TABLE = (
    (0.081, -math.pi / 2, 0.0, 0.0),
    (0.0, -math.pi / 2, 0.1925, 0.0),
    (0.0, -math.pi / 2, 0.4, 0.0),
    (0.0, -math.pi / 2, 0.1685, 0.0),
    (0.0, -math.pi / 2, 0.4, 0.0),
    (0.0, -math.pi / 2, 0.1363, 0.0),
    (0.0, 0.0, 0.13375, 0.0),
)
JOINT_NAMES = tuple(f"right_j{i}" for i in range(7))
#: The real robot's limits, robot convention (radians), from Rethink's sawyer_description.
ROBOT_LOWER = (-3.0503, -3.8095, -3.0426, -3.0439, -2.9761, -2.9761, -4.7124)
ROBOT_UPPER = (3.0503, 2.2736, 3.0426, 3.0439, 2.9761, 2.9761, 4.7124)
#: Joint speed limits (rad/s), the ``velocity`` attributes of Rethink Robotics'
#: ``sawyer_description/urdf/sawyer_base.urdf.xacro`` (the same in the DH convention: the signs are ±1).
VELOCITY_LIMITS = (1.74, 1.328, 1.957, 1.957, 3.485, 3.485, 4.545)
#: Joint torque limits (N m), the ``effort`` attributes of the same file.
EFFORT_LIMITS = (80.0, 80.0, 40.0, 40.0, 9.0, 9.0, 9.0)
#: Joint acceleration limit for planning (rad/s²): Rethink Robotics' MoveIt configuration
#: (``sawyer_moveit_config/config/joint_limits.yaml``) plans with ``max_acceleration: 2.0`` on every joint.
ACCELERATION_LIMIT = 2.0
#: The real robot's ``right_hand`` frame in the DH flange frame ``dh_ee``: ``(xyz (m), rpy (rad))``.
#: Composed from the kinematic joints of ``sawyer_base.urdf.xacro`` (``right_j6``'s origin tilt of
#: −0.17453 rad and the ``right_hand`` joint's quarter turn): a turn of π/2 − 0.17453 rad (80°) about
#: the flange axis and 0.75 mm along it; with it the DH model reproduces the real ``right_hand``
#: pose to within 1 µm and 1e-5 rad over random configurations (``tests/robot``).
RIGHT_HAND = ((0.0, 0.0, 0.00075), (0.0, 0.0, 1.396266))
#: Intera's neutral pose, robot convention.
NEUTRAL_ROBOT = (0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161)
_SIGN = np.array([1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0])
_OFFSET = np.array([0.0, -math.pi / 2, 0.0, math.pi, 0.0, math.pi, 0.0])
#: Shipped copy of :func:`sawyer_urdf`'s output (package data: present in every install).
URDF_PATH = Path(__file__).resolve().parent / "data" / "sawyer_dh.urdf"


def _affine(q, scale, offset, name: str):
    q = q if isinstance(q, torch.Tensor) else np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != 7:  # (a trailing 1 would broadcast to all seven joints)
        raise ValueError(f"{name} must hold the 7 joint angles of the Sawyer in its last dimension, shape (..., 7); "
                         f"got shape {tuple(q.shape)}.")
    if isinstance(q, torch.Tensor):
        return q * torch.as_tensor(scale, dtype=q.dtype, device=q.device) + torch.as_tensor(
            offset, dtype=q.dtype, device=q.device)
    return q * scale + offset


def robot_to_dh(q_robot):
    """DH joint angles from the robot's (``q_dh = sign · q_robot + offset``).

    Parameters
    ----------
    q_robot : array-like or torch.Tensor of shape (..., 7)

    Returns
    -------
    Same type and shape.
    """
    return _affine(q_robot, _SIGN, _OFFSET, "q_robot")


def dh_to_robot(q_dh):
    """The robot's joint angles from DH ones (inverse of :func:`robot_to_dh`; the signs are ±1).

    Parameters
    ----------
    q_dh : array-like or torch.Tensor of shape (..., 7)

    Returns
    -------
    Same type and shape.
    """
    return _affine(q_dh, _SIGN, -_OFFSET * _SIGN, "q_dh")


def dh_limits():
    """Joint limits in the DH convention.

    Returns
    -------
    lower, upper : ndarray of shape (7,)
    """
    a, b = robot_to_dh(np.array(ROBOT_LOWER)), robot_to_dh(np.array(ROBOT_UPPER))
    return np.minimum(a, b), np.maximum(a, b)


#: Intera's neutral pose in the DH convention: the default first configuration of the IK.
NEUTRAL = tuple(float(v) for v in robot_to_dh(np.array(NEUTRAL_ROBOT)))


def sawyer_urdf(dh_table=DH_TABLE, tool_frame=RIGHT_HAND) -> str:
    """A URDF of the serial chain described by a standard DH table, with the real robot's limits.

    Parameters
    ----------
    dh_table : sequence of 7 tuples (a, α, d, θ-offset)
    tool_frame : (xyz, rpy)
        The tool frame in the flange frame ``dh_ee`` (default :data:`RIGHT_HAND`).

    Returns
    -------
    str
        Links ``dh_base``, ``dh_link1`` … ``dh_link7`` (after each joint's rotation), ``dh_ee`` and
        ``right_hand`` (the tool frame); revolute joints ``dh_j1`` … ``dh_j7`` about z with the
        position limits mapped into the DH convention and Rethink's velocity and effort limits
        (:data:`VELOCITY_LIMITS`, :data:`EFFORT_LIMITS`).
    """
    if any(row[3] != 0 for row in dh_table):
        raise ValueError("sawyer_urdf supports zero θ offsets only; fold the offsets into the joint angles.")
    lower, upper = dh_limits()
    lines = ['<?xml version="1.0"?>',
             "<!-- Generated by torchcgmm.robot.sawyer_urdf from the thesis's Table 8.1; do not edit. -->",
             '<robot name="sawyer_dh">', '  <link name="dh_base"/>']
    previous = (0.0, 0.0, 0.0, 0.0)  # the base frame carries no offset
    parent = "dh_base"
    for i, row in enumerate(dh_table, start=1):
        a, alpha, d, _ = previous
        lines += [
            f'  <link name="dh_link{i}"/>',
            f'  <joint name="dh_j{i}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="dh_link{i}"/>',
            f'    <origin xyz="{a!r} 0 {d!r}" rpy="{alpha!r} 0 0"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{float(lower[i - 1])!r}" upper="{float(upper[i - 1])!r}" '
            f'effort="{EFFORT_LIMITS[i - 1]!r}" velocity="{VELOCITY_LIMITS[i - 1]!r}"/>',
            "  </joint>",
        ]
        previous, parent = row, f"dh_link{i}"
    a, alpha, d, _ = previous
    lines += ['  <link name="dh_ee"/>', '  <joint name="dh_flange" type="fixed">', f'    <parent link="{parent}"/>',
              '    <child link="dh_ee"/>', f'    <origin xyz="{a!r} 0 {d!r}" rpy="{alpha!r} 0 0"/>', "  </joint>"]
    (x, y, z), (roll, pitch, yaw) = _tool_frame(tool_frame)
    lines += ['  <link name="right_hand"/>', '  <joint name="right_hand" type="fixed">', '    <parent link="dh_ee"/>',
              '    <child link="right_hand"/>', f'    <origin xyz="{x!r} {y!r} {z!r}" rpy="{roll!r} {pitch!r} {yaw!r}"/>',
              "  </joint>", "</robot>", ""]
    return "\n".join(lines)


def _tool_frame(tool_frame) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``tool_frame`` as ``((x, y, z), (roll, pitch, yaw))`` floats, validated."""
    try:
        xyz, rpy = (tuple(float(v) for v in part) for part in tool_frame)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"tool_frame must be (xyz, rpy): two sequences of 3 numbers (metres, radians); "
                         f"got {tool_frame!r}.") from exc
    if len(xyz) != 3 or len(rpy) != 3 or not all(math.isfinite(v) for v in xyz + rpy):
        raise ValueError(f"tool_frame must be (xyz, rpy): two sequences of 3 finite numbers (metres, radians); "
                         f"got {tool_frame!r}.")
    return xyz, rpy


def tool_transform(tool_frame=RIGHT_HAND) -> np.ndarray:
    """The 4 × 4 transform of a tool frame ``(xyz, rpy)`` in the flange frame (URDF's fixed-axis
    roll–pitch–yaw, ``R = Rz(yaw) Ry(pitch) Rx(roll)``; scipy's ``Rotation``)."""
    xyz, rpy = _tool_frame(tool_frame)
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    transform[:3, 3] = xyz
    return transform



class Sawyer:
    """The Sawyer arm of Table 8.1 with batched kinematics from pytorch-kinematics.

    Parameters
    ----------
    dtype : None, str or torch.dtype
        ``None``: float64 on the CPU, float32 on an accelerator (the library's rule).
    device : None, str or torch.device
    urdf : None, str or path
        ``None`` builds the model from :data:`DH_TABLE` (identical to :data:`URDF_PATH`);
        a path or URDF text must name the links ``dh_base``, ``dh_link4`` and ``dh_ee``.
    tool_frame : (xyz, rpy)
        The frame the end-effector targets and :meth:`fk` refer to, in the flange frame ``dh_ee``
        (metres; URDF roll–pitch–yaw, radians). The default :data:`RIGHT_HAND` is the real robot's
        ``right_hand`` frame; ``((0, 0, 0), (0, 0, 0))`` is the DH flange of Table 8.1.

    Attributes
    ----------
    lower, upper : torch.Tensor of shape (7,)
        Joint limits, DH convention.
    neutral : torch.Tensor of shape (7,)
        Intera's neutral pose, DH convention.
    joint_names : tuple of str
        The robot's names, ``right_j0`` … ``right_j6``.

    Examples
    --------
    >>> robot = Sawyer()
    >>> T_ee, p_elbow = robot.fk(robot.neutral)
    >>> T_ee.shape, p_elbow.shape
    (torch.Size([4, 4]), torch.Size([3]))
    """

    n_joints = 7
    joint_names = JOINT_NAMES

    def __init__(self, dtype=None, device=None, urdf=None, tool_frame=RIGHT_HAND):
        pk = _pytorch_kinematics()
        self.tool_frame = _tool_frame(tool_frame)
        self.device = resolve_device(device)
        self.dtype = resolve_dtype(dtype, self.device)
        if urdf is None:
            text = sawyer_urdf()
        elif isinstance(urdf, (str, Path)) and Path(str(urdf)).suffix == ".urdf":
            path = Path(urdf)
            if not path.is_file():
                raise FileNotFoundError(f"URDF file {str(path)!r} does not exist.")
            text = path.read_text()
        else:
            text = str(urdf)
        self._urdf = text
        try:
            self._ee_chain = pk.build_serial_chain_from_urdf(text, "dh_ee", "dh_base")
            self._elbow_chain = pk.build_serial_chain_from_urdf(text, "dh_link4", "dh_base")
        except Exception as exc:
            raise ValueError(
                "The URDF must describe a serial chain with links 'dh_base', 'dh_link4' and 'dh_ee' "
                f"(as sawyer_urdf() writes): {exc}"
            ) from exc
        if len(self._ee_chain.get_joint_parameter_names()) != 7:
            raise ValueError("The URDF's chain from 'dh_base' to 'dh_ee' must have 7 revolute joints.")
        self._ee_chain = self._ee_chain.to(dtype=self.dtype, device=self.device)
        self._elbow_chain = self._elbow_chain.to(dtype=self.dtype, device=self.device)
        lower, upper = self._ee_chain.get_joint_limits()
        self.lower = torch.as_tensor(lower, dtype=self.dtype, device=self.device)
        self.upper = torch.as_tensor(upper, dtype=self.dtype, device=self.device)
        self.neutral = torch.as_tensor(NEUTRAL, dtype=self.dtype, device=self.device)
        self.velocity_limits = torch.as_tensor(VELOCITY_LIMITS, dtype=self.dtype, device=self.device)
        self.tool = torch.as_tensor(tool_transform(self.tool_frame), dtype=self.dtype, device=self.device)

    def __repr__(self) -> str:
        return f"Sawyer(dtype={self.dtype}, device={self.device}, tool_frame={self.tool_frame})"

    def to(self, dtype=None, device=None) -> "Sawyer":
        """Move the model (a new object; this one is unchanged)."""
        return Sawyer(dtype=self.dtype if dtype is None else dtype, device=self.device if device is None else device,
                      urdf=self._urdf, tool_frame=self.tool_frame)

    def _flatten(self, q) -> tuple[torch.Tensor, tuple]:
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.ndim == 0 or q.shape[-1] != 7:
            raise ValueError(f"Joint angles must have shape (..., 7); got {tuple(q.shape)}.")
        if not torch.isfinite(q).all():
            raise ValueError("Joint angles contain NaN or infinity.")
        return q.reshape(-1, 7), q.shape[:-1]

    def fk(self, q):
        """Forward kinematics of the tool frame and of joint 4's origin (``f_E``, ``f_W`` of Eq. 7.15).

        Parameters
        ----------
        q : array-like or torch.Tensor of shape (..., 7)
            DH joint angles.

        Returns
        -------
        T_ee : torch.Tensor of shape (..., 4, 4)
        p_elbow : torch.Tensor of shape (..., 3)
        """
        flat, batch = self._flatten(q)
        T_ee = self._ee_chain.forward_kinematics(flat).get_matrix() @ self.tool
        p_elbow = self._elbow_chain.forward_kinematics(flat[:, :4]).get_matrix()[:, :3, 3]
        return T_ee.reshape(*batch, 4, 4), p_elbow.reshape(*batch, 3)

    def jacobians(self, q):
        """Poses and geometric Jacobians (base frame) of the tool frame and of joint 4's origin.

        Parameters
        ----------
        q : array-like or torch.Tensor of shape (..., 7)

        Returns
        -------
        T_ee : torch.Tensor of shape (..., 4, 4)
        J_E : torch.Tensor of shape (..., 6, 7)
            Linear rows first (Eq. 7.16).
        p_elbow : torch.Tensor of shape (..., 3)
        J_W : torch.Tensor of shape (..., 3, 7)
            Linear Jacobian of joint 4's origin; columns 4–7 are zero (Eq. 7.18).
        """
        flat, batch = self._flatten(q)
        J_E, T_flange = self._ee_chain.jacobian(flat, ret_eef_pose=True)
        # The tool point moves with the flange: v = v_flange + ω × (R_flange p_tool).
        lever = T_flange[:, :3, :3] @ self.tool[:3, 3]
        J_E = torch.cat([J_E[:, :3] + torch.linalg.cross(J_E[:, 3:], lever[:, :, None].expand_as(J_E[:, 3:]), dim=1),
                         J_E[:, 3:]], dim=1)
        T_ee = T_flange @ self.tool
        J_W4, T_W = self._elbow_chain.jacobian(flat[:, :4], ret_eef_pose=True)
        J_W = torch.cat([J_W4[:, :3], J_W4.new_zeros(flat.shape[0], 3, 3)], dim=-1)
        return (T_ee.reshape(*batch, 4, 4), J_E.reshape(*batch, 6, 7),
                T_W[:, :3, 3].reshape(*batch, 3), J_W.reshape(*batch, 3, 7))

    def joint_positions(self, q) -> torch.Tensor:
        """Origins of the base, of every joint frame and of the flange: the skeleton to draw.

        Parameters
        ----------
        q : array-like or torch.Tensor of shape (..., 7)

        Returns
        -------
        torch.Tensor of shape (..., 9, 3)
            Base, joints 1–7 (after rotation) and the tool frame's origin.
        """
        flat, batch = self._flatten(q)
        frames = self._ee_chain.forward_kinematics(flat, end_only=False)
        names = ["dh_base"] + [f"dh_link{i}" for i in range(1, 8)]
        tool = (frames["dh_ee"].get_matrix() @ self.tool)[:, :3, 3]
        points = torch.stack([frames[name].get_matrix()[:, :3, 3] for name in names] + [tool], dim=1)
        return points.reshape(*batch, 9, 3)

    def within_limits(self, q, tolerance: float = 1e-9) -> torch.Tensor:
        """Whether each configuration lies inside the joint limits.

        Parameters
        ----------
        q : torch.Tensor of shape (..., 7)

        Returns
        -------
        torch.Tensor of shape (...), bool
        """
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        return ((q >= self.lower - tolerance) & (q <= self.upper + tolerance)).all(dim=-1)
