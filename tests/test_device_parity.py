"""Device and dtype parity: every estimator and the robot kernels on CPU float32 and, when a GPU is
present, on CUDA in float32 and float64, against the CPU float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcgmm import CGMR, GMR, CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture

TARGETS = [("cpu", torch.float32)] + (
    [pytest.param("cuda", torch.float32, marks=pytest.mark.cuda), pytest.param("cuda", torch.float64, marks=pytest.mark.cuda)]
    if torch.cuda.is_available() else [])
ESTIMATORS = {
    "GMM": lambda **kw: GaussianMixture(3, random_state=0, **kw),
    "GMM-diag": lambda **kw: GaussianMixture(3, covariance_type="diag", random_state=0, **kw),
    "CGMM": lambda **kw: CurvedGaussianMixture(3, random_state=0, max_iter=40, **kw),
    "CGMM-thesis": lambda **kw: CurvedGaussianMixture(3, frame_update="thesis", random_state=0, max_iter=40, **kw),
    "FGMM": lambda **kw: FuzzyGaussianMixture(3, random_state=0, max_iter=40, **kw),
}


@pytest.fixture(scope="module")
def curved():
    rng = np.random.default_rng(0)
    u = rng.uniform(-1.5, 1.5, 1500)
    branches = [np.column_stack([u + 4 * k, 0.6 * u**2 * (-1) ** k + rng.normal(scale=0.1, size=u.size)]) for k in range(3)]
    return np.concatenate(branches)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("name", list(ESTIMATORS))
@pytest.mark.parametrize("device,dtype", TARGETS)
def test_estimators_agree_across_devices_and_dtypes(curved, name, device, dtype):
    reference = ESTIMATORS[name]().fit(curved)
    other = ESTIMATORS[name](device=device, dtype=dtype).fit(torch.as_tensor(curved, device=device, dtype=dtype))
    assert other.weights_.device.type == device and other.weights_.dtype == dtype
    X = torch.as_tensor(curved, device=device, dtype=dtype)
    assert abs(float(other.score(X)) - float(reference.score(curved))) < 1e-3 * abs(float(reference.score(curved))) + 1e-3
    agreement = (other.predict(X).cpu().numpy() == reference.predict(curved)).mean()
    assert agreement > 0.99
    samples, labels = other.sample(50)
    assert samples.device.type == device and torch.isfinite(samples).all()
    moved = other.to(device="cpu", dtype=torch.float64)
    assert moved.weights_.dtype == torch.float64 and moved.weights_.device.type == "cpu"
    np.testing.assert_allclose(moved.score(curved), float(other.score(X)), rtol=1e-4)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("device,dtype", TARGETS)
def test_regression_agrees_across_devices(device, dtype):
    t = np.linspace(0, 1, 200)
    demos = [np.column_stack([t, np.sin(3 * t) + 0.01 * k, np.cos(2 * t)]) for k in range(4)]
    target = np.mean([demo[:, 1:] for demo in demos], axis=0)
    queries = t[:, None]
    for regressor, mixture in ((CGMR, CurvedGaussianMixture), (GMR, GaussianMixture)):
        reference = np.asarray(regressor(mixture(3, random_state=0)).fit(demos).predict(queries))
        other = regressor(mixture(3, random_state=0, device=device, dtype=dtype)).fit(demos)
        prediction = np.asarray(other.predict(queries))
        assert np.isfinite(prediction).all()
        if dtype == torch.float64:
            np.testing.assert_allclose(prediction, reference, atol=1e-4)
        else:
            # A float32 fit takes a measurably different path: its log-likelihood's rounding decides
            # when the EM stops (tol = 1e-3) and, for the CGMM, the quartic moments u₁⁴ lose digits;
            # measured 1.5e-3 to 1.3e-2 from the float64 GMR and up to 0.05 from the float64 CGMR
            # across summation orders, so the check is that it regresses the demonstrations as well.
            error = np.sqrt(np.mean((prediction - target) ** 2))
            assert error < np.sqrt(np.mean((reference - target) ** 2)) + 0.02


@pytest.mark.parametrize("device,dtype", TARGETS)
def test_robot_ik_agrees_across_devices(device, dtype):
    pytest.importorskip("pytorch_kinematics")
    from torchcgmm.robot import NullSpaceIK, Sawyer, rotation_to_quaternion

    reference_robot, robot = Sawyer(), Sawyer(dtype=dtype, device=device)
    q = reference_robot.neutral + 0.3 * torch.sin(torch.linspace(0, 3, 20, dtype=torch.float64))[:, None]
    T, p_w = reference_robot.fk(q)
    targets = (T[None, :, :3, 3], rotation_to_quaternion(T[None, :, :3, :3]), p_w[None])
    tolerances = dict(tol=1e-5, position_tolerance=1e-3, orientation_tolerance=1e-2) if dtype == torch.float32 else {}
    result = NullSpaceIK(robot, **tolerances).solve(*targets, q0=q[0])
    assert result.q.device.type == device and result.q.dtype == dtype
    assert float(result.position_error.max()) < 1e-4
