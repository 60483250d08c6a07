"""Robot reproduction on a Sawyer (thesis Alg. 6, Eqs. 7.15–7.20, Table 8.1; docs/concepts.md, "Robot motion").

- The batched kernels of the null-space IK (joint steps, rotation errors, quaternion
  conversions from pytorch-kinematics' ``transforms``).
- :class:`Sawyer`: the DH model as a URDF, batched FK and Jacobians from pytorch-kinematics.
- :class:`NullSpaceIK`: end-effector pose first, elbow in the null space, batched over
  trajectories and time.
- :class:`Retargeting`: human arm states → robot targets; :class:`JointTrajectory`: export in the
  robot's own joint convention, retimed within the real robot's limits (:class:`JointLimits`,
  :func:`retime_path`: TOPP-RA from ``toppra``).

Needs the ``robot`` extra (``pip install 'torchcgmm[robot]'``).
"""

from ._ik import DiscontinuousMotionWarning, IKResult, NullSpaceIK, UnreachableTargetWarning, continuous_path
from ._kinematics import (
    clip_step,
    damped_pseudo_inverse,
    interpolate_configurations,
    null_space_projector,
    null_space_step,
    quaternion_to_rotation,
    rotation_error,
    rotation_to_quaternion,
)
from ._retarget import OPENVR_TO_ROBOT, JointTrajectory, Retargeting
from ._sawyer import (
    ACCELERATION_LIMIT,
    DH_TABLE,
    EFFORT_LIMITS,
    JOINT_NAMES,
    NEUTRAL,
    RIGHT_HAND,
    ROBOT_LOWER,
    ROBOT_UPPER,
    URDF_PATH,
    VELOCITY_LIMITS,
    Sawyer,
    dh_limits,
    dh_to_robot,
    robot_to_dh,
    sawyer_urdf,
    tool_transform,
)
from ._timing import (
    DEFAULT_START,
    JointLimits,
    TimedSegment,
    approach_segment,
    finite_difference_accelerations,
    retime_path,
)

__all__ = [
    "clip_step", "damped_pseudo_inverse", "interpolate_configurations", "null_space_projector", "null_space_step",
    "quaternion_to_rotation", "rotation_error", "rotation_to_quaternion",
    "ACCELERATION_LIMIT", "DEFAULT_START", "DH_TABLE", "EFFORT_LIMITS", "JOINT_NAMES", "NEUTRAL", "OPENVR_TO_ROBOT", "RIGHT_HAND",
    "ROBOT_LOWER", "ROBOT_UPPER", "URDF_PATH", "VELOCITY_LIMITS",
    "DiscontinuousMotionWarning", "IKResult", "JointLimits", "JointTrajectory", "TimedSegment", "approach_segment",
    "finite_difference_accelerations", "retime_path", "NullSpaceIK", "Retargeting", "Sawyer",
    "UnreachableTargetWarning", "continuous_path", "dh_limits", "dh_to_robot", "robot_to_dh", "sawyer_urdf",
    "tool_transform",
]
