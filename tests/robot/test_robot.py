"""Sawyer model, null-space IK, retargeting and trajectory export (thesis Alg. 6, Table 8.1)."""

from __future__ import annotations

import json
import math
import re
import warnings

import numpy as np
import pytest
import torch

pytest.importorskip("pytorch_kinematics")

from torchcgmm.robot import (  # noqa: E402
    DH_TABLE,
    JOINT_NAMES,
    ROBOT_LOWER,
    ROBOT_UPPER,
    URDF_PATH,
    JointTrajectory,
    NullSpaceIK,
    Retargeting,
    Sawyer,
    UnreachableTargetWarning,
    damped_pseudo_inverse,
    dh_to_robot,
    interpolate_configurations,
    null_space_projector,
    quaternion_to_rotation,
    robot_to_dh,
    rotation_error,
    rotation_to_quaternion,
    sawyer_urdf,
)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def dh_reference(q):
    """Independent forward kinematics: the DH product written out with numpy."""
    T = np.eye(4)
    frames = [T]
    for (a, alpha, d, offset), angle in zip(DH_TABLE, q):
        c, s = math.cos(angle + offset), math.sin(angle + offset)
        ca, sa = math.cos(alpha), math.sin(alpha)
        T = T @ np.array([[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d], [0, 0, 0, 1]])
        frames.append(T)
    return frames


@pytest.fixture(scope="module")
def robot():
    return Sawyer()


@pytest.fixture(scope="module")
def flange():
    """The model with the DH flange of Table 8.1 as its end-effector frame."""
    return Sawyer(tool_frame=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))


def random_configurations(robot, n, seed=0, spread=1.0):
    generator = torch.Generator().manual_seed(seed)
    q = robot.neutral + spread * (torch.rand(n, 7, generator=generator, dtype=robot.dtype) - 0.5) * 2
    return torch.minimum(torch.maximum(q, robot.lower + 0.05), robot.upper - 0.05)


def targets_of(robot, q):
    T, p_w = robot.fk(q)
    return T[..., :3, 3], rotation_to_quaternion(T[..., :3, :3]), p_w


# ---------------------------------------------------------------------------- model
def test_shipped_urdf_is_the_generated_one():
    assert URDF_PATH.read_text() == sawyer_urdf()
    robot = Sawyer(urdf=URDF_PATH)
    q = torch.tensor([0.1, -1.2, 0.3, 2.0, -0.4, 3.5, 0.7], dtype=torch.float64)
    assert torch.allclose(robot.fk(q)[0], Sawyer().fk(q)[0])


@pytest.mark.parametrize("q", [np.zeros(7), np.array([0.3, -1.0, 0.5, 2.2, -0.7, 3.0, 1.1]),
                               np.array([-2.0, -2.5, 1.5, 1.0, 2.0, 1.0, -3.0])])
def test_fk_matches_an_independent_dh_product(flange, q):
    T_ee, p_elbow = flange.fk(torch.as_tensor(q))
    frames = dh_reference(q)
    np.testing.assert_allclose(T_ee.numpy(), frames[7], atol=1e-7)  # pytorch-kinematics: ~5e-9
    np.testing.assert_allclose(p_elbow.numpy(), frames[3][:3, 3], atol=1e-7)


def test_known_configuration_by_hand(flange):
    # All DH angles zero: each Rx(-π/2) makes z_{i+1} = y_i and y_{i+1} = -z_i, so the z axes run
    # Z, Y, -Z, -Y, Z, Y, -Z and d_{i+1} is laid along z_i; a_1 = 0.081 lies along X.
    T_ee, p_elbow = flange.fk(torch.zeros(7, dtype=torch.float64))
    np.testing.assert_allclose(p_elbow.numpy(), [0.081, 0.1925, -0.4], atol=1e-7)
    np.testing.assert_allclose(T_ee[:3, 3].numpy(), [0.081, 0.1925 - 0.1685 + 0.1363, -0.4 + 0.4 - 0.13375],
                               atol=1e-7)
    np.testing.assert_allclose(T_ee[:3, 2].numpy(), [0.0, 0.0, -1.0], atol=1e-7)


def test_elbow_depends_on_the_first_three_joints_only(robot):
    q = random_configurations(robot, 5)
    moved = q.clone()
    moved[:, 3:] += 0.5
    assert torch.allclose(robot.fk(q)[1], robot.fk(moved)[1])


def test_jacobians_match_finite_differences(robot):
    q = random_configurations(robot, 3, seed=1)
    T, J_E, p_w, J_W = robot.jacobians(q)
    assert J_E.shape == (3, 6, 7) and J_W.shape == (3, 3, 7)
    assert torch.all(J_W[..., 3:] == 0)
    h = 1e-6
    for j in range(7):
        dq = torch.zeros(7, dtype=q.dtype)
        dq[j] = h
        T_plus, p_plus = robot.fk(q + dq)
        T_minus, p_minus = robot.fk(q - dq)
        torch.testing.assert_close((T_plus[:, :3, 3] - T_minus[:, :3, 3]) / (2 * h), J_E[:, :3, j], atol=1e-7, rtol=0)
        torch.testing.assert_close((p_plus - p_minus) / (2 * h), J_W[:, :, j], atol=1e-7, rtol=0)
        omega = rotation_error(T_plus[:, :3, :3], T_minus[:, :3, :3]) / (2 * h)
        torch.testing.assert_close(omega, J_E[:, 3:, j], atol=1e-6, rtol=0)


