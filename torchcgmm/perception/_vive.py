"""Vive recordings: the CSV format, the transforms of Eqs. 6.1–6.9 (controller poses → 10-D states)
and trigger segmentation."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .._files import write_atomically

COLUMNS = (
    ["timestamp", "trigger"]
    + [f"hand_{k}" for k in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    + [f"elbow_{k}" for k in ("x", "y", "z", "qw", "qx", "qy", "qz")]
)
#: ^hand R_E of Eq. 6.2: columns n = (0, 1, 0), o = (1, 0, 0), a = (0, 0, -1).
HAND_TO_END_EFFECTOR = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass
class ViveConfig:
    """Geometry of the Vive setup (``docs/concepts.md``, "Perception"); all lengths in metres."""

    elbow_offset: tuple = (0.0, 0.05, 0.0)  # elbow in the elbow controller's frame
    upper_arm: float = 0.32  # shoulder along the elbow frame's z axis
    scale: float = 1.0  # λ, human-to-robot scale
    hand_to_end_effector: np.ndarray = field(default_factory=lambda: HAND_TO_END_EFFECTOR.copy())
    shoulder: str = "mean"  # world origin: the "mean" or "first" inferred shoulder position

    def __post_init__(self):
        offset = np.asarray(self.elbow_offset, dtype=np.float64)
        if offset.shape != (3,) or not np.isfinite(offset).all():
            raise ValueError(f"ViveConfig.elbow_offset must be 3 finite numbers (metres); got {self.elbow_offset!r}.")
        for name in ("upper_arm", "scale"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.integer, np.floating)) and np.isfinite(value) and value > 0):
                raise ValueError(f"ViveConfig.{name} must be a positive number; got {value!r}.")
        rotation = np.asarray(self.hand_to_end_effector, dtype=np.float64)
        if (rotation.shape != (3, 3) or not np.isfinite(rotation).all()
                or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0):
            raise ValueError("ViveConfig.hand_to_end_effector must be a proper 3×3 rotation matrix (Eq. 6.2's "
                             f"hand-to-end-effector axes); got {self.hand_to_end_effector!r}.")
        if self.shoulder not in ("mean", "first"):
            raise ValueError(f"ViveConfig.shoulder must be 'mean' or 'first'; got {self.shoulder!r}.")


@dataclass
class Recording:
    """One Vive session: ``timestamps (T,)``, ``trigger (T,)`` bool, ``hand (T, 7)``, ``elbow (T, 7)``."""

    timestamps: np.ndarray
    trigger: np.ndarray
    hand: np.ndarray
    elbow: np.ndarray


# ----------------------------------------------------------------------------- rotations


def _finite(value, trailing: tuple, name: str, what: str) -> np.ndarray:
    """``value`` as a float64 array of shape ``(..., *trailing)`` with finite entries (else a ValueError)."""
    array = np.asarray(value, dtype=np.float64)
    if array.ndim < len(trailing) or array.shape[array.ndim - len(trailing):] != trailing:
        shape = "(..., " + ", ".join(map(str, trailing)) + ")"
        raise ValueError(f"{name} must hold {what}, shape {shape}; got shape {array.shape}.")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or infinity; {what} must be finite.")
    return array


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from quaternions ``(w, x, y, z)``: ``(..., 4) → (..., 3, 3)`` (scipy's
    ``Rotation``, which normalises them)."""
    q = _finite(q, (4,), "q", "quaternions (w, x, y, z)")
    if q.size == 0:
        return np.zeros((*q.shape[:-1], 3, 3))
    return Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_matrix().reshape(*q.shape[:-1], 3, 3)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)`` with ``w ≥ 0`` from rotation matrices ``(..., 3, 3)``
    (scipy's ``Rotation``, canonical sign)."""
    R = _finite(R, (3, 3), "R", "rotation matrices")
    if R.size == 0:
        return np.zeros((*R.shape[:-2], 4))
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(canonical=True, scalar_first=True).reshape(*R.shape[:-2], 4)


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip signs so that consecutive quaternions ``(T, 4)`` have a non-negative dot product."""
    q = np.array(_finite(q, (4,), "q", "quaternions (w, x, y, z)"), dtype=np.float64)
    if q.ndim != 2:
        raise ValueError(f"q must be a sequence of quaternions, shape (T, 4); got shape {q.shape}.")
    flips = np.sum(q[1:] * q[:-1], axis=1) < 0
    signs = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    return q * signs[:, None]


def _pose_matrix(pose: np.ndarray) -> np.ndarray:
    T = np.zeros(pose.shape[:-1] + (4, 4))
    T[..., :3, :3] = quaternion_to_matrix(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


# ----------------------------------------------------------------------------- file format


def write_recording(path, recording: Recording) -> Path:
    """Write a recording in the documented CSV format."""
    _validate(recording, source=str(path))
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(COLUMNS)
    for t, trig, hand, elbow in zip(recording.timestamps, recording.trigger, recording.hand, recording.elbow):
        writer.writerow([repr(float(t)), int(bool(trig))] + [repr(float(v)) for v in hand] + [repr(float(v)) for v in elbow])
    return write_atomically(path, text.getvalue())  # a failed write leaves an earlier recording as it was


def _validate(recording: Recording, source: str) -> None:
    T = len(recording.timestamps)
    for name, array, width in (("hand", recording.hand, 7), ("elbow", recording.elbow, 7)):
        if np.shape(array) != (T, width):
            raise ValueError(f"{source}: {name} poses must have shape ({T}, 7); got {np.shape(array)}.")
    for name in ("timestamps", "hand", "elbow"):
        finite = np.isfinite(np.asarray(getattr(recording, name), dtype=np.float64))
        if not finite.all():
            raise ValueError(f"{source}: {name} contains NaN or infinity (sample {int(np.argwhere(~finite)[0][0])}).")
    for name in ("hand", "elbow"):
        norms = np.linalg.norm(np.asarray(getattr(recording, name), dtype=np.float64)[:, 3:], axis=1)
        if (norms < 1e-6).any():
            raise ValueError(f"{source}: {name} sample {int(np.argmax(norms < 1e-6))} has a zero quaternion; poses "
                             "must be (x, y, z, qw, qx, qy, qz) with a unit quaternion.")
    if T < 2:
        raise ValueError(f"{source}: a recording needs at least 2 samples; got {T}.")
    if not np.all(np.diff(recording.timestamps) > 0):
        line = int(np.argmax(np.diff(recording.timestamps) <= 0)) + 3
        raise ValueError(f"{source}: timestamps must increase strictly; line {line} does not.")


def read_recording(path, quaternion_tolerance: float = 1e-3) -> Recording:
    """Read and validate a recording written in the documented CSV format.

    Raises
    ------
    ValueError
        Naming the line and field of the first problem (blank lines are skipped): wrong header, a
        short (truncated) row, a non-numeric or non-finite value, a trigger other than 0/1, a
        non-unit quaternion, timestamps that do not increase, or positions implausible in metres.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:  # a byte-order mark is not part of the header
            rows = list(csv.reader(handle))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path} is not a text CSV recording (byte {exc.start} is not UTF-8); recordings are "
                         f"CSV files with the header {','.join(COLUMNS)}.") from None
    except csv.Error as exc:
        raise ValueError(f"{path} is not a CSV recording: {exc}.") from None
    if not rows or rows[0] != COLUMNS:
        got = ",".join(rows[0]) if rows else "nothing"
        got = got if len(got) <= 200 else got[:200] + f"… ({len(got)} characters)"
        raise ValueError(f"{path}: line 1 must be the header {','.join(COLUMNS)}; got {got!r}.")
    values = []
    for line, row in enumerate(rows[1:], start=2):
        if not any(field.strip() for field in row):  # a blank line (an editor's trailing newline) holds no sample
            continue
        if len(row) != len(COLUMNS):
            raise ValueError(f"{path}: line {line} has {len(row)} fields, expected {len(COLUMNS)} "
                             "(a truncated or malformed row).")
        numbers = []
        for name, text in zip(COLUMNS, row):
            try:
                number = float(text)
            except ValueError:
                raise ValueError(f"{path}: line {line}, field {name}: {text!r} is not a number.") from None
            if not np.isfinite(number):
                raise ValueError(f"{path}: line {line}, field {name}: {text} is not finite.")
            numbers.append(number)
        if numbers[1] not in (0.0, 1.0):
            raise ValueError(f"{path}: line {line}, field trigger: {row[1]!r} must be 0 or 1.")
        values.append(numbers)
    data = np.asarray(values, dtype=np.float64).reshape(-1, len(COLUMNS))
    recording = Recording(data[:, 0], data[:, 1] > 0.5, data[:, 2:9].copy(), data[:, 9:16].copy())
    _validate(recording, source=str(path))
    for name, poses, first_field in (("hand", recording.hand, 2), ("elbow", recording.elbow, 9)):
        norms = np.linalg.norm(poses[:, 3:], axis=1)
        bad = np.abs(norms - 1.0) > quaternion_tolerance
        if bad.any():
            line = int(np.argmax(bad)) + 2
            raise ValueError(f"{path}: line {line}, fields {name}_qw..{name}_qz: the quaternion has norm "
                             f"{norms[bad][0]:.4f}, not 1; poses must be (x, y, z, qw, qx, qy, qz).")
        poses[:, 3:] /= norms[:, None]
        far = np.abs(poses[:, :3]).max(axis=1) > 10.0
        if far.any():
            raise ValueError(f"{path}: line {int(np.argmax(far)) + 2}, {name} position beyond 10 m: positions must be "
                             "in metres (millimetres?).")
    return recording


