"""Alg. 1 (one CGM), the full-EM M-step and the profile frame update."""

import numpy as np
import pytest
import torch

from tests.conftest import TRUE_BENT
from torchcgmm.datasets import sample_curved_mixture
from torchcgmm.kernels import (
    curved_log_prob,
    fit_curved_gaussians,
    full_em_m_step,
    optimize_frames,
    profile_log_likelihood,
    weighted_moments,
)
from torchcgmm.kernels.curved import CurvedParameters
from torchcgmm.kernels.em import Passes


def _one_component(n=4000, curvature=0.5, seed=0):
    k = slice(0, 1)
    X, _ = sample_curved_mixture(
        [1.0], TRUE_BENT["centers"][k], TRUE_BENT["rotations"][k], [[1.0, 0.01]], [[0.0, curvature]], n, seed
    )
    return torch.tensor(X)


def test_algorithm_1_recovers_a_mildly_curved_gaussian():
    X = _one_component(curvature=0.3)
    params, log_likelihood, n_iter = fit_curved_gaussians(X, variance_update="diagonal")
    assert params.curvatures[0, 1].item() == pytest.approx(0.3, abs=0.03)
    assert params.variances[0, 0].item() == pytest.approx(1.0, rel=0.1)
    assert bool(torch.isfinite(log_likelihood).all()) and n_iter >= 1


def test_profile_objective_equals_the_refitted_expected_log_likelihood():
    X = _one_component()
    resp = torch.ones(len(X), 1, dtype=torch.float64)
    moments = weighted_moments(X, resp)
    centers = torch.tensor([[0.1, 0.05]], dtype=torch.float64)
    rotations = torch.tensor(TRUE_BENT["rotations"][:1])
    profile = profile_log_likelihood(X, resp, moments, centers, rotations, 0.0)
    # Refit a and S for this frame through the full-EM formulas, then evaluate Σ log N_c.
    from torchcgmm.kernels import curved_curvatures, curved_moments, curved_variances

    frame = curved_moments(Passes.of(X, resp), moments, centers, rotations)
    a = curved_curvatures(frame, torch.zeros(1, 2, dtype=torch.float64), reg_covar=0.0)
    s = curved_variances(frame, a, 0.0)
    exact = curved_log_prob(X, centers, rotations, s, a).sum()
    constant = -0.5 * len(X) * 2 * (1 + np.log(2 * np.pi))
    assert profile.item() + constant == pytest.approx(exact.item(), rel=1e-10)


def test_optimize_frames_never_lowers_the_objective():
    X = _one_component(curvature=0.6)
    resp = torch.ones(len(X), 1, dtype=torch.float64)
    moments = weighted_moments(X, resp)
    angle = 0.5  # start 0.5 rad off the true axis
    start = torch.tensor([[[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]]])
    centers = torch.tensor([[0.3, -0.2]], dtype=torch.float64)
    before = profile_log_likelihood(X, resp, moments, centers, start, 1e-6)
    new_centers, new_rotations = optimize_frames(Passes.of(X, resp), moments, centers, start, reg_covar=1e-6,
                                                 max_steps=30)
    after = profile_log_likelihood(X, resp, moments, new_centers, new_rotations, 1e-6)
    assert after.item() > before.item()
    assert abs(new_rotations[0, 0, 0].item()) == pytest.approx(1.0, abs=1e-2)  # back on the x axis
    torch.testing.assert_close(new_rotations @ new_rotations.mT, torch.eye(2, dtype=torch.float64)[None])


@pytest.mark.parametrize("frame_update, search", [("profile", True), ("profile", False), ("thesis", True)])
def test_empty_component_is_frozen_without_nan(frame_update, search):
    X = _one_component(n=200)
    resp = torch.zeros(len(X), 2, dtype=torch.float64)
    resp[:, 0] = 1.0  # component 1 holds no membership at all
    params = CurvedParameters(torch.tensor([[0.0, 0.0], [50.0, 50.0]], dtype=torch.float64),
                              torch.eye(2, dtype=torch.float64).expand(2, 2, 2).clone(),
                              torch.ones(2, 2, dtype=torch.float64), torch.zeros(2, 2, dtype=torch.float64))
    new = full_em_m_step(
        Passes.of(X, resp, torch.ones(len(X), dtype=torch.float64)), params, reg_covar=1e-6,
        frame_update=frame_update, empty_threshold=1e-6, search=search,  # False: the frames kept
    ).params
    assert isinstance(new, CurvedParameters)
    for name, value, old in zip(new._fields, new, params):
        assert bool(torch.isfinite(value).all()), name
        torch.testing.assert_close(value[1], old[1])


def test_log_det_of_tensors_by_cholesky_equals_the_eigenvalues_and_flags_what_is_not_positive_definite():
    from torchcgmm.kernels.curved_em import _log_det_positive_definite

    generator = torch.Generator().manual_seed(0)
    factors = torch.randn(40, 5, 7, dtype=torch.float64, generator=generator)
    matrices = factors @ factors.mT / 7
    log_det, positive = _log_det_positive_definite(matrices)
    reference, reference_positive = _log_det_positive_definite(matrices.numpy())  # the ndarray path: eigenvalues
    assert positive.all() and reference_positive.all()
    assert np.allclose(log_det.numpy(), reference, rtol=1e-10, atol=1e-10)  # two factorisations of well-conditioned 5 × 5
    bad = matrices[:5].clone()
    bad[0, 4, 4] = -1.0                               # indefinite
    bad[1, 2, 3] = bad[1, 3, 2] = float("nan")        # NaN
    bad[2, 0, 0] = float("inf")                       # inf
    bad[3] = 0.0                                      # singular
    _, flags = _log_det_positive_definite(bad)
    assert flags.tolist() == [False, False, False, False, True]


@pytest.mark.parametrize("search", [True, False])
def test_the_sample_m_step_keeps_a_component_too_small_to_bend_flat_in_its_gaussian_frame(search):
    # Three points in 2-D (fewer than 2(d + 1) = 6): a = 0 in the flat Gaussian's optimal frame,
    # as the moment M-step gives it (tests/kernels/test_moments.py); before, the sample path bent
    # such components and kept the frame search's frame.
    X = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 0.5]], dtype=torch.float64)
    params = CurvedParameters(X.mean(0, keepdim=True) + 0.3, torch.eye(2, dtype=torch.float64)[None],
                              torch.ones(1, 2, dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64))
    new = full_em_m_step(Passes.of(X, torch.ones(3, 1, dtype=torch.float64)), params, reg_covar=1e-6,
                         search=search).params
    eigenvalues, eigenvectors = torch.linalg.eigh(torch.cov(X.T, correction=0))
    axes = eigenvectors.flip(-1).T
    axes = axes * torch.where((axes * params.rotations[0]).sum(-1) < 0, -1.0, 1.0)[:, None]
    # Values of order 1 from 3-point sums and a 2 × 2 eigenproblem with a gap of 0.6: rounding ~1e-15.
    assert bool((new.curvatures == 0).all())
    torch.testing.assert_close(new.centers[0], X.mean(0), rtol=0, atol=1e-12)
    torch.testing.assert_close(new.rotations[0], axes, rtol=0, atol=1e-10)
    torch.testing.assert_close(new.variances[0], eigenvalues.flip(-1) + 1e-6, rtol=1e-10, atol=1e-12)
