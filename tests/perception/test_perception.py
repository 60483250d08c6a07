"""Vive perception (Eqs. 6.1–6.9): hand-computed poses, the file format, every malformed case."""

import math

import numpy as np
import pytest

from torchcgmm.perception import (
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

IDENTITY = [1.0, 0.0, 0.0, 0.0]
X_90 = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]  # 90° about x: y → z, z → -y


def _recording(hand, elbow, trigger=None):
    hand, elbow = np.atleast_2d(hand).astype(float), np.atleast_2d(elbow).astype(float)
    if len(hand) == 1:
        hand, elbow = np.repeat(hand, 2, 0), np.repeat(elbow, 2, 0)
    trigger = np.ones(len(hand), dtype=bool) if trigger is None else np.asarray(trigger, dtype=bool)
    return Recording(np.arange(len(hand)) / 60.0, trigger, hand, elbow)


def test_identity_controllers_give_the_hand_computed_state():
    # Elbow controller at (0, 1, 0), identity: elbow (0, 1.05, 0), shoulder (0, 1.05, 0.32).
    recording = _recording([0.3, 1.0, -0.2] + IDENTITY, [0.0, 1.0, 0.0] + IDENTITY)
    states, shoulder = arm_states(recording)
    np.testing.assert_allclose(shoulder, [0.0, 1.05, 0.32])
    np.testing.assert_allclose(states[0, :3], [0.3, -0.05, -0.52])       # p_E = hand - shoulder (6.1, 6.8)
    np.testing.assert_allclose(states[0, 7:], [0.0, 0.0, -0.32])         # p_W = elbow - shoulder (6.3)
    np.testing.assert_allclose(quaternion_to_matrix(states[0, 3:7]), HAND_TO_END_EFFECTOR, atol=1e-12)  # (6.2)


def test_rotated_elbow_controller_moves_the_offset_and_the_shoulder():
    # Rotated 90° about x: the 50 mm offset along y goes to +z, the upper arm along z goes to -y.
    recording = _recording([0.0, 1.0, 0.0] + IDENTITY, [0.0, 1.0, 0.0] + X_90)
    states, shoulder = arm_states(recording)
    np.testing.assert_allclose(shoulder, [0.0, 1.0 - 0.32, 0.05], atol=1e-12)
    np.testing.assert_allclose(states[0, 7:], [0.0, 0.32, 0.0], atol=1e-12)


def test_scale_and_configurable_geometry():
    recording = _recording([0.3, 1.0, -0.2] + IDENTITY, [0.0, 1.0, 0.0] + IDENTITY)
    config = ViveConfig(elbow_offset=(0.0, 0.0, 0.0), upper_arm=0.3, scale=2.0)
    states, shoulder = arm_states(recording, config)
    np.testing.assert_allclose(shoulder, [0.0, 1.0, 0.3])
    np.testing.assert_allclose(states[0, 7:], [0.0, 0.0, -0.6])


def test_quaternion_conversions_and_sign_continuity():
    from scipy.spatial.transform import Rotation

    rotations = Rotation.random(200, random_state=0)
    xyzw = rotations.as_quat()
    q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    np.testing.assert_allclose(quaternion_to_matrix(q), rotations.as_matrix(), atol=1e-12)
    back = matrix_to_quaternion(rotations.as_matrix())
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)
    flipped = q.copy()
    flipped[1::2] *= -1
    smooth = continuous_quaternions(np.repeat(q[:1], 10, 0) * np.where(np.arange(10) % 2, -1, 1)[:, None])
    assert np.all(np.sum(smooth[1:] * smooth[:-1], axis=1) > 0)