def test_batch_shapes(robot):
    q = random_configurations(robot, 6).reshape(2, 3, 7)
    T, p = robot.fk(q)
    assert T.shape == (2, 3, 4, 4) and p.shape == (2, 3, 3)
    assert robot.joint_positions(q).shape == (2, 3, 9, 3)
    np.testing.assert_allclose(robot.joint_positions(q)[..., -1, :].numpy(), T[..., :3, 3].numpy(), atol=1e-12)


def test_joint_convention_round_trip_and_limits():
    q = np.random.default_rng(0).uniform(-2, 2, (10, 7))
    np.testing.assert_allclose(dh_to_robot(robot_to_dh(q)), q, atol=1e-12)
    assert torch.allclose(dh_to_robot(robot_to_dh(torch.as_tensor(q))), torch.as_tensor(q))
    robot = Sawyer()
    # The mapped limits are the robot's own, e.g. DH joint 4 (robot right_j3) is π − q3.
    assert robot.lower[3].item() == pytest.approx(math.pi - ROBOT_UPPER[3])
    assert robot.upper[1].item() == pytest.approx(ROBOT_UPPER[1] - math.pi / 2)
    assert bool(robot.within_limits(robot.neutral))
    assert not bool(robot.within_limits(torch.zeros(7, dtype=torch.float64)))  # the thesis's φ = 0


@pytest.mark.parametrize("convert, name", [(dh_to_robot, "q_dh"), (robot_to_dh, "q_robot")])
@pytest.mark.parametrize("shape", [(50, 6), (5, 1), ()])
def test_joint_conventions_refuse_anything_but_seven_joints(convert, name, shape):
    # (5, 1) broadcast to (5, 7) before: one angle copied to all seven joints.
    with pytest.raises(ValueError, match=rf"{name} must hold the 7 joint angles .* got shape \{re.escape(str(shape))[1:]}"):
        convert(np.zeros(shape))
    with pytest.raises(ValueError, match=f"{name} must hold the 7 joint angles"):
        convert(torch.zeros(shape, dtype=torch.float64))


def test_bad_inputs(robot):
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 7\)"):
        robot.fk(torch.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        robot.fk(torch.full((7,), float("nan")))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Sawyer(urdf="missing.urdf")
    with pytest.raises(ValueError, match="dh_base"):
        Sawyer(urdf='<robot name="x"><link name="a"/></robot>')
    with pytest.raises(ValueError, match="zero θ offsets"):
        sawyer_urdf([(0, 0, 0, 0.1)] * 7)


@pytest.mark.parametrize("device", DEVICES)
def test_dtype_and_device_parity(device):
    q = random_configurations(Sawyer(), 4, seed=3)
    T64, p64 = Sawyer(dtype=torch.float64, device=device).fk(q)
    T32, p32 = Sawyer(dtype=torch.float32, device=device).fk(q)
    assert T32.dtype == torch.float32 and T32.device.type == device
    torch.testing.assert_close(T32.double().cpu(), T64.cpu(), atol=1e-5, rtol=0)
    torch.testing.assert_close(p32.double().cpu(), p64.cpu(), atol=1e-5, rtol=0)


# ---------------------------------------------------------------------------- kernels
def test_quaternion_round_trip_including_half_turns():
    generator = torch.Generator().manual_seed(0)
    q = torch.randn(500, 4, generator=generator, dtype=torch.float64)
    q = torch.cat([q, torch.tensor([[0.0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]], dtype=torch.float64)])
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[:, :1] < 0, -q, q)
    back = rotation_to_quaternion(quaternion_to_rotation(q))
    assert torch.allclose(torch.minimum((back - q).abs().amax(-1), (back + q).abs().amax(-1)),
                          torch.zeros(len(q), dtype=torch.float64), atol=1e-12)


def test_rotation_error_is_the_axis_angle():
    axis = torch.tensor([0.0, 0.6, 0.8], dtype=torch.float64)
    for angle in (1e-9, 0.3, 3.0):
        half = torch.tensor(angle / 2, dtype=torch.float64)
        quat = torch.cat([half.cos()[None], half.sin() * axis])
        error = rotation_error(quaternion_to_rotation(quat), torch.eye(3, dtype=torch.float64))
        torch.testing.assert_close(error, angle * axis, atol=1e-12, rtol=0)


def test_null_space_projector_is_exact_and_matches_svd():
    generator = torch.Generator().manual_seed(0)
    J = torch.randn(20, 6, 7, generator=generator, dtype=torch.float64)
    P = null_space_projector(J)
    assert torch.allclose(J @ P, torch.zeros_like(J @ P), atol=1e-12)
    assert torch.allclose(P @ P, P, atol=1e-12)
    pinv = torch.linalg.pinv(J)
    assert torch.allclose(P, torch.eye(7, dtype=torch.float64) - pinv @ J, atol=1e-10)
    # The SVD branch (two redundant directions) agrees with the pseudo-inverse too.
    J5 = J[:, :5]
    assert torch.allclose(null_space_projector(J5), torch.eye(7, dtype=torch.float64) - torch.linalg.pinv(J5) @ J5,
                          atol=1e-10)
    # A rank-deficient J has no defined redundant direction: projector 0, never NaN.
    singular = J.clone()
    singular[:, 5] = singular[:, 4]
    assert torch.all(null_space_projector(singular).abs() < 1e-6)


