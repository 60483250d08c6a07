"""Robot reproduction on a Sawyer (thesis Alg. 6, Eqs. 7.15–7.20, Table 8.1; SPEC §8).

- :class:`Sawyer`: the DH model as a URDF, batched FK and Jacobians from pytorch-kinematics.
- :class:`NullSpaceIK`: end-effector pose first, elbow in the null space, batched over
  trajectories and time.
- :class:`Retargeting`: human arm states → robot targets; :class:`JointTrajectory`: export in the
  robot's own joint convention.

Needs the ``robot`` extra (``pip install 'torchcgmm[robot]'``).
"""

from ._ik import IKResult, NullSpaceIK, UnreachableTargetWarning
from ._retarget import OPENVR_TO_ROBOT, JointTrajectory, Retargeting
from ._sawyer import (
    DH_TABLE,
    JOINT_NAMES,
    NEUTRAL,
    ROBOT_LOWER,
    ROBOT_UPPER,
    URDF_PATH,
    Sawyer,
    dh_limits,
    dh_to_robot,
    robot_to_dh,
    sawyer_urdf,
)

__all__ = [
    "DH_TABLE", "JOINT_NAMES", "NEUTRAL", "OPENVR_TO_ROBOT", "ROBOT_LOWER", "ROBOT_UPPER", "URDF_PATH",
    "IKResult", "JointTrajectory", "NullSpaceIK", "Retargeting", "Sawyer", "UnreachableTargetWarning",
    "dh_limits", "dh_to_robot", "robot_to_dh", "sawyer_urdf",
]
