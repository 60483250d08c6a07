"""The frame search's statistics on samples: the local Newton model, exact frames, subsets, subsamples."""

import math

import numpy as np
import pytest
import torch

from tests.kernels.test_moments import _bent, _turned_start
from torchcgmm.datasets import chunks
from torchcgmm.kernels.curved import CurvedParameters
from torchcgmm.kernels.curved_em import _plane_rotations, profile_objective, reduced_profile, search_frames
from torchcgmm.kernels.em import Chunk, Passes, pass_moments
from torchcgmm.kernels.frame_statistics import (
    MomentFrameStatistics,
    SampleFrameStatistics,
    sample_frame_moments,
    strided_subsample,
)
from torchcgmm.kernels.moments import frame_moments, raw_moment_sums, unpack_moments
from torchcgmm.kernels.quadratic import quadratic_features


def _bent_components(n=3000, n_features=4, n_components=3, seed=0):
    """Points with one bent direction, soft memberships, and frames near (not at) the data's axes."""
    generator = torch.Generator().manual_seed(seed)
    X = torch.randn(n, n_features, dtype=torch.float64, generator=generator)
    X[:, 1] += 0.4 * X[:, 0] ** 2
    X[:, 2] *= 0.5
    resp = torch.rand(n, n_components, dtype=torch.float64, generator=generator)
    resp /= resp.sum(dim=1, keepdim=True)
    noise = torch.randn(n_components, n_features, n_features, dtype=torch.float64, generator=generator)
    rotations = torch.linalg.qr(torch.eye(n_features, dtype=torch.float64) + 0.1 * noise)[0].mT.contiguous()
    centers = 0.1 * torch.randn(n_components, n_features, dtype=torch.float64, generator=generator)
    return X, resp, centers, rotations


def _passes(X, resp):
    return Passes.of(X, resp, None, quadratic_features(X))


def test_exact_frames_on_samples_equal_the_frames_from_raw_moments():
    X, resp, centers, rotations = _bent_components()
    generator = torch.Generator().manual_seed(1)
    moved = centers[:, None] + 0.3 * torch.randn(3, 5, 4, dtype=torch.float64, generator=generator)
    turned = _plane_rotations(0.5 * torch.randn(3, 5, 3, dtype=torch.float64, generator=generator)) @ rotations[:, None]
    passes = _passes(X, resp)
    on_samples = sample_frame_moments(passes, pass_moments(passes), moved, turned)
    on_moments = frame_moments(unpack_moments(raw_moment_sums(X, resp), 4), moved, turned)
    # Sums of 3000 products up to |x|⁴ ≈ 1e2 in two orders (and through a binomial shift).
    for a, b in zip(on_samples, on_moments):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-10)


def test_the_local_model_has_the_objective_s_value_gradient_and_hessian():
    # Exact to second order: the model's error at a step of length ε falls as ε³ (a model exact to
    # first order only would fall as ε²).
    X, resp, centers, rotations = _bent_components()
    statistics = SampleFrameStatistics(_passes(X, resp), torch.float64)
    model = statistics.local_model(centers, rotations, 1e-6)
    generator = torch.Generator().manual_seed(2)
    direction = torch.randn(3, 6, 4, dtype=torch.float64, generator=generator)
    errors = []
    for epsilon in (1e-2, 1e-3):
        steps = epsilon * direction
        turned = _plane_rotations(steps[..., :-1]) @ rotations[:, None]
        moved = centers[:, None] + steps[..., -1:] * rotations[:, None, 0, :] + 0.5 * steps[..., :1] * rotations[:, None, 2, :]
        local, correction = model(moved, turned)
        value = reduced_profile(local, 1e-6).value + correction
        exact = reduced_profile(statistics.exact(moved, turned), 1e-6).value
        errors.append(float((value - exact).abs().max()))
    assert errors[1] < errors[0] / 300, errors
    # At the current frames the model is the exact objective.
    local, correction = model(centers[:, None], rotations[:, None])
    torch.testing.assert_close(reduced_profile(local, 1e-6).value + correction,
                               reduced_profile(statistics.exact(centers[:, None], rotations[:, None]), 1e-6).value,
                               rtol=1e-10, atol=1e-10)  # two summations of values of order 1–10


def test_exact_frames_of_some_components_equal_those_of_all():
    X, resp, centers, rotations = _bent_components()
    statistics = SampleFrameStatistics(_passes(X, resp), torch.float64)
    moved, turned = centers[:, None].expand(-1, 2, -1), torch.stack([rotations, rotations.flip(1)], dim=1)
    full = statistics.exact(moved, turned)
    components = torch.tensor([0, 2])
    some = statistics.exact(moved[components], turned[components], components)
    for a, b in zip(some, full):
        # Fewer rows in the GEMMs may change their summation order: rounding only.
        torch.testing.assert_close(a, b[components], rtol=1e-10, atol=1e-12)


