"""Raw moments up to order four and the profile M-step on them (kernels/moments.py, curved_em.py)."""

import itertools
import math

import numpy as np
import pytest
import torch

from torchcgmm.kernels.curved import CurvedParameters, curved_log_prob, local_coordinates
from torchcgmm.kernels.curved_em import (
    fixed_frame_update,
    frame_closed_form,
    moment_m_step,
    profile_objective,
    reduced_profile,
    search_frames,
)
from torchcgmm.kernels.em import (
    MAX_BEND,
    CurvedMoments,
    FrameMomentSums,
    Passes,
    curved_curvatures,
    curved_moments,
    curved_space_covariance,
    curved_variances,
    frame_moment_sums,
    weighted_moments,
)
from torchcgmm.kernels.frame_statistics import MomentFrameStatistics
from torchcgmm.kernels.moments import (
    frame_moment_sums_from_raw,
    frame_moments,
    monomial_features,
    monomial_features_any_order,
    n_monomials,
    raw_moment_sums,
    unpack_moments,
)


def _random_frames(n_components, n_features, generator):
    rotations = torch.linalg.qr(torch.randn(n_components, n_features, n_features, dtype=torch.float64,
                                            generator=generator))[0]
    centers = torch.randn(n_components, n_features, dtype=torch.float64, generator=generator)
    return centers, rotations


def _bent(n=600, curvature=0.6, angle=0.3, seed=0):
    """One bent cluster: u ~ U(-1.5, 1.5), v = curvature u² + noise, rotated by ``angle``."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.5, 1.5, n)
    Y = np.stack([u, -curvature * u ** 2 + rng.normal(0, 0.05, n)], axis=1)
    Q = np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
    return torch.tensor(Y @ Q + np.array([0.4, -0.2])), torch.tensor(Q)


def _turned_start(X, Q, angle):
    """One component's unit memberships, raw moments, and a frame turned by ``angle`` off the true axes."""
    resp = torch.ones(len(X), 1, dtype=torch.float64)
    raw = unpack_moments(raw_moment_sums(X, resp), 2)
    c, s = math.cos(angle), math.sin(angle)
    params = CurvedParameters(X.mean(0, keepdim=True), torch.tensor([[[c, s], [-s, c]]], dtype=torch.float64) @ Q,
                              torch.ones(1, 2, dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64))
    return resp, raw, params


@pytest.mark.parametrize("n_features", [1, 2, 3, 5])
def test_monomial_features_are_every_monomial_of_degree_at_most_four(n_features):
    generator = torch.Generator().manual_seed(0)
    Y = torch.randn(7, n_features, dtype=torch.float64, generator=generator)
    features = monomial_features(Y)
    assert features.shape == (n_monomials(n_features), 7) == (math.comb(n_features + 4, 4), 7)
    expected = [torch.ones(7, dtype=torch.float64)]
    for degree in range(1, 5):
        for index in itertools.combinations_with_replacement(range(n_features), degree):
            expected.append(torch.prod(Y[:, list(index)], dim=1))
    torch.testing.assert_close(features, torch.stack(expected), rtol=1e-14, atol=0)