def test_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    recording = Recording(np.arange(20) / 60.0, np.r_[np.zeros(3), np.ones(10), np.zeros(7)].astype(bool),
                          np.column_stack([rng.normal(size=(20, 3)), q]), np.column_stack([rng.normal(size=(20, 3)), q]))
    loaded = read_recording(write_recording(tmp_path / "session.csv", recording))
    for name in ("timestamps", "trigger"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(recording, name))
    for name in ("hand", "elbow"):  # positions exact; quaternions renormalised on reading (1 ulp)
        np.testing.assert_array_equal(getattr(loaded, name)[:, :3], getattr(recording, name)[:, :3])
        np.testing.assert_allclose(getattr(loaded, name)[:, 3:], getattr(recording, name)[:, 3:], rtol=0, atol=1e-15)
    assert segment(loaded) == [slice(3, 13)]
    # Blank lines (an editor's trailing newlines, a gap between blocks) hold no sample: they were
    # reported as truncated rows of 0 fields.
    path = tmp_path / "session.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:5] + ["", " , "] + lines[5:]) + "\n\n\n")
    np.testing.assert_array_equal(read_recording(path).timestamps, recording.timestamps)


@pytest.mark.parametrize("failure", ["failing_rename", "interrupted_csv"])
def test_a_failed_recording_write_leaves_the_previous_file_as_it_was(tmp_path, request, failure):
    recording = _recording(np.tile([0.3, 1.0, -0.2] + IDENTITY, (4, 1)), np.tile([0.0, 1.0, 0.0] + IDENTITY, (4, 1)))
    path = write_recording(tmp_path / "session.csv", recording)
    previous = path.read_bytes()
    longer = _recording(np.tile([0.3, 1.0, -0.2] + IDENTITY, (6, 1)), np.tile([0.0, 1.0, 0.0] + IDENTITY, (6, 1)))
    request.getfixturevalue(failure)
    with pytest.raises((OSError, KeyboardInterrupt)):
        write_recording(path, longer)
    assert path.read_bytes() == previous
    assert [p.name for p in tmp_path.iterdir()] == ["session.csv"]  # no temporary left


@pytest.mark.parametrize("change, message", [
    ({"upper_arm": 0.0}, r"ViveConfig.upper_arm must be a positive number; got 0.0"),
    ({"upper_arm": float("nan")}, r"ViveConfig.upper_arm must be a positive number; got nan"),
    ({"scale": -1.0}, r"ViveConfig.scale must be a positive number; got -1.0"),
    ({"elbow_offset": (0.0, 0.05)}, r"ViveConfig.elbow_offset must be 3 finite numbers \(metres\)"),
    ({"hand_to_end_effector": np.diag([1.0, 1.0, -1.0])}, r"hand_to_end_effector must be a proper 3×3 rotation"),
    ({"shoulder": "left"}, r"ViveConfig.shoulder must be 'mean' or 'first'; got 'left'"),
])
def test_a_bad_vive_geometry_is_refused_where_it_is_set(change, message):
    # Each was accepted before: the states came out mirrored, NaN or at the wrong shoulder.
    with pytest.raises(ValueError, match=message):
        ViveConfig(**change)


def test_rotation_helpers_name_bad_shapes_and_values():
    with pytest.raises(ValueError, match=r"q must hold quaternions \(w, x, y, z\), shape \(\.\.\., 4\); got shape \(3,\)"):
        quaternion_to_matrix(np.zeros(3))  # NumPy's reshape error before
    with pytest.raises(ValueError, match="q contains NaN or infinity"):
        quaternion_to_matrix(np.array([np.nan, 0.0, 0.0, 0.0]))  # scipy's "zero norm" message before
    with pytest.raises(ValueError, match="q contains NaN or infinity"):
        continuous_quaternions(np.array([IDENTITY, [np.nan, 0.0, 0.0, 0.0]]))  # passed the NaN through
    with pytest.raises(ValueError, match=r"q must be a sequence of quaternions, shape \(T, 4\)"):
        continuous_quaternions(np.zeros((2, 3, 4)))
    with pytest.raises(ValueError, match=r"R must hold rotation matrices, shape \(\.\.\., 3, 3\); got shape \(4, 4\)"):
        matrix_to_quaternion(np.eye(4))
    with pytest.raises(ValueError, match="R contains NaN or infinity"):
        matrix_to_quaternion(np.full((3, 3), np.inf))


def test_segmentation_by_trigger():
    trigger = np.array([0, 1, 1, 1, 0, 0, 1, 1, 0, 1], dtype=bool)
    recording = _recording(np.tile([0.3, 1.0, -0.2] + IDENTITY, (10, 1)), np.tile([0.0, 1.0, 0.0] + IDENTITY, (10, 1)), trigger)
    assert segment(recording) == [slice(1, 4), slice(6, 8)]  # the one-sample press at the end is dropped
    assert [len(d) for d in demonstrations(recording)] == [3, 2]