def test_the_subsample_is_every_stride_th_row_in_memory_and_over_chunks():
    X, resp, _, _ = _bent_components(n=1000)
    passes = _passes(X, resp)
    in_memory, _ = strided_subsample(passes, pass_moments(passes), 300)
    pieces = [slice(0, 333), slice(333, 700), slice(700, 1000)]
    chunked = Passes(lambda: (Chunk(X[p], resp[p]) for p in pieces), 1000)
    over_chunks, _ = strided_subsample(chunked, pass_moments(chunked), 300)
    (a,), (b,) = list(in_memory), list(over_chunks)
    torch.testing.assert_close(a.X_shifted, X[::4])
    torch.testing.assert_close(b.X_shifted, X[::4])
    torch.testing.assert_close(a.resp, resp[::4])
    torch.testing.assert_close(a.features, quadratic_features(X[::4]))


def test_the_newton_search_on_samples_takes_the_step_of_the_search_on_moments():
    # Same objective, same model to second order, same line search: the same frames, up to the
    # finite-difference Hessians of the two (equal to second order) objectives, whose one-sided
    # mixed differences err by O(h · third derivative) ~ 1e-3 relative at h = 1e-3: at most 1e-3 of a step of at
    # most 0.5 spreads (measured 1.7e-5 after two steps).
    X, resp, centers, rotations = _bent_components()
    params = CurvedParameters(centers, rotations, torch.ones(3, 4, dtype=torch.float64), torch.zeros(3, 4, dtype=torch.float64))
    on_moments = MomentFrameStatistics(unpack_moments(raw_moment_sums(X, resp), 4))
    on_samples = SampleFrameStatistics(_passes(X, resp), torch.float64)
    on_samples.line_search_rounds, on_samples.proposal_margin = on_moments.line_search_rounds, 0.0
    on_samples.fractions_in_order = on_moments.fractions_in_order
    a = search_frames(on_moments, params, reg_covar=1e-6, newton_steps=2)
    b = search_frames(on_samples, params, reg_covar=1e-6, newton_steps=2)
    assert not torch.allclose(a[0], centers, atol=1e-3)  # the search moved
    torch.testing.assert_close(a[0], b[0], rtol=0, atol=2e-4)
    # Axes 2..d are eigenvectors (each up to its sign).
    signs = torch.sign((a[1] * b[1]).sum(dim=-1, keepdim=True))
    torch.testing.assert_close(a[1], signs * b[1], rtol=0, atol=2e-4)


def _backtracking_case(seed=0, n=2000, n_features=3, n_components=4):
    """Peaked memberships and frames far enough from the data's axes that full Newton steps fail."""
    generator = torch.Generator().manual_seed(seed)
    X = torch.randn(n, n_features, dtype=torch.float64, generator=generator)
    X[:, 1] += 0.8 * X[:, 0] ** 2
    resp = torch.rand(n, n_components, dtype=torch.float64, generator=generator) ** 4
    resp /= resp.sum(dim=1, keepdim=True)
    noise = torch.randn(n_components, n_features, n_features, dtype=torch.float64, generator=generator)
    rotations = torch.linalg.qr(torch.eye(n_features, dtype=torch.float64) + 0.3 * noise)[0].mT.contiguous()
    centers = 0.5 * torch.randn(n_components, n_features, dtype=torch.float64, generator=generator)
    ones = torch.ones(n_components, n_features, dtype=torch.float64)
    return X, resp, CurvedParameters(centers, rotations, ones, 0.0 * ones)


def test_the_backtracking_fractions_in_one_pass_take_the_steps_of_one_round_each():
    # The default rounds (1,), (½, ¼) with ¼ counted only where ½ did not improve equal the rounds
    # (1,), (½,), (¼,): the frames agree but for the rounding of the two passes' shapes (measured
    # 2e-16; 1e-10 leaves a margin of 1e5 on any machine). Without the order the best of ½ and ¼
    # is taken instead, and on this case the frames differ by 0.1: the test needs the order.
    X, resp, params = _backtracking_case()

    def search(rounds=None, in_order=True):
        statistics = SampleFrameStatistics(_passes(X, resp), torch.float64)
        assert statistics.line_search_rounds == ((1.0,), (0.5, 0.25)) and statistics.fractions_in_order
        if rounds is not None:
            statistics.line_search_rounds = rounds
        statistics.fractions_in_order = in_order
        return search_frames(statistics, params, reg_covar=1e-6, newton_steps=2)[:2]

    merged, separate, unordered = search(), search(((1.0,), (0.5,), (0.25,))), search(in_order=False)
    for a, b in zip(merged, separate):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)
    assert not torch.allclose(merged[0], unordered[0], rtol=0, atol=1e-3)