def test_damped_pseudo_inverse():
    generator = torch.Generator().manual_seed(1)
    J = torch.randn(8, 3, 7, generator=generator, dtype=torch.float64)
    assert torch.allclose(damped_pseudo_inverse(J, 0.0), torch.linalg.pinv(J), atol=1e-9)
    rank_one = J[:, :1].expand(8, 3, 7)
    assert torch.isfinite(damped_pseudo_inverse(rank_one, 0.0)).all()


def test_interpolation_hits_the_known_steps():
    known = torch.arange(3 * 7, dtype=torch.float64).reshape(1, 3, 7)
    index = torch.tensor([0, 4, 6])
    full = interpolate_configurations(known, index, 7)
    torch.testing.assert_close(full[:, index], known)
    torch.testing.assert_close(full[0, 2], 0.5 * (known[0, 0] + known[0, 1]))
    # An unsorted index interpolated silently between the wrong steps.
    with pytest.raises(ValueError, match=r"known_index must hold at least 2 strictly increasing time steps; got \[4, 0, 6\]"):
        interpolate_configurations(known, torch.tensor([4, 0, 6]), 7)


def test_bad_step_bounds_and_paths_are_named():
    from torchcgmm.robot import clip_step, retime_path

    with pytest.raises(ValueError, match=r"max_norm must be positive \(radians\); got -1.0"):
        clip_step(torch.ones(7), -1.0)  # every step came out reversed
    with pytest.raises(ValueError, match="positions and times must be finite; the joint path holds NaN"):
        retime_path(np.full((5, 7), np.nan), np.arange(5.0))  # scipy's "`y` must contain only finite values"


# ---------------------------------------------------------------------------- IK
def test_ik_reaches_fk_targets_from_the_neutral_pose(robot):
    q_true = random_configurations(robot, 60, seed=4, spread=0.8)
    position, quaternion, elbow = targets_of(robot, q_true)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnreachableTargetWarning)
        result = NullSpaceIK(robot).solve(position[:, None], quaternion[:, None], elbow[:, None])
    assert result.position_error.max() <= 1e-4
    assert result.orientation_error.norm(dim=-1).max() <= 1e-3
    assert bool(result.converged.all())
    # The elbow distance has local minima along the self-motion; from far away most reach 0.
    assert (result.elbow_error <= 1e-3).float().mean() >= 0.8


def test_ik_recovers_fk_targets_from_a_warm_start(robot):
    q_true = random_configurations(robot, 60, seed=4, spread=0.8)
    position, quaternion, elbow = targets_of(robot, q_true)
    generator = torch.Generator().manual_seed(9)
    start = q_true + 0.2 * (torch.rand(q_true.shape, generator=generator, dtype=q_true.dtype) - 0.5)
    start = torch.minimum(torch.maximum(start, robot.lower), robot.upper)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnreachableTargetWarning)
        result = NullSpaceIK(robot).solve(position[:, None], quaternion[:, None], elbow[:, None], q0=start)
    assert result.q.shape == (60, 1, 7) and result.orientation_error.shape == (60, 1, 3)
    assert result.position_error.max() <= 1e-4
    assert result.orientation_error.norm(dim=-1).max() <= 1e-3
    assert result.elbow_error.max() <= 1e-3
    assert bool(result.converged.all())


def smooth_trajectories(robot, B=3, T=41, seed=0):
    generator = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, T, dtype=robot.dtype)
    amplitude = 0.4 * torch.rand(B, 1, 7, generator=generator, dtype=robot.dtype)
    phase = 6.28 * torch.rand(B, 1, 7, generator=generator, dtype=robot.dtype)
    q = robot.neutral + amplitude * torch.sin(2 * math.pi * t[None, :, None] + phase)
    return torch.minimum(torch.maximum(q, robot.lower), robot.upper)


def test_parallel_time_steps_equal_the_sequential_algorithm(robot):
    q_true = smooth_trajectories(robot)
    targets = targets_of(robot, q_true)
    parallel = NullSpaceIK(robot, coarse_stride=8).solve(*targets, q0=q_true[:, 0])
    sequential = NullSpaceIK(robot, coarse_stride=1).solve(*targets, q0=q_true[:, 0])
    assert torch.allclose(parallel.q, sequential.q, atol=1e-5)
    assert torch.allclose(parallel.q, q_true, atol=1e-4)
    true_step = (q_true[:, 1:] - q_true[:, :-1]).abs().amax(dim=(1, 2))
    assert torch.all(parallel.max_joint_step <= true_step + 1e-4)  # a continuous joint path


def test_null_space_term_lowers_the_elbow_error(robot):
    q_true = random_configurations(robot, 40, seed=5, spread=0.8)
    position, quaternion, elbow = targets_of(robot, q_true)
    args = (position[:, None], quaternion[:, None], elbow[:, None])
    plain = NullSpaceIK(robot, null_space=False).solve(*args)
    human = NullSpaceIK(robot).solve(*args)
    assert human.elbow_error.mean() < 0.1 * plain.elbow_error.mean()
    assert human.position_error.max() <= 1e-4 and plain.position_error.max() <= 1e-4


