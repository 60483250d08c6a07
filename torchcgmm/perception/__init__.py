"""Vive perception (thesis Ch. 6, Eqs. 6.1–6.9; ``docs/concepts.md``, "Perception"): recordings → 10-D arm states.

**Conventions.** Poses are ``(x, y, z, qw, qx, qy, qz)``: position in metres, unit quaternion with
the scalar first, in the OpenVR frame. Timestamps are seconds. :func:`quaternion_to_matrix` and
:func:`matrix_to_quaternion` convert at every boundary.

**Recording format** (one CSV file per session, written by :func:`write_recording`): the header
``timestamp,trigger,hand_x,hand_y,hand_z,hand_qw,hand_qx,hand_qy,hand_qz,elbow_x,elbow_y,elbow_z,
elbow_qw,elbow_qx,elbow_qy,elbow_qz`` then one row per sample: strictly increasing timestamps,
the trigger as 0/1, the hand controller's pose and the elbow-mounted controller's pose.
:func:`read_recording` rejects a malformed or truncated file with a message naming the line and
field.

**States** (:func:`arm_states`): the elbow is the elbow controller's pose moved by
``elbow_offset`` in its own frame (6.4); the shoulder is the elbow moved by ``upper_arm`` along
the elbow frame's z axis (6.5–6.6); the world frame sits at the shoulder with the OpenVR axes
(6.7); every pose is expressed in it (6.8); ``p_E = λ p_hand`` (6.1),
``R_E = R_hand · ^hand R_E`` with columns n = (0, 1, 0), o = (1, 0, 0), a = (0, 0, −1) (6.2),
``p_W = λ p_elbow`` (6.3); ``s_t = (p_E, q_E, p_W) ∈ R¹⁰`` (6.9) with the quaternion's sign
continuous in time. Demonstrations are the runs of samples with the trigger pressed.
"""

from ._vive import (
    COLUMNS,
    HAND_TO_END_EFFECTOR,
    Recording,
    ViveConfig,
    arm_states,
    continuous_quaternions,
    demonstrations,
    matrix_to_quaternion,
    quaternion_to_matrix,
    read_recording,
    segment,
    write_recording,
)

__all__ = [
    "COLUMNS",
    "HAND_TO_END_EFFECTOR",
    "Recording",
    "ViveConfig",
    "arm_states",
    "continuous_quaternions",
    "demonstrations",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "read_recording",
    "segment",
    "write_recording",
]