@pytest.mark.parametrize("start_angle", [0.5, 0.5 + math.pi / 2])
def test_the_search_on_samples_beyond_the_subsample_finds_the_axis_and_never_lowers_the_objective(start_angle):
    # 20,000 samples: the proposals and the second-order term come from a 8,192-row subsample, the
    # value, gradient and line search from all samples.
    X, Q = _bent(n=20_000)
    resp, raw, params = _turned_start(X, Q, start_angle)
    before = profile_objective(frame_moments(raw, params.centers, params.rotations), raw.counts, 1e-6)
    for _ in range(8):
        statistics = SampleFrameStatistics(_passes(X, resp), torch.float64)
        centers, rotations, frame, _ = search_frames(statistics, params, reg_covar=1e-6)
        after = profile_objective(frame_moments(raw, centers, rotations), raw.counts, 1e-6)
        # The search compares on sums over samples, this check on raw moments: two summations of
        # an objective of 6e4, whose rounding differs by ~1e-12 of it.
        assert bool((after >= before - 1e-10 * before.abs()).all()), (after - before).tolist()
        # The returned frame moments are the exact ones.
        for a, b in zip(frame, frame_moments(raw, centers, rotations)):
            torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-10)
        before = after
        params = params._replace(centers=centers, rotations=rotations,
                                 variances=torch.diagonal(frame.second, dim1=-2, dim2=-1))
    assert abs(float(params.rotations[0, 0] @ Q[0])) == pytest.approx(1.0, abs=1e-3)


def test_chunked_samples_give_the_in_memory_frame_search(bent):
    # The out-of-core fit runs the same statistics chunk by chunk (the data module's chunks).
    X = torch.tensor(bent[0])
    resp = torch.rand(len(X), 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    pieces = [torch.tensor(piece) for piece in chunks(bent[0], 250)]
    offsets = np.cumsum([0] + [len(p) for p in pieces])
    chunked = Passes(lambda: (Chunk(p, resp[a:b]) for p, a, b in zip(pieces, offsets[:-1], offsets[1:])), len(X))
    frames = torch.linalg.qr(torch.randn(2, 2, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(4)))[0]
    params = CurvedParameters(X.mean(0).expand(2, -1).clone(), frames, torch.ones(2, 2, dtype=torch.float64),
                              torch.zeros(2, 2, dtype=torch.float64))
    a = search_frames(SampleFrameStatistics(_passes(X, resp), torch.float64), params, reg_covar=1e-6)
    b = search_frames(SampleFrameStatistics(chunked, torch.float64), params, reg_covar=1e-6)
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y) if isinstance(x, torch.Tensor) else [torch.testing.assert_close(p, q) for p, q in zip(x, y)]


def test_the_frame_noise_is_d_over_the_points_whatever_the_weights_scale():
    from torchcgmm.kernels.curved_em import frame_noise

    counts = torch.tensor([600.0, 300.0, 100.0], dtype=torch.float64)
    torch.testing.assert_close(frame_noise(counts, 1000, 4), 4.0 / counts)  # unit weights: the points
    torch.testing.assert_close(frame_noise(counts * 1e-3, 1000, 4), 4.0 / counts)  # weights summing to 1
    np.testing.assert_allclose(frame_noise(counts.numpy() * 7.0, 1000, 4), 4.0 / counts.numpy())


def _blob_search(share, n=20_000, seed=0):
    """One search on a round blob (no curvature: every frame is as good as another, up to noise)."""
    generator = torch.Generator().manual_seed(seed)
    X = torch.randn(n, 3, dtype=torch.float64, generator=generator)
    resp = torch.ones(n, 1, dtype=torch.float64)
    rotations = torch.linalg.qr(torch.randn(1, 3, 3, dtype=torch.float64, generator=generator))[0].mT.contiguous()
    params = CurvedParameters(torch.zeros(1, 3, dtype=torch.float64), rotations, torch.ones(1, 3, dtype=torch.float64),
                              torch.zeros(1, 3, dtype=torch.float64))
    statistics = SampleFrameStatistics(_passes(X, resp), torch.float64)
    statistics.step_noise_share = share
    calls = []
    exact = statistics.exact
    statistics.exact = lambda *args, **kwargs: calls.append(args) or exact(*args, **kwargs)
    return search_frames(statistics, params, reg_covar=1e-6, screen_axes=False), params, calls