# ----------------------------------------------------------------------------- transforms


def arm_states(recording: Recording, config: ViveConfig | None = None):
    """The 10-D states ``s_t = (p_E, q_E, p_W)`` of every sample (Eqs. 6.1–6.9).

    Returns
    -------
    states : ndarray of shape (T, 10)
    shoulder : ndarray of shape (3,)
        The world origin in the OpenVR frame.
    """
    config = ViveConfig() if config is None else config
    _validate(recording, "recording")
    elbow_frames = _pose_matrix(np.asarray(recording.elbow, dtype=np.float64))
    offset = np.eye(4)
    offset[:3, 3] = config.elbow_offset
    elbow = elbow_frames @ offset  # ^VR T_elbow = T_A · ^A T_elbow      (6.4)
    upper = np.eye(4)
    upper[:3, 3] = (0.0, 0.0, config.upper_arm)
    shoulder_positions = (elbow @ upper)[:, :3, 3]  # ^VR T_shoulder       (6.5–6.6)
    shoulder = shoulder_positions.mean(axis=0) if config.shoulder == "mean" else shoulder_positions[0]
    hand = _pose_matrix(np.asarray(recording.hand, dtype=np.float64))
    # World frame at the shoulder, OpenVR axes (6.7); T = ^VR T_world⁻¹ · ^VR T (6.8).
    p_hand = hand[:, :3, 3] - shoulder
    p_elbow = elbow[:, :3, 3] - shoulder
    rotation = hand[:, :3, :3] @ config.hand_to_end_effector  # (6.2)
    q = continuous_quaternions(matrix_to_quaternion(rotation))
    states = np.column_stack([config.scale * p_hand, q, config.scale * p_elbow])  # (6.1), (6.3), (6.9)
    return states, shoulder


def segment(recording: Recording) -> list[slice]:
    """The runs of consecutive samples with the trigger pressed (a demo starts on press, ends on release)."""
    pressed = np.asarray(recording.trigger, dtype=bool).astype(np.int8)
    edges = np.diff(np.concatenate([[0], pressed, [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [slice(int(a), int(b)) for a, b in zip(starts, stops) if b - a >= 2]


def demonstrations(recording: Recording, config: ViveConfig | None = None) -> list[np.ndarray]:
    """The 10-D state trajectories ``(T_i, 10)`` of every trigger-delimited demonstration.

    Each demo's quaternions are continuous in time and signed so that its first one has
    ``w ≥ 0``: demos of a skill then share a hemisphere, whatever came before them in the
    session (without this, averaging or regressing quaternions across demos can cancel them;
    docs/design_measurements.md).
    """
    states, _ = arm_states(recording, config)
    demos = []
    for part in segment(recording):
        demo = states[part].copy()
        if demo[0, 3] < 0:
            demo[:, 3:7] *= -1.0
        demos.append(demo)
    return demos