@pytest.fixture
def good_file(tmp_path):
    recording = _recording(np.tile([0.3, 1.0, -0.2] + IDENTITY, (4, 1)), np.tile([0.0, 1.0, 0.0] + IDENTITY, (4, 1)))
    return write_recording(tmp_path / "good.csv", recording)


def _corrupt(path, line, field, value):
    lines = path.read_text().splitlines()
    cells = lines[line - 1].split(",")
    cells[COLUMNS.index(field)] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda p: p.write_text("time,trigger\n"), "line 1 must be the header"),
        (lambda p: p.write_text(p.read_text()[:-40]), "line 5 has .* fields, expected 16 \\(a truncated"),
        (lambda p: _corrupt(p, 3, "hand_y", "abc"), "line 3, field hand_y: 'abc' is not a number"),
        (lambda p: _corrupt(p, 2, "elbow_x", "nan"), "line 2, field elbow_x: nan is not finite"),
        (lambda p: _corrupt(p, 4, "trigger", "2"), "line 4, field trigger: '2' must be 0 or 1"),
        (lambda p: _corrupt(p, 3, "hand_qw", "2.0"), "line 3, fields hand_qw..hand_qz: the quaternion has norm"),
        (lambda p: _corrupt(p, 4, "timestamp", "0.0"), "timestamps must increase strictly; line 4"),
        (lambda p: _corrupt(p, 2, "hand_x", "300.0"), "line 2, hand position beyond 10 m: positions must be in metres"),
    ],
)
def test_malformed_recordings_are_rejected_with_line_and_field(good_file, edit, message):
    edit(good_file)
    with pytest.raises(ValueError, match=message):
        read_recording(good_file)


def test_every_demo_starts_in_the_same_quaternion_hemisphere():
    from torchcgmm.datasets import skill_recording

    # Screwing turns the hand by ≈ π per demo, so the session's continuous sign alternates between demos.
    demos = demonstrations(skill_recording("SC", 4, random_state=0))
    assert all(demo[0, 3] >= 0 for demo in demos)
    for demo in demos:  # still continuous within each demo
        assert np.all(np.sum(demo[1:, 3:7] * demo[:-1, 3:7], axis=1) > 0)


def test_in_memory_recordings_with_nan_or_zero_quaternions_are_refused():
    good = _recording([0.1, 0.2, 0.3] + IDENTITY, [0.0, 0.0, 0.0] + IDENTITY)
    nan = Recording(good.timestamps, good.trigger, good.hand.copy(), good.elbow)
    nan.hand[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"recording: hand contains NaN or infinity \(sample 1\)"):
        demonstrations(nan)
    zero = Recording(good.timestamps, good.trigger, good.hand, good.elbow.copy())
    zero.elbow[0, 3:] = 0.0
    with pytest.raises(ValueError, match="recording: elbow sample 0 has a zero quaternion"):
        arm_states(zero)


def test_files_that_are_not_text_recordings(tmp_path):
    garbage = tmp_path / "garbage.csv"
    garbage.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ValueError, match=r"garbage.csv is not a text CSV recording \(byte \d+ is not UTF-8\)"):
        read_recording(garbage)
    huge = tmp_path / "huge.csv"
    huge.write_text("x" * 100_000 + "\n")
    with pytest.raises(ValueError, match=r"line 1 must be the header") as raised:
        read_recording(huge)
    assert len(str(raised.value)) < 600 and "(100000 characters)" in str(raised.value)


def test_a_byte_order_mark_is_not_part_of_the_header(tmp_path):
    rng = np.random.default_rng(1)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    recording = Recording(np.arange(5) / 60.0, np.ones(5, dtype=bool), np.column_stack([rng.normal(size=(5, 3)), q]),
                          np.column_stack([rng.normal(size=(5, 3)), q]))
    path = write_recording(tmp_path / "session.csv", recording)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())  # as some spreadsheet programs save CSV
    np.testing.assert_array_equal(read_recording(path).timestamps, recording.timestamps)