def test_joint_limits_are_respected(robot):
    # Targets made with joint 2 beyond its limit: the solver must stay inside.
    q = robot.neutral.clone().expand(8, 7).clone()
    q[:, 1] = robot.upper[1] + torch.linspace(0.1, 0.8, 8, dtype=q.dtype)
    position, quaternion, elbow = targets_of(robot, q)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableTargetWarning)
        result = NullSpaceIK(robot).solve(position[:, None], quaternion[:, None], elbow[:, None])
        unlimited = NullSpaceIK(robot, joint_limits=False).solve(position[:, None], quaternion[:, None],
                                                                 elbow[:, None])
    assert bool(robot.within_limits(result.q).all())
    assert not bool(robot.within_limits(unlimited.q).all())


def test_unreachable_target_warns_and_stays_finite(robot):
    position = torch.tensor([[[3.0, 0.0, 0.0], [0.5, 0.2, 0.0]]], dtype=torch.float64)
    quaternion = torch.tensor([[[1.0, 0, 0, 0], [1.0, 0, 0, 0]]], dtype=torch.float64)
    elbow = torch.zeros(1, 2, 3, dtype=torch.float64)
    with pytest.warns(UnreachableTargetWarning, match="not reached"):
        result = NullSpaceIK(robot, max_iter=30).solve(position, quaternion, elbow)
    for tensor in (result.q, result.position_error, result.orientation_error, result.elbow_error):
        assert torch.isfinite(tensor).all()
    assert not bool(result.converged[0, 0])
    assert bool(robot.within_limits(result.q).all())


def test_float32_float64_parity():
    robot64, robot32 = Sawyer(dtype=torch.float64), Sawyer(dtype=torch.float32)
    q_true = smooth_trajectories(robot64, B=2, T=11)
    targets = targets_of(robot64, q_true)
    result64 = NullSpaceIK(robot64).solve(*targets, q0=q_true[:, 0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableTargetWarning)
        result32 = NullSpaceIK(robot32, tol=1e-5, position_tolerance=1e-3, orientation_tolerance=1e-2).solve(
            *targets, q0=q_true[:, 0])
    assert result32.q.dtype == torch.float32
    # float32 stops earlier along the self-motion; the poses reached agree.
    T32, p32 = robot64.fk(result32.q.double())
    T64, p64 = robot64.fk(result64.q)
    assert (T32[..., :3, 3] - T64[..., :3, 3]).norm(dim=-1).max() < 1e-4
    assert (p32 - p64).norm(dim=-1).max() < 5e-3
    assert torch.isfinite(result32.q).all()


def test_trace_converges_like_fig_8_12(robot):
    q_true = random_configurations(robot, 3, seed=6, spread=0.5)
    trace = NullSpaceIK(robot, step_size=0.2).trace(*targets_of(robot, q_true), n_iter=120)
    assert trace["position_error"].shape == (121, 3) and trace["orientation_error"].shape == (121, 3, 3)
    assert torch.all(trace["position_error"][-1] < 1e-4)
    assert torch.all(trace["position_error"][-1] < trace["position_error"][0])


def test_ik_bad_inputs(robot):
    ik = NullSpaceIK(robot)
    good = (torch.zeros(1, 2, 3), torch.tensor([[[1.0, 0, 0, 0]] * 2]), torch.zeros(1, 2, 3))
    with pytest.raises(ValueError, match=r"ee_pos must have shape \(B, T, 3\)"):
        ik.solve(torch.zeros(2, 3), *good[1:])
    with pytest.raises(ValueError, match="share"):
        ik.solve(good[0], good[1], torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="NaN"):
        ik.solve(torch.full((1, 2, 3), float("nan")), *good[1:])
    with pytest.raises(ValueError, match="zero quaternion"):
        ik.solve(good[0], torch.zeros(1, 2, 4), good[2])
    with pytest.raises(ValueError, match="outside the joint limits"):
        ik.solve(*good, q0=torch.zeros(7))
    with pytest.raises(ValueError, match=r"q0 must have shape"):
        ik.solve(*good, q0=torch.zeros(3))
    with pytest.raises(ValueError, match="q0 contains NaN"):
        ik.solve(*good, q0=torch.full((7,), float("nan")))
    with pytest.raises(ValueError, match="no time steps"):
        ik.solve(torch.zeros(1, 0, 3), torch.zeros(1, 0, 4), torch.zeros(1, 0, 3))
    with pytest.raises(ValueError, match=r"There are no trajectories to solve \(B = 0\)"):
        ik.solve(torch.zeros(0, 5, 3), torch.zeros(0, 5, 4), torch.zeros(0, 5, 3))
    with pytest.raises(ValueError, match="The 'null_damping' parameter of NullSpaceIK must be a float in the range"):
        NullSpaceIK(robot, null_damping=0.0).solve(*good)
    with pytest.raises(ValueError, match="The 'robot' parameter of NullSpaceIK must be None or an instance of"):
        NullSpaceIK("sawyer").solve(*good)
    with pytest.raises(ValueError, match=r"The 'limit_margin' parameter of NullSpaceIK must be a float in the range \[0(\.0)?, 0\.5\]"):
        NullSpaceIK(robot, limit_margin=-0.1).solve(*good)
    with pytest.raises(ValueError, match="The 'jump_threshold' parameter of NullSpaceIK must be a float in the range"):
        NullSpaceIK(robot, jump_threshold=0.0).solve(*good)


# ---------------------------------------------------------------------------- retargeting and export
def test_retargeting_maps_openvr_axes_and_scale():
    states = np.zeros((1, 2, 10))
    states[..., 0:3] = [0.0, 0.1, -0.5]  # 0.5 m forward, 0.1 m up (OpenVR)
    states[..., 3] = 1.0
    states[..., 7:10] = [0.2, 0.0, 0.0]  # 0.2 m right
    ee_pos, ee_quat, elbow = Retargeting(scale=2.0, offset=(0.0, 0.0, 0.1))(states)
    np.testing.assert_allclose(ee_pos[0, 0].numpy(), [1.0, 0.0, 0.3])
    np.testing.assert_allclose(elbow[0, 0].numpy(), [0.0, -0.4, 0.1])
    np.testing.assert_allclose(quaternion_to_rotation(ee_quat[0, 0]).numpy(), np.array(Retargeting().rotation),
                               atol=1e-12)
    back = Retargeting(scale=2.0, offset=(0.0, 0.0, 0.1)).inverse_positions(ee_pos)
    np.testing.assert_allclose(back.numpy(), states[..., :3], atol=1e-12)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., T, 10\)"):
        Retargeting()(np.zeros((3, 9)))
    with pytest.raises(ValueError, match="rotation matrix"):
        Retargeting(rotation=np.eye(3) * 2)
    with pytest.raises(ValueError, match="scale must be a positive float"):
        Retargeting(scale=0.0)
    with pytest.raises(ValueError, match=r"offset must be 3 finite numbers \(metres\); got \(0.0, 0.0\)"):
        Retargeting(offset=(0.0, 0.0))
    with pytest.raises(ValueError, match="offset must be 3 finite numbers"):  # every target went NaN before
        Retargeting(offset=(np.nan, 0.0, 0.0))
    with pytest.raises(ValueError, match="NaN or infinity"):
        Retargeting()(np.full((2, 10), np.nan))
    states = np.zeros((3, 10))
    states[:, 3] = 1.0
    states[1, 3] = 0.0
    with pytest.raises(ValueError, match=r"states\[1, 3:7\] is a zero quaternion"):
        Retargeting()(states)