def test_a_step_within_the_frame_s_noise_costs_no_line_search_and_leaves_the_principal_axis():
    # A round blob of 20,000 points: the Newton step gains a small fraction of the d/2 nats that
    # fitting the frame to noise gains (measured 0.0062 of it); the default share 0.1 skips its line
    # search (no exact pass at a moved frame), share 0 takes it.
    skipped, params, calls = _blob_search(SampleFrameStatistics.step_noise_share)
    assert SampleFrameStatistics.step_noise_share == 0.1
    assert 0.0 < float(skipped.gain_share[0]) < 0.1
    assert len(calls) == 0  # the frame moments come from the local model's exact current frame
    # The principal axis is copied, not recomputed: measured bit-equal (1e-12 is only a bound).
    torch.testing.assert_close(skipped.rotations[0, 0], params.rotations[0, 0], rtol=0, atol=1e-12)
    taken, _, calls = _blob_search(0.0)
    assert len(calls) >= 1
    assert not torch.allclose(taken.rotations[0, 0], params.rotations[0, 0], rtol=0, atol=1e-6)


def test_refitting_the_minor_axes_keeps_the_principal_axis_and_never_lowers_the_objective():
    from torchcgmm.kernels.curved_em import refit_minor_axes

    X, resp, centers, rotations = _bent_components()
    raw = unpack_moments(raw_moment_sums(X, resp), 4)
    frame = frame_moments(raw, centers, rotations)
    new_centers, new_rotations, new_frame = refit_minor_axes(frame, centers, rotations, 1e-6)
    # r_1 is copied (measured bit-equal) and the centre moves across it by a combination of the
    # other axes, orthogonal to r_1 to rounding (measured 7e-18 along it); 1e-12 leaves 1e5.
    torch.testing.assert_close(new_rotations[:, 0], rotations[:, 0], rtol=0, atol=1e-12)
    torch.testing.assert_close((new_centers * rotations[:, 0]).sum(1), (centers * rotations[:, 0]).sum(1),
                               rtol=0, atol=1e-12)
    before = profile_objective(frame, raw.counts, 1e-6)
    after = profile_objective(frame_moments(raw, new_centers, new_rotations), raw.counts, 1e-6)
    assert bool((after > before + 1.0).all()), (after - before).tolist()  # the frames were off: a real gain
    # The moments follow by a change of frame, not a pass: measured 9e-14 relative, 4e-16 absolute
    # (moments of order 1 to 4 of unit-scale data); 1e-9 and 1e-10 as the search's own test.
    for a, b in zip(new_frame, frame_moments(raw, new_centers, new_rotations)):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_damped_steps_descend_and_stay_within_their_lengths(seed):
    # For any symmetric Hessian (definite or not), -(|H| + λI)⁻¹ g with λ = |g| / L descends
    # (gᵀs < 0) and is at most L long; a long L gives the Newton step where H is positive definite.
    # Measured: |s| ≤ 0.99993 L, so the 1e-12 above L is only the eigenbasis's rounding (~1e-15);
    # the Newton step at L = 1e12 differs by λ = |g| / L, 3.4e-9 relative at most (rtol 1e-6).
    from torchcgmm.kernels.curved_em import _damped_steps

    generator = torch.Generator().manual_seed(seed)
    n = 5
    factor = torch.randn(4, n, n, dtype=torch.float64, generator=generator)
    hessian = factor @ factor.mT
    hessian[1] -= 3.0 * torch.eye(n, dtype=torch.float64)  # indefinite
    gradient = torch.randn(4, n, dtype=torch.float64, generator=generator)
    curvature, axes = torch.linalg.eigh(hessian)
    lengths = torch.tensor([1e12, 1.0, 1e-2, 1e-4], dtype=torch.float64)[None, :, None]
    steps = _damped_steps(gradient, curvature, axes, lengths)
    assert steps.shape == (4, 4, n)
    assert bool(((steps * gradient[:, None, :]).sum(-1) < 0).all())
    assert bool((torch.linalg.vector_norm(steps, dim=-1) <= lengths[..., 0] * (1 + 1e-12)).all())
    definite = torch.linalg.eigvalsh(hessian).min(dim=-1).values > 0
    newton = -torch.linalg.solve(hessian, gradient[..., None])[..., 0]
    torch.testing.assert_close(steps[definite, 0], newton[definite], rtol=1e-6, atol=0)