@pytest.mark.parametrize("n_features", [1, 3, 10])
def test_the_gathered_and_the_grouped_monomials_are_the_same_bits(n_features, monkeypatch):
    # A few rows (sequential partial_fit) gather each degree's prefixes; many rows take the grouped
    # products. Both multiply the same two numbers for every monomial, so fits do not depend on the path.
    from torchcgmm.kernels import moments

    Y = torch.randn(40, n_features, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 3.0
    monkeypatch.setattr(moments, "GATHERED_MONOMIAL_ROWS", 40)
    gathered = monomial_features(Y)
    monkeypatch.setattr(moments, "GATHERED_MONOMIAL_ROWS", 39)
    grouped = monomial_features(Y)
    assert torch.equal(gathered, grouped)
    assert torch.equal(raw_moment_sums(None, torch.ones(40, 2, dtype=torch.float64), gathered),
                       raw_moment_sums(Y, torch.ones(40, 2, dtype=torch.float64)))


@pytest.mark.parametrize("n_rows", [40, 300])
@pytest.mark.parametrize("n_components", [3, 16])
def test_sums_over_monomials_in_any_order_are_the_packed_sums(n_rows, n_components):
    """A partial_fit batch keeps its monomials in the order they are built in and permutes the
    (K, C) sums instead of the (C, N) monomials: the same sums, up to the GEMM's summation order."""
    generator = torch.Generator().manual_seed(2)
    Y = torch.randn(n_rows, 10, dtype=torch.float64, generator=generator) * 3.0
    resp = torch.rand(n_rows, n_components, dtype=torch.float64, generator=generator)
    features, order = monomial_features_any_order(Y)
    assert (order is None) == (n_rows <= 256)  # GATHERED_MONOMIAL_ROWS: a few rows are built packed
    packed = monomial_features(Y)
    sums = raw_moment_sums(None, resp, features, order=order)
    expected = raw_moment_sums(None, resp, packed)
    magnitude = resp.T @ packed.abs().T  # Σ |r y^α|: what bounds a reordering's rounding
    assert float(((sums - expected).abs() - 64 * torch.finfo(Y.dtype).eps * magnitude).max()) <= 0.0
    if order is not None:
        assert not torch.equal(features, packed)  # the grouped order really is another order


@pytest.mark.parametrize("n_rows", [50, 300])  # at most GATHERED_MONOMIAL_ROWS rows are summed in the packed order
@pytest.mark.parametrize("n_features", [1, 2, 4])
def test_raw_moments_unpack_to_the_symmetric_tensors_of_an_einsum_oracle(n_features, n_rows):
    generator = torch.Generator().manual_seed(1)
    Y = torch.randn(n_rows, n_features, dtype=torch.float64, generator=generator)
    resp = torch.rand(n_rows, 3, dtype=torch.float64, generator=generator)
    sums = raw_moment_sums(Y, resp)
    # Blocks of a few rows (beyond GATHERED_MONOMIAL_ROWS), or the kept features, give the same sums.
    torch.testing.assert_close(raw_moment_sums(Y, resp, block_elements=3 * sums.shape[1]), sums)
    torch.testing.assert_close(raw_moment_sums(Y, resp, monomial_features(Y)), sums)
    raw = unpack_moments(sums, n_features)
    # The oracle: Σ r z⊗z⊗z⊗z in the homogeneous coordinates z = (1, y), normalised by n_k + 10 ε.
    Z = torch.cat([torch.ones(n_rows, 1, dtype=Y.dtype), Y], dim=1)
    counts = resp.sum(0)
    oracle = torch.einsum("nk,na,nb,nc,nd->kabcd", resp, Z, Z, Z, Z) / (counts + 10 * torch.finfo(Y.dtype).eps)[
        :, None, None, None, None]
    width = n_features + 1
    # Sums of 50–300 products up to |y|⁴ ≈ 100 in another order: rounding ≤ N ε Σ|terms| / N ≤ 1e-12
    # (measured at most 4.4e-15 absolute, against atol 1e-10).
    torch.testing.assert_close(raw.counts, counts, rtol=1e-12, atol=1e-10)
    torch.testing.assert_close(raw.expectations, oracle.reshape(3, width * width, width * width), rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("n_features", [1, 2, 3, 6])
def test_frame_moments_from_raw_moments_equal_the_sums_over_samples(n_features):
    generator = torch.Generator().manual_seed(2)
    Y = 2.0 * torch.randn(400, n_features, dtype=torch.float64, generator=generator) + 1.0
    resp = torch.rand(400, 4, dtype=torch.float64, generator=generator)
    centers, rotations = _random_frames(4, n_features, generator)
    raw = unpack_moments(raw_moment_sums(Y, resp), n_features)
    expected = curved_moments(Passes.of(Y, resp), weighted_moments(Y, resp), centers, rotations)
    # The binomial expansion about a point |w| ≈ 3 away cancels digits: measured 1e-13 on moments of
    # order 1–600; 1e-9 bounds it on any machine's summation order.
    for value, oracle in zip(frame_moments(raw, centers, rotations), expected):
        torch.testing.assert_close(value, oracle, rtol=1e-9, atol=1e-9)
    # A candidate dimension evaluates several frames per component at once.
    stacked = frame_moments(raw, centers[:, None].expand(-1, 3, -1), rotations[:, None].expand(-1, 3, -1, -1))
    for value, oracle in zip(stacked, expected):
        torch.testing.assert_close(value[:, 1], oracle, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("n_features", [1, 3, 10])
def test_frame_moment_sums_of_samples_add_to_those_from_raw_moments(n_features):
    # The sums partial_fit keeps at fixed frames: taken on the samples' local coordinates, they are
    # frame_moments times n_k + 10 eps, and the sums of two batches are those of their union.
    generator = torch.Generator().manual_seed(5)
    Y = 2.0 * torch.randn(300, n_features, dtype=torch.float64, generator=generator) + 1.0
    resp = torch.rand(300, 4, dtype=torch.float64, generator=generator)
    centers, rotations = _random_frames(4, n_features, generator)
    u = local_coordinates(Y, centers, rotations)
    direct = frame_moment_sums(u[:120], resp[:120]) + frame_moment_sums(u[120:], resp[120:])
    from_raw = frame_moment_sums_from_raw(unpack_moments(raw_moment_sums(Y, resp), n_features), centers, rotations)
    # As above: the raw route's binomial expansion about |w| ≈ 3 loses digits (1e-13 measured).
    for value, oracle in zip(direct, from_raw):
        torch.testing.assert_close(value, oracle, rtol=1e-9, atol=1e-9)
    expected = curved_moments(Passes.of(Y, resp), weighted_moments(Y, resp), centers, rotations)
    for value, oracle in zip(direct.normalised(), expected):
        torch.testing.assert_close(value, oracle, rtol=1e-9, atol=1e-9)
    with pytest.raises(AssertionError):  # the sums are not normalised
        torch.testing.assert_close(direct.mean, expected.mean, rtol=1e-9, atol=1e-9)


def test_frame_moment_sums_of_single_samples_add_to_the_batch_s():
    # partial_fit's sequential steps take the one-sample outer product, batches a batched product:
    # the same sums in other orders (measured 5e-13 apart on sums up to 5e3, 2e-12 from the einsums:
    # relative 1e-16 to 1e-15, so rtol 1e-10 leaves a margin of 1e5 on any machine); the named sums
    # are views of the packed ones, in the layout of .of().
    generator = torch.Generator().manual_seed(8)
    Y = 2.0 * torch.randn(50, 3, dtype=torch.float64, generator=generator)
    resp = torch.rand(50, 4, dtype=torch.float64, generator=generator)
    u = local_coordinates(Y, *_random_frames(4, 3, generator))
    batch = frame_moment_sums(u, resp)
    one_by_one = frame_moment_sums(u[:1], resp[:1])
    for row in range(1, 50):
        one_by_one = one_by_one + frame_moment_sums(u[row:row + 1], resp[row:row + 1])
    torch.testing.assert_close(one_by_one.packed, batch.packed, rtol=1e-10, atol=1e-10)
    expected = (resp.sum(0), torch.einsum("nk,nki->ki", resp, u), torch.einsum("nk,nki,nkj->kij", resp, u, u),
                torch.einsum("nk,nk,nki->ki", resp, u[..., 0] ** 2, u), (resp * u[..., 0] ** 4).sum(0))
    for value, oracle in zip(batch, expected):
        torch.testing.assert_close(value, oracle, rtol=1e-10, atol=1e-10)
    for value, repacked in zip(batch, FrameMomentSums.of(*batch)):
        assert torch.equal(value, repacked)


def test_one_sample_s_frame_moment_sums_in_numpy_are_torch_s_bits():
    # partial_fit keeps the sums of one-sample batches in NumPy on the CPU: an outer product, the
    # same IEEE operations in either namespace; batches of several samples agree to rounding.
    generator = torch.Generator().manual_seed(9)
    Y = 2.0 * torch.randn(40, 3, dtype=torch.float64, generator=generator)
    resp = torch.rand(40, 4, dtype=torch.float64, generator=generator)
    u = local_coordinates(Y, *_random_frames(4, 3, generator))
    for rows in (slice(0, 1), slice(7, 8)):
        in_numpy = frame_moment_sums(u[rows].numpy(), resp[rows].numpy())
        assert isinstance(in_numpy.packed, np.ndarray)
        assert torch.equal(torch.from_numpy(in_numpy.packed), frame_moment_sums(u[rows], resp[rows]).packed)
    # A batched product: bit-equal here (sums up to 2e3), but BLAS may sum the 40 terms in another
    # order elsewhere: at most 40 roundings of terms up to 2e3 (9e-12 absolute, also where signed
    # terms cancel), so atol 1e-10 leaves 11x and rtol 1e-12 250x.
    np.testing.assert_allclose(frame_moment_sums(u.numpy(), resp.numpy()).packed, frame_moment_sums(u, resp).packed.numpy(),
                               rtol=1e-12, atol=1e-10)


def test_the_fixed_frame_update_on_the_host_is_the_closed_form_in_torch():
    # The oracle is the closed form as partial_fit took it in torch before: frame_closed_form, and a
    # component that is empty or not finite keeps its parameters. NumPy and torch take the same
    # +, -, ×, ÷ and √ on the same numbers: the same bits.
    generator = torch.Generator().manual_seed(10)
    n_features = 3
    Y = torch.randn(200, n_features, dtype=torch.float64, generator=generator)
    resp = torch.rand(200, 4, dtype=torch.float64, generator=generator)
    resp[:, 3] = 0.0  # an empty component
    centers, rotations = _random_frames(4, n_features, generator)
    sums = frame_moment_sums(local_coordinates(Y, centers, rotations), resp)
    variances = torch.rand(4, n_features, dtype=torch.float64, generator=generator) + 0.5
    curvatures = 0.1 * torch.randn(4, n_features, dtype=torch.float64, generator=generator)
    curvatures[:, 0] = 0.0
    new = frame_closed_form(sums.normalised(), sums.counts, CurvedParameters(centers, rotations, variances, curvatures),
                            reg_covar=1e-6)
    keep = (sums.counts > 1.0)[:, None]
    for packed in (sums.packed, sums.packed.numpy()):  # tensor sums, or sums kept in NumPy
        update = fixed_frame_update(FrameMomentSums(packed), variances, curvatures, empty=1.0, reg_covar=1e-6)
        assert all(isinstance(value, torch.Tensor) for value in update)
        assert torch.equal(update.counts, sums.counts)
        assert torch.equal(update.variances, torch.where(keep, new.variances, variances))
        assert torch.equal(update.curvatures, torch.where(keep, new.curvatures, curvatures))
    assert torch.equal(update.variances[3], variances[3]) and not torch.equal(update.variances[0], variances[0])
    # An update that is not finite is not taken either.
    broken = sums.packed.clone()
    broken[1, -1, -1] = math.inf
    update = fixed_frame_update(FrameMomentSums(broken), variances, curvatures, empty=1.0, reg_covar=1e-6)
    assert torch.equal(update.variances[1], variances[1]) and torch.equal(update.curvatures[1], curvatures[1])
    assert bool(torch.isfinite(update.variances).all())


def test_the_diagonal_variances_are_the_diagonal_of_the_curved_space_covariance():
    # curved_variances("diagonal") takes diag(Σ_CS) term by term in curved_space_covariance's order:
    # the same IEEE operations on the same numbers, so the same bits on any machine.
    generator = torch.Generator().manual_seed(9)
    second = torch.randn(5, 4, 4, dtype=torch.float64, generator=generator)
    frame = CurvedMoments(torch.randn(5, 4, dtype=torch.float64, generator=generator), second @ second.mT,
                          torch.randn(5, 4, dtype=torch.float64, generator=generator),
                          torch.rand(5, dtype=torch.float64, generator=generator))
    curvatures = torch.randn(5, 4, dtype=torch.float64, generator=generator)
    diagonal = torch.diagonal(curved_space_covariance(frame, curvatures), dim1=-2, dim2=-1)
    assert torch.equal(curved_variances(frame, curvatures, 1e-3), diagonal.clamp_min(0.0) + 1e-3)
    host = curved_variances(CurvedMoments(*(value.numpy() for value in frame)), curvatures.numpy(), 1e-3)
    np.testing.assert_array_equal(host, (diagonal.clamp_min(0.0) + 1e-3).numpy())


def test_the_closed_form_at_fixed_frames_is_the_moment_m_step_without_a_search():
    # frame_closed_form on frame moments equals moment_m_step with frame_steps=0 (the frames kept).
    generator = torch.Generator().manual_seed(6)
    Y = torch.randn(500, 3, dtype=torch.float64, generator=generator)
    Y[:, 1] += 0.5 * Y[:, 0] ** 2
    resp = torch.softmax(torch.randn(500, 3, dtype=torch.float64, generator=generator), dim=1)
    centers, rotations = _random_frames(3, 3, generator)
    params = CurvedParameters(centers, rotations, torch.ones(3, 3, dtype=torch.float64),
                              torch.zeros(3, 3, dtype=torch.float64))
    sums = frame_moment_sums(local_coordinates(Y, centers, rotations), resp)
    closed = frame_closed_form(sums.normalised(), sums.counts, params, reg_covar=1e-6)
    for host in (True, False):
        stepped = moment_m_step(raw_moment_sums(Y, resp), params, reg_covar=1e-6, frame_steps=0, host_search=host).params
        # The frame moments by two routes (the samples' local coordinates, the raw moments' binomial
        # expansion about centres |C| ≈ 2): 1e-14 apart on parameters of order 0.1–3 (measured);
        # the exact zeros (a's first column) agree exactly.
        for value, oracle in zip(closed, stepped):
            torch.testing.assert_close(value, oracle, rtol=1e-9, atol=1e-12)
    assert bool((closed.curvatures[:, 1:].abs() > 1e-3).any())  # the case bends


@pytest.mark.parametrize("host", [True, False])
def test_the_moment_m_step_without_a_search_is_the_samples_step_that_keeps_the_principal_axes(host):
    # moment_m_step(search=False) keeps each r_1 and r_1 · C and solves the rest in closed form,
    # as full_em_m_step(search=False) does on the samples (refit_minor_axes): the same parameters,
    # and r_1 is kept while axes 2..d and the centre across r_1 move.
    from torchcgmm.kernels.curved_em import full_em_m_step

    generator = torch.Generator().manual_seed(4)
    Y = torch.randn(800, 3, dtype=torch.float64, generator=generator) * torch.tensor([1.5, 0.6, 0.3], dtype=torch.float64)
    Y[:, 1] += 0.4 * Y[:, 0] ** 2
    resp = torch.softmax(torch.randn(800, 2, dtype=torch.float64, generator=generator), dim=1)
    centers, rotations = _random_frames(2, 3, generator)
    params = CurvedParameters(0.1 * centers, rotations, torch.tensor([[2.0, 0.5, 0.1]] * 2, dtype=torch.float64),
                              torch.zeros(2, 3, dtype=torch.float64))
    on_moments = moment_m_step(raw_moment_sums(Y, resp), params, reg_covar=1e-6, search=False, host_search=host)
    on_samples = full_em_m_step(Passes.of(Y, resp), params, reg_covar=1e-6, search=False)
    assert on_moments.gain_share is None and on_samples.gain_share is None
    # Two routes to the same frame moments (the contraction of raw moments about centres |C| ≈ 0.2,
    # and the samples' local coordinates): measured at most 2e-15 apart on values of order 0.1-3.
    for value, oracle in zip(on_moments.params, on_samples.params):
        torch.testing.assert_close(value, oracle, rtol=1e-9, atol=1e-11)
    # r_1 is kept bit for bit and r_1 · C to 6e-17 (measured): 1e-12 is a margin, not a tolerance.
    torch.testing.assert_close(on_moments.params.rotations[:, 0], rotations[:, 0], rtol=0, atol=1e-12)
    torch.testing.assert_close((on_moments.params.rotations[:, 0] * on_moments.params.centers).sum(1),
                               (rotations[:, 0] * params.centers).sum(1), rtol=0, atol=1e-12)
    assert float((on_moments.params.rotations[:, 1:] - rotations[:, 1:]).abs().max()) > 1e-3
    searched = moment_m_step(raw_moment_sums(Y, resp), params, reg_covar=1e-6, host_search=host)
    assert searched.gain_share is not None and searched.gain_share.shape == (2,)


def test_reduced_profile_is_the_profile_objective_at_its_closed_form_frame():
    # Hadamard: the closed-form axes 2..d and centre offset never do worse than the frame given,
    # and the objective they reach is the reduced value.
    generator = torch.Generator().manual_seed(3)
    n_features = 3
    Y = torch.randn(500, n_features, dtype=torch.float64, generator=generator) @ torch.diag(
        torch.tensor([2.0, 1.0, 0.5], dtype=torch.float64))
    resp = torch.rand(500, 2, dtype=torch.float64, generator=generator)
    raw = unpack_moments(raw_moment_sums(Y, resp), n_features)
    centers, rotations = _random_frames(2, n_features, generator)
    frame = frame_moments(raw, centers, rotations)
    reduced = reduced_profile(type(frame)(*(v[:, None] for v in frame)), 1e-6)
    vectors = torch.linalg.eigh(reduced.compressed[:, 0])[1].flip(-1)
    best_rotations = torch.cat([rotations[:, :1], vectors.mT @ rotations[:, 1:]], dim=1)
    best_centers = centers + (reduced.offsets[:, 0, None, :] @ rotations[:, 1:])[:, 0]
    reached = profile_objective(frame_moments(raw, best_centers, best_rotations), raw.counts, 1e-6)
    torch.testing.assert_close(reached, -0.5 * (raw.counts + 10 * torch.finfo(torch.float64).eps)
                               * reduced.value[:, 0], rtol=1e-10, atol=1e-8)
    assert bool((reached >= profile_objective(frame, raw.counts, 1e-6) - 1e-9).all())


@pytest.mark.parametrize("start_angle", [0.5, 0.5 + math.pi / 2])
def test_search_frames_finds_the_curved_axis_and_never_lowers_the_objective(start_angle):
    # From 0.5 rad off, or with the axes swapped (the curved axis second): back on the true axis.
    X, Q = _bent()
    resp, raw, params = _turned_start(X, Q, start_angle)
    before = profile_objective(frame_moments(raw, params.centers, params.rotations), raw.counts, 1e-6)
    for _ in range(8):
        centers, rotations, frame, _ = search_frames(MomentFrameStatistics(raw), params, reg_covar=1e-6, newton_steps=3)
        after = profile_objective(frame, raw.counts, 1e-6)
        assert bool((after >= before - 1e-9).all())
        before = after
        params = params._replace(centers=centers, rotations=rotations,
                                 variances=torch.diagonal(frame.second, dim1=-2, dim2=-1))
    assert abs(float(params.rotations[0, 0] @ Q[0])) == pytest.approx(1.0, abs=1e-3)
    torch.testing.assert_close(params.rotations @ params.rotations.mT, torch.eye(2, dtype=torch.float64)[None])


def test_moment_m_step_recovers_a_bent_cluster_and_matches_the_sample_objective():
    X, Q = _bent(curvature=0.6)
    resp = torch.ones(len(X), 1, dtype=torch.float64)
    params = CurvedParameters(X.mean(0, keepdim=True), Q[None].clone(), torch.ones(1, 2, dtype=torch.float64),
                              torch.zeros(1, 2, dtype=torch.float64))
    sums = raw_moment_sums(X, resp)
    for _ in range(6):
        params = moment_m_step(sums, params, reg_covar=1e-6).params
    assert abs(float(params.curvatures[0, 1])) == pytest.approx(0.6, abs=0.03)
    # The parameters are the closed forms of Eqs. 4.10 and 4.13 at the frame found, on the samples.
    frame = curved_moments(Passes.of(X, resp), weighted_moments(X, resp), params.centers, params.rotations)
    a = curved_curvatures(frame, torch.zeros(1, 2, dtype=torch.float64), reg_covar=1e-6)
    torch.testing.assert_close(params.curvatures, a, rtol=1e-8, atol=1e-10)
    torch.testing.assert_close(params.variances, curved_variances(frame, a, 1e-6), rtol=1e-8, atol=1e-12)
    assert bool(torch.isfinite(curved_log_prob(X, *params[:2], params.variances, params.curvatures)).all())


def test_moment_m_step_is_equivariant_to_the_units():
    # An isotropic change of units is exact for a curved Gaussian: sums taken in other units give
    # the same parameters, mapped.
    X, Q = _bent()
    resp = torch.ones(len(X), 1, dtype=torch.float64)
    params = CurvedParameters(X.mean(0, keepdim=True), Q[None].clone(), torch.ones(1, 2, dtype=torch.float64),
                              torch.zeros(1, 2, dtype=torch.float64))
    plain = moment_m_step(raw_moment_sums(X, resp), params, reg_covar=1e-6).params
    scale = 1000.0
    scaled = moment_m_step(raw_moment_sums(X / scale, resp), params, reg_covar=1e-6, scale=scale).params
    for value, expected in zip(scaled, plain):
        torch.testing.assert_close(value, expected, rtol=1e-7, atol=1e-9)


def test_curvatures_are_bounded_and_tiny_components_stay_flat():
    frame = CurvedMoments
    # E[u_1²] = 1e-8, E[u_1⁴] = 1e-15, E[u_1² u_2] = 1e-3: unbounded, a = 1e12.
    moments = frame(torch.zeros(1, 2, dtype=torch.float64), torch.diag(torch.tensor([1e-8, 1.0]))[None].double(),
                    torch.tensor([[0.0, 1e-3]], dtype=torch.float64), torch.tensor([1e-15], dtype=torch.float64))
    a = curved_curvatures(moments, torch.zeros(1, 2, dtype=torch.float64), reg_covar=0.0)
    assert float(a[0, 1].abs()) * 1e-4 == pytest.approx(MAX_BEND)
    # The bound is in units of the regularised spread σ_1² = E[u_1²] + reg_covar, the one the
    # component's density and samples have: here 1e-8 + 1e-6.
    a = curved_curvatures(moments, torch.zeros(1, 2, dtype=torch.float64), reg_covar=1e-6)
    assert float(a[0, 1].abs()) * math.sqrt(1e-8 + 1e-6) == pytest.approx(MAX_BEND)
    # Three points: the moment M-step keeps the component flat.
    X = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 0.5]], dtype=torch.float64)
    params = CurvedParameters(X.mean(0, keepdim=True), torch.eye(2, dtype=torch.float64)[None],
                              torch.ones(1, 2, dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64))
    new = moment_m_step(raw_moment_sums(X, torch.ones(3, 1, dtype=torch.float64)), params, reg_covar=1e-6).params
    assert bool((new.curvatures == 0).all()) and all(bool(torch.isfinite(v).all()) for v in new)
    # ... in the flat Gaussian's optimal frame: the mean, the covariance's eigenvectors by
    # decreasing variance (signs following the start's axes) and its eigenvalues (+ reg_covar).
    covariance = torch.cov(X.T, correction=0)
    eigenvalues, eigenvectors = torch.linalg.eigh(covariance)
    axes = eigenvectors.flip(-1).T
    axes = axes * torch.where((axes * params.rotations[0]).sum(-1) < 0, -1.0, 1.0)[:, None]
    torch.testing.assert_close(new.centers[0], X.mean(0), rtol=0, atol=1e-12)
    torch.testing.assert_close(new.rotations[0], axes, rtol=0, atol=1e-10)
    torch.testing.assert_close(new.variances[0], eigenvalues.flip(-1) + 1e-6, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("n_features", [2, 3, 5])
def test_plane_rotations_are_the_exponential_of_their_generator(n_features):
    from torchcgmm.kernels.curved_em import _plane_rotations

    generator = torch.Generator().manual_seed(4)
    angles = torch.randn(4, 6, n_features - 1, dtype=torch.float64, generator=generator)
    angles[0, 0] = 0.0  # the identity, where the plane is undefined
    generators = torch.zeros(4, 6, n_features, n_features, dtype=torch.float64)
    generators[..., 0, 1:] = angles
    generators[..., 1:, 0] = -angles
    # Entries of order 1 from two closed forms: rounding ~1e-15.
    torch.testing.assert_close(_plane_rotations(angles), torch.linalg.matrix_exp(generators), rtol=0, atol=1e-12)


@pytest.mark.parametrize("n_features", [2, 3, 4])
def test_the_stencil_maps_give_the_gradient_and_hessian_of_a_quadratic(n_features):
    from torchcgmm.kernels.curved_em import _search_constants

    constants = _search_constants(n_features, torch.float64, torch.device("cpu"), 1e-3)
    generator = torch.Generator().manual_seed(5)
    root = torch.randn(n_features, n_features, dtype=torch.float64, generator=generator)
    hessian = root @ root.T + torch.eye(n_features, dtype=torch.float64)
    gradient = torch.randn(n_features, dtype=torch.float64, generator=generator)
    points = constants.stencil
    values = 2.0 + points @ gradient + 0.5 * ((points @ hessian) * points).sum(dim=1)
    # Finite differences are exact on a quadratic up to rounding: ε |f| / h² ≈ 1e-9 in the Hessian.
    torch.testing.assert_close(values @ constants.gradient, gradient, rtol=0, atol=1e-8)
    torch.testing.assert_close((values @ constants.hessian).reshape(n_features, n_features), hessian, rtol=0, atol=1e-6)


def test_reduced_profile_is_infinite_where_the_frame_is_undefined():
    # A non-positive-definite compressed matrix (a NaN moment) scores inf, never a finite stand-in.
    frame = CurvedMoments(torch.zeros(1, 2, 3, dtype=torch.float64),
                          torch.stack([torch.eye(3), -torch.eye(3)]).double()[None],
                          torch.zeros(1, 2, 3, dtype=torch.float64), torch.ones(1, 2, dtype=torch.float64))
    frame = frame._replace(mean=frame.mean.clone())
    frame.mean[0, 0, 1] = float("nan")
    value = reduced_profile(frame, 1e-6).value
    assert value[0, 1] == math.inf and value[0, 0] == math.inf


def test_the_moment_m_step_returns_ordinary_tensors():
    # It runs on the host in NumPy; what it returns must take in-place updates and autograd as usual.
    X, Q = _bent()
    params = CurvedParameters(X.mean(0, keepdim=True), Q[None].clone(), torch.ones(1, 2, dtype=torch.float64),
                              torch.zeros(1, 2, dtype=torch.float64))
    new = moment_m_step(raw_moment_sums(X, torch.ones(len(X), 1, dtype=torch.float64)), params, reg_covar=1e-6).params
    for value in new:
        assert not value.is_inference()
        value.add_(0.0)


def _namespaced(value):
    return CurvedParameters(*(v.numpy() for v in value)) if isinstance(value, CurvedParameters) else value.numpy()


@pytest.mark.parametrize("n_features", [2, 3, 5])
def test_the_frame_search_gives_the_same_frames_in_numpy_and_in_torch(n_features):
    # One code path for both namespaces: NumPy on the host for moment sums, torch for passes.
    generator = torch.Generator().manual_seed(n_features)
    X = torch.randn(400, n_features, dtype=torch.float64, generator=generator) @ torch.diag(
        torch.linspace(1.0, 0.3, n_features, dtype=torch.float64))
    X[:, 1] += 0.5 * X[:, 0].square()
    resp = torch.softmax(torch.randn(400, 3, dtype=torch.float64, generator=generator), dim=1)
    raw = unpack_moments(raw_moment_sums(X, resp), n_features)
    centers, rotations = _random_frames(3, n_features, generator)
    params = CurvedParameters(0.3 * centers, rotations, torch.rand(3, n_features, dtype=torch.float64, generator=generator)
                              + 0.1, torch.zeros(3, n_features, dtype=torch.float64))
    on_torch = search_frames(MomentFrameStatistics(raw), params, reg_covar=1e-6, newton_steps=2)
    with np.errstate(all="ignore"):
        on_numpy = search_frames(MomentFrameStatistics(type(raw)(*(v.numpy() for v in raw))), _namespaced(params),
                                 reg_covar=1e-6, newton_steps=2)
    assert isinstance(on_numpy[0], np.ndarray) and isinstance(on_torch[0], torch.Tensor)
    # The two namespaces round differently (1e-16 of values of order 1); the Newton step divides
    # stencil differences by h² = 1e-6, so the frames may differ by about 1e-10.
    for a, b in zip((*on_torch[:2], *on_torch[2]), (*on_numpy[:2], *on_numpy[2])):
        np.testing.assert_allclose(a.numpy(), b, rtol=1e-7, atol=1e-8)


def test_the_moment_m_step_keeps_the_parameters_dtype():
    X, Q = _bent()
    params = CurvedParameters(X.mean(0, keepdim=True), Q[None].clone(), torch.ones(1, 2, dtype=torch.float64),
                              torch.zeros(1, 2, dtype=torch.float64))
    single = CurvedParameters(*(value.float() for value in params))
    sums = raw_moment_sums(X, torch.ones(len(X), 1, dtype=torch.float64))
    new, new_single = moment_m_step(sums, params, reg_covar=1e-6).params, moment_m_step(sums, single, reg_covar=1e-6).params
    assert all(value.dtype == torch.float32 for value in new_single)
    for a, b in zip(new, new_single):
        torch.testing.assert_close(b.double(), a, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_the_log_determinant_and_definiteness_match_cholesky(n):
    from torchcgmm.kernels.curved_em import _log_det_positive_definite

    generator = torch.Generator().manual_seed(n)
    A = torch.randn(40, n, n, dtype=torch.float64, generator=generator)
    matrices = A @ A.mT + 0.1 * torch.eye(n, dtype=torch.float64)
    matrices[:10] -= 3.0 * torch.eye(n, dtype=torch.float64)  # some indefinite
    matrices[10, 0, 0] = float("nan")
    factor, info = torch.linalg.cholesky_ex(matrices)
    for xp_matrices in (matrices, matrices.numpy()):
        with np.errstate(all="ignore"):
            log_det, positive = _log_det_positive_definite(xp_matrices)
        log_det, positive = torch.as_tensor(log_det), torch.as_tensor(positive)
        torch.testing.assert_close(positive, (info == 0) & torch.isfinite(matrices).flatten(1).all(1))
        torch.testing.assert_close(log_det[positive], 2 * torch.diagonal(factor, dim1=-2, dim2=-1).log().sum(-1)[positive])


@pytest.mark.parametrize("n_features, n_components", [(3, 6), (5, 6), (10, 16)])
def test_the_moment_m_step_gives_the_same_parameters_on_the_host_and_in_torch(n_features, n_components):
    # Including the signs of axes 2..d, which follow the current frame's (or, where the ranks
    # changed, the largest entry) rather than either eigen-solver's convention.
    generator = torch.Generator().manual_seed(n_features)
    X = torch.randn(3000, n_features, dtype=torch.float64, generator=generator)
    resp = torch.softmax(torch.randn(3000, n_components, dtype=torch.float64, generator=generator), dim=1)
    centers, rotations = _random_frames(n_components, n_features, generator)
    params = CurvedParameters(0.3 * centers, rotations, torch.ones(n_components, n_features, dtype=torch.float64),
                              torch.zeros(n_components, n_features, dtype=torch.float64))
    sums = raw_moment_sums(X, resp)
    on_host = moment_m_step(sums, params, reg_covar=1e-6, host_search=True).params
    in_torch = moment_m_step(sums, params, reg_covar=1e-6, host_search=False).params
    # Stencil differences over h² = 1e-6 turn rounding (1e-16) into about 1e-10.
    for a, b in zip(on_host, in_torch):
        torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("n_rows", [1, 5])
def test_raw_moment_sums_of_a_few_ndarray_rows_are_torch_s(n_rows):
    # partial_fit's one-sample batches join the kept sums in NumPy: the packed monomials are the
    # same products, so one row's sums (products only) are torch's bits. Over several rows the
    # (C, n) × (n, K) product sums n terms in its BLAS's order: equal here, but another BLAS may
    # add the 5 terms (up to 210, sums up to 160) in another order or fused, about 1.2e-13 apart
    # at most; atol 1e-10 leaves 800x.
    generator = torch.Generator().manual_seed(3)
    Y = 2.0 * torch.randn(n_rows, 6, dtype=torch.float64, generator=generator)
    resp = torch.rand(n_rows, 4, dtype=torch.float64, generator=generator)
    host = raw_moment_sums(Y.numpy(), resp.numpy())
    assert isinstance(host, torch.Tensor) and host.dtype == torch.float64
    if n_rows == 1:
        assert torch.equal(host, raw_moment_sums(Y, resp))
    else:
        torch.testing.assert_close(host, raw_moment_sums(Y, resp), rtol=1e-12, atol=1e-10)