@pytest.mark.parametrize("suffix", [".csv", ".json"])
def test_joint_trajectory_round_trip(tmp_path, suffix, robot):
    q_dh = smooth_trajectories(robot, B=1, T=20)[0]
    trajectory = JointTrajectory.from_dh(q_dh, np.arange(20) / 60)
    assert trajectory.joint_names == JOINT_NAMES
    assert np.all(trajectory.positions >= np.array(ROBOT_LOWER)) and np.all(trajectory.positions <= np.array(ROBOT_UPPER))
    path = trajectory.save(tmp_path / f"trajectory{suffix}")
    # Timed as demonstrated (60 Hz), the path is faster than the real robot: it loads, with a warning.
    with pytest.warns(UserWarning, match=r"outside the real robot's limits .* right_j\d speed \(finite difference\)"):
        loaded = JointTrajectory.load(path)
    np.testing.assert_array_equal(loaded.positions, trajectory.positions)
    # time_from_start is a ROS Duration in the .json: nanosecond resolution.
    np.testing.assert_allclose(loaded.times, trajectory.times, rtol=0, atol=1e-9 if suffix == ".json" else 0)
    np.testing.assert_allclose(loaded.to_dh(), q_dh.numpy(), atol=1e-12)


def test_joint_trajectory_bad_files(tmp_path, robot):
    with pytest.raises(ValueError, match="strictly increasing"):
        JointTrajectory.from_dh(robot.neutral.expand(3, 7), [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=r"Point 0 \(t = 0.000 s\): right_j0 = 5.0000 rad is outside the limits"):
        JointTrajectory(np.arange(2.0), np.full((2, 7), 5.0)).validate()
    with pytest.raises(ValueError, match=r"positions must have shape \(T, 7\)"):
        JointTrajectory(np.arange(2.0), np.zeros((2, 6))).validate()
    with pytest.raises(ValueError, match=r"times must have shape \(2,\)"):
        JointTrajectory(np.arange(3.0), np.zeros((2, 7))).validate()
    with pytest.raises(ValueError, match="NaN or infinity"):
        JointTrajectory(np.array([0.0, np.nan]), np.zeros((2, 7))).validate()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        JointTrajectory.load(tmp_path / "missing.json")
    (tmp_path / "empty.csv").write_text("time," + ",".join(JOINT_NAMES) + "\n")
    with pytest.raises(ValueError, match="empty.csv': The trajectory has no points"):
        JointTrajectory.load(tmp_path / "empty.csv")
    (tmp_path / "bad.csv").write_text("time,right_j0\n0.0,abc\n")
    with pytest.raises(ValueError, match="not a joint trajectory"):
        JointTrajectory.load(tmp_path / "bad.csv")
    (tmp_path / "no_points.json").write_text(json.dumps({"joint_names": list(JOINT_NAMES), "points": []}))
    with pytest.raises(ValueError, match="no_points.json' is not a joint trajectory written by torchcgmm: its 'points' list is empty"):
        JointTrajectory.load(tmp_path / "no_points.json")
    with pytest.raises(ValueError, match=r"q_dh must hold the 7 joint angles .* got shape \(3, 6\)"):
        JointTrajectory.from_dh(np.zeros((3, 6)), [0.0, 1.0, 2.0])
    (tmp_path / "names.json").write_text('{"joint_names": ["a"], "points": [{"positions": [0.0], "time_from_start": 0}]}')
    with pytest.raises(ValueError, match="joint_names must be"):
        JointTrajectory.load(tmp_path / "names.json")
    with pytest.raises(ValueError, match="unknown trajectory format|Unknown trajectory format"):
        JointTrajectory.from_dh(robot.neutral.expand(2, 7), [0.0, 1.0]).save(tmp_path / "t.txt")


def test_restarts_reach_targets_the_warm_start_misses(robot):
    q_true = random_configurations(robot, 200, seed=1, spread=1.0)
    position, quaternion, elbow = targets_of(robot, q_true)
    args = (position[:, None], quaternion[:, None], elbow[:, None])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableTargetWarning)
        single = NullSpaceIK(robot, restarts=0).solve(*args)
    assert not bool(single.converged.all())  # some targets are missed from the neutral pose alone
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnreachableTargetWarning)
        restarted = NullSpaceIK(robot).solve(*args)
    assert restarted.position_error.max() <= 1e-4 and restarted.orientation_error.norm(dim=-1).max() <= 1e-3
    # One target is reached but its elbow keeps creeping against a joint limit (no settled step).
    assert restarted.converged.float().mean() >= 0.99
    # Targets reached without a restart keep their solution.
    kept = single.converged[:, 0]
    assert torch.equal(restarted.q[kept], single.q[kept])


# ---------------------------------------------------------------------------- the real robot
#: The kinematic joints of Rethink Robotics' sawyer_description/urdf/sawyer_base.urdf.xacro (origin
#: xyz, rpy of right_j0 … right_j6 and of the fixed right_hand joint): test data for the tool frame.
RETHINK_JOINTS = (
    ((0, 0, 0.08), (0, 0, 0)),
    ((0.081, 0.05, 0.237), (-1.57079632679, 1.57079632679, 0)),
    ((0, -0.14, 0.1425), (1.57079632679, 0, 0)),
    ((0, -0.042, 0.26), (-1.57079632679, 0, 0)),
    ((0, -0.125, -0.1265), (1.57079632679, 0, 0)),
    ((0, 0.031, 0.275), (-1.57079632679, 0, 0)),
    ((0, -0.11, 0.1053), (-1.57079632679, -0.17453, 3.1416)),
)
RETHINK_HAND = ((0, 0, 0.0245), (0, 0, 1.570796))


def rethink_right_hand(q_robot):
    """The real robot's right_hand pose (base frame) by an independent product of URDF transforms."""
    from scipy.spatial.transform import Rotation

    def transform(xyz, rpy, angle=0.0):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix() @ Rotation.from_euler("z", angle).as_matrix()
        T[:3, 3] = xyz
        return T

    T = np.eye(4)
    for (xyz, rpy), angle in zip(RETHINK_JOINTS, q_robot):
        T = T @ transform(xyz, rpy, angle)
    return T @ transform(*RETHINK_HAND)


def test_default_tool_frame_is_the_real_right_hand(robot):
    from torchcgmm.robot import RIGHT_HAND

    rng = np.random.default_rng(0)
    q_robot = rng.uniform(ROBOT_LOWER, ROBOT_UPPER, size=(50, 7))
    T_model = robot.fk(torch.as_tensor(robot_to_dh(q_robot)))[0].numpy()
    for q, T in zip(q_robot, T_model):
        real = rethink_right_hand(q)
        real[2, 3] -= 0.317  # the DH base sits at joint 2's height (0.08 + 0.237 m)
        np.testing.assert_allclose(T[:3, 3], real[:3, 3], atol=1e-5)  # metres
        np.testing.assert_allclose(T[:3, :3], real[:3, :3], atol=1e-4)
    # The DH flange alone is 80° off about its axis.
    flange = Sawyer(tool_frame=((0, 0, 0), (0, 0, 0))).fk(torch.as_tensor(robot_to_dh(q_robot[:1])))[0][0].numpy()
    angle = math.degrees(math.acos(np.clip((np.trace(flange[:3, :3].T @ T_model[0, :3, :3]) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(80.0, abs=0.01) and RIGHT_HAND[1][2] == pytest.approx(math.radians(80.0), abs=1e-5)


def test_generated_urdf_carries_the_real_limits():
    import xml.etree.ElementTree as ElementTree

    from torchcgmm.robot import EFFORT_LIMITS, VELOCITY_LIMITS

    root = ElementTree.fromstring(URDF_PATH.read_text())
    limits = [joint.find("limit") for joint in root.iter("joint") if joint.get("type") == "revolute"]
    assert [float(limit.get("velocity")) for limit in limits] == list(VELOCITY_LIMITS)
    assert [float(limit.get("effort")) for limit in limits] == list(EFFORT_LIMITS)
    assert root.find("link[@name='right_hand']") is not None


def test_bad_tool_frame_is_refused():
    with pytest.raises(ValueError, match=r"tool_frame must be \(xyz, rpy\)"):
        Sawyer(tool_frame=(0.0, 0.0, 0.1))
    with pytest.raises(ValueError, match="3 finite numbers"):
        Sawyer(tool_frame=((0.0, 0.0, float("nan")), (0.0, 0.0, 0.0)))


# ---------------------------------------------------------------------------- continuity
def test_continuous_path_stays_on_one_branch_and_avoids_misses():
    from torchcgmm.robot import continuous_path

    T = 10
    smooth = torch.linspace(0, 0.5, T, dtype=torch.float64)[:, None].expand(T, 7)
    jumping = smooth.clone()
    jumping[5:] += 1.0  # one jump of 1 rad
    candidates = torch.stack([jumping, smooth + 0.3], dim=1)[None]  # (1, T, 2, 7)
    cost = torch.zeros(1, T, 2, dtype=torch.float64)
    start = torch.zeros(1, 7, dtype=torch.float64)
    # The jumping track starts closer, but the jump costs more than the longer approach.
    assert continuous_path(cost, candidates, start, 0.2).tolist() == [[1] * T]
    # A miss on the smooth track at one step is worth a switch there and back only if it costs more.
    cost[0, 2, 1] = 1e3
    assert continuous_path(cost, candidates, start, 0.2)[0, 2] == 1
    cost[0, 2, 1] = 0.0
    cost[0, :, 1] = 1e6  # the smooth track misses everywhere
    assert continuous_path(cost, candidates, start, 0.2).tolist() == [[0] * T]


def test_a_jump_that_remains_is_reported(robot):
    from torchcgmm.robot import DiscontinuousMotionWarning

    q = robot.neutral.expand(4, 7).clone()
    q[1::2, 0] += 1.5  # targets alternate between two poses 1.5 rad apart on joint 1
    targets = targets_of(robot, q[None])
    with pytest.warns(DiscontinuousMotionWarning, match=r"The joint path jumps: 3 steps change a joint by more than "
                                                         r"0.2 rad \(largest 1.5"):
        result = NullSpaceIK(robot, restarts=2).solve(*targets)
    assert float(result.max_joint_step[0]) == pytest.approx(1.5, abs=0.05)  # joint 1, the others follow the elbow


def test_solutions_keep_the_limit_margin(robot):
    # Targets of configurations pressed against joint limits: the solutions stay `limit_margin` inside.
    q = robot.neutral.expand(5, 7).clone()
    q[:, 2] = robot.lower[2] + torch.linspace(0.0, 0.02, 5, dtype=robot.dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableTargetWarning)
        result = NullSpaceIK(robot, limit_margin=0.05, restarts=0).solve(*targets_of(robot, q[None]))
    margin = torch.minimum(result.q - robot.lower, robot.upper - result.q)
    assert float(margin.min()) >= 0.05 - 1e-12


def test_refine_adds_points_where_the_spline_leaves_the_targets(robot):
    times = np.linspace(0.0, 1.0, 6)
    dense = np.linspace(0.0, 1.0, 201)
    q_dense = smooth_trajectories(robot, B=1, T=201)[0]

    def targets_at(at):
        index = torch.as_tensor(np.rint(np.asarray(at) * 200).astype(int))
        return tuple(t[index] for t in targets_of(robot, q_dense))

    ik = NullSpaceIK(robot)
    coarse = q_dense[::40]
    refined_q, refined_times = ik.refine(coarse, times, targets_at, tolerance=1e-4, max_rounds=6)
    assert len(refined_times) > len(times) and np.all(np.diff(refined_times) > 0)
    from scipy.interpolate import CubicSpline

    spline = torch.as_tensor(CubicSpline(refined_times, refined_q.numpy())(dense[::5]))
    hand = robot.fk(spline)[0][:, :3, 3]
    assert float((hand - targets_of(robot, q_dense[::5])[0]).norm(dim=-1).max()) < 2e-4


# ---------------------------------------------------------------------------- retiming and export
def test_retimed_path_keeps_the_limits_the_path_and_the_pace(robot):
    from scipy.interpolate import CubicSpline

    from torchcgmm.robot import JointLimits, finite_difference_accelerations, retime_path

    q = dh_to_robot(smooth_trajectories(robot, B=1, T=61)[0].numpy())
    times = np.linspace(0.0, 0.5, 61)  # a fast demonstration: 0.4 rad amplitude in half a second
    limits = JointLimits()
    segment = retime_path(q, times, limits, sample_rate=100.0)
    assert np.all(np.abs(segment.velocities) <= np.asarray(limits.velocity) * 1.006)
    assert np.all(np.abs(finite_difference_accelerations(segment.times, segment.positions)) <= 2.0 * 1.006)
    np.testing.assert_allclose(segment.velocities[[0, -1]], 0.0, atol=1e-9)  # from rest to rest
    # On the geometric path: the spline through the points at the demonstration time of each sample.
    np.testing.assert_allclose(segment.positions, CubicSpline(times, q)(segment.path_times), atol=1e-6)
    assert segment.times[-1] > times[-1]  # slowed down by the limits
    # A slow demonstration keeps its pace (never faster than demonstrated) apart from the rests.
    slow = retime_path(q, times * 40.0, limits)
    assert slow.times[-1] >= 20.0 - 1e-9 and slow.times[-1] < 20.0 * 1.1
    assert np.all(np.diff(slow.path_times) <= np.diff(slow.times) * (1 + 1e-6))


def test_timed_trajectory_is_executable_and_round_trips(tmp_path, robot):
    from torchcgmm.robot import JointLimits

    q_dh = smooth_trajectories(robot, B=1, T=61)[0]
    trajectory = JointTrajectory.timed(q_dh, np.linspace(0.0, 1.0, 61), JointLimits(acceleration=1.5))
    trajectory.validate(JointLimits(acceleration=1.5))
    assert trajectory.approach_duration > 0 and trajectory.slowdown > 1.0
    for suffix in (".json", ".csv"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            loaded = JointTrajectory.load(trajectory.save(tmp_path / f"timed{suffix}"))
        np.testing.assert_allclose(loaded.velocities, trajectory.velocities)
        np.testing.assert_allclose(loaded.accelerations, trajectory.accelerations)
    np.testing.assert_array_equal(loaded.positions, trajectory.positions)
    content = json.loads((tmp_path / "timed.json").read_text())
    point = content["points"][1]
    assert set(point) == {"positions", "velocities", "accelerations", "time_from_start"}
    assert point["time_from_start"] == {"sec": 0, "nanosec": 10_000_000}
    assert JointTrajectory.load(tmp_path / "timed.json").demonstration_times[-1] == pytest.approx(1.0)


def test_retiming_configures_no_logging_and_keeps_toppra_retries_quiet(robot, caplog):
    # This path makes TOPP-RA retry its forward pass (a WARNING it recovers from). The retiming
    # used to call toppra.setup_logging on every call: one more console handler each time, so
    # that each retry printed once per earlier retiming.
    import logging

    pytest.importorskip("toppra")  # (importing it adds its NullHandler)
    neutral = np.array([0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161])
    q_dh = robot_to_dh(neutral + np.linspace(0.0, 0.3, 50)[:, None])
    toppra_logger = logging.getLogger("toppra")
    handlers, level = list(toppra_logger.handlers), toppra_logger.level
    with caplog.at_level(logging.DEBUG):
        for _ in range(2):
            JointTrajectory.timed(q_dh, np.linspace(0.0, 2.0, 50))
    assert toppra_logger.handlers == handlers and toppra_logger.level == level
    # Nor its INFO line per TOPP-RA instance (which solver it picked), which a job whose logging is
    # at INFO (Hydra's) printed dozens of times.
    assert not [record for record in caplog.records
                if record.name.startswith("toppra") and record.levelno >= logging.INFO]


@pytest.mark.parametrize("suffix, failure", [(".json", "failing_rename"), (".csv", "failing_rename"),
                                             (".csv", "interrupted_csv")])
def test_a_failed_trajectory_save_leaves_the_previous_file_as_it_was(tmp_path, robot, request, suffix, failure):
    path = JointTrajectory.from_dh(robot.neutral.expand(2, 7), [0.0, 1.0]).save(tmp_path / f"trajectory{suffix}")
    previous = path.read_bytes()
    request.getfixturevalue(failure)
    with pytest.raises((OSError, KeyboardInterrupt)):
        JointTrajectory.from_dh(robot.neutral.expand(4, 7), [0.0, 1.0, 2.0, 3.0]).save(path)
    assert path.read_bytes() == previous
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left


def test_trajectory_files_of_earlier_versions_still_load(tmp_path):
    # Positions only, time_from_start in seconds (as written before the retiming).
    points = [{"positions": [0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161], "time_from_start": t} for t in (0.0, 1.0)]
    (tmp_path / "old.json").write_text(json.dumps({"joint_names": list(JOINT_NAMES), "points": points}))
    loaded = JointTrajectory.load(tmp_path / "old.json")
    assert loaded.velocities is None and loaded.times.tolist() == [0.0, 1.0]


@pytest.mark.parametrize("change, message", [
    (lambda t: t.positions.__setitem__((5, 3), t.positions[4, 3] + 0.3),
     r"Point 5 \(t = 0.050 s\): right_j3 step 0.3\d* rad exceeds its limit 0.2 rad"),
    (lambda t: t.velocities.__setitem__((7, 1), 2.0),
     r"Point 7 \(t = 0.070 s\): right_j1 speed 2 rad/s exceeds its limit 1.328 rad/s"),
    (lambda t: t.accelerations.__setitem__((9, 6), -3.0),
     r"Point 9 \(t = 0.090 s\): right_j6 acceleration 3 rad/s² exceeds its limit 2 rad/s²"),
])
def test_validate_names_the_point_the_joint_and_the_limit(change, message):
    times = np.arange(20) * 0.01
    positions = np.tile(np.array([0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161]), (20, 1))
    trajectory = JointTrajectory(times, positions, JOINT_NAMES, np.zeros((20, 7)), np.zeros((20, 7)))
    trajectory.validate()
    change(trajectory)
    with pytest.raises(ValueError, match=message):
        trajectory.validate()
    trajectory.validate(limits=None)  # the layout and the position limits still hold


def test_bad_joint_limits_are_refused():
    from torchcgmm.robot import JointLimits

    with pytest.raises(ValueError, match="JointLimits.velocity must be positive for every joint"):
        JointLimits(velocity=(1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="JointLimits.acceleration must be finite"):
        JointLimits(acceleration=float("nan"))
    with pytest.raises(ValueError, match="JointLimits.lower must be below"):
        JointLimits(lower=(4.0,) * 7)
    with pytest.raises(ValueError, match="JointLimits.max_step must be a positive"):
        JointLimits(max_step=0.0)
