"""Posterior and fuzzy memberships (Eqs. 4.4, 4.17; docs/concepts.md, "Conventions")."""

import math

import pytest
import torch

from torchcgmm.kernels import log_fuzzy_memberships, log_posterior, memberships


@pytest.fixture
def weighted_log_prob():
    return torch.randn(200, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 30


def test_posterior_is_softmax_and_log_norm_is_logsumexp(weighted_log_prob):
    resp, log_norm = memberships(weighted_log_prob)
    torch.testing.assert_close(resp, torch.softmax(weighted_log_prob, dim=1))
    torch.testing.assert_close(log_norm, torch.logsumexp(weighted_log_prob, dim=1))


def test_fuzziness_two_equals_the_posterior(weighted_log_prob):
    fuzzy, _ = memberships(weighted_log_prob, fuzziness=2.0)
    posterior, _ = memberships(weighted_log_prob)
    torch.testing.assert_close(fuzzy, posterior, rtol=0, atol=1e-15)


def test_fuzzy_matches_the_thesis_formula_where_it_is_computable():
    # Eq. 4.17 with d²_ik = 1 / (π_k N_c): ψ_ik = 1 / Σ_j (d²_ik / d²_ij)^(1/(m-1)).
    ell = torch.randn(50, 4, dtype=torch.float64)
    m = 1.5
    d2 = 1.0 / ell.exp()
    expected = 1.0 / ((d2[:, :, None] / d2[:, None, :]) ** (1.0 / (m - 1))).sum(dim=2)
    torch.testing.assert_close(memberships(ell, m)[0], expected)


def test_fuzziness_close_to_one_is_finite_and_nearly_hard(weighted_log_prob):
    resp, log_norm = memberships(weighted_log_prob, fuzziness=1.01)
    assert bool(torch.isfinite(resp).all()) and bool(torch.isfinite(log_norm).all())
    torch.testing.assert_close(resp.sum(dim=1), torch.ones(200, dtype=torch.float64))
    assert bool((resp.max(dim=1).values > 0.999).all())


def test_large_fuzziness_tends_to_uniform(weighted_log_prob):
    resp, _ = memberships(weighted_log_prob / 30, fuzziness=1e6)
    torch.testing.assert_close(resp, torch.full_like(resp, 0.2), atol=1e-5, rtol=0)


def test_log_norm_does_not_depend_on_fuzziness(weighted_log_prob):
    _, a = memberships(weighted_log_prob, fuzziness=1.2)
    _, b = log_posterior(weighted_log_prob)
    torch.testing.assert_close(a, torch.logsumexp(weighted_log_prob, 1))
    torch.testing.assert_close(b, a)


def test_overwrite_reuses_memory_and_keeps_layout(weighted_log_prob):
    column_major = weighted_log_prob.T.contiguous().T
    resp, _ = memberships(column_major, overwrite=True)
    assert resp.data_ptr() == column_major.data_ptr()
    torch.testing.assert_close(resp, torch.softmax(weighted_log_prob, dim=1))


def test_invalid_fuzziness_raises():
    with pytest.raises(ValueError, match="fuzziness must be > 1"):
        log_fuzzy_memberships(torch.zeros(2, 2), 1.0)


@pytest.mark.parametrize("fuzziness", [None, 1.5])
def test_memberships_that_underflow_are_zero_and_the_rest_the_softmax(fuzziness):
    # Log-densities 650-800 nats below their row's largest: exp of such arguments is subnormal or
    # zero (and slow on the CPU); the memberships below e^-700 of the largest are exactly 0, the
    # others the softmax's (the same exp of arguments in the normal range). The gaps are integers
    # and 1/(m - 1) = 2, so both sides take exp of the same exact arguments: what differs between
    # machines is an exp implementation (a few ulps) and a sum of six terms. Measured: 2.0e-16
    # relative against torch.softmax, row sums within 2.2e-16 of 1, log norms equal; rtol 1e-14
    # and 2e-15 leave 50x and 9x. A log norm is 0.0486 in the first row, where one ulp of the sum
    # inside the log (2.2e-16 absolute) is 4.6e-15 relative: atol 1e-15 covers 4 such ulps.
    gaps = torch.tensor([0.0, -3.0, -650.0, -710.0, -745.0, -800.0], dtype=torch.float64)
    weighted_log_prob = torch.stack([gaps, gaps.flip(0) - 5.0])
    resp, log_norm = memberships(weighted_log_prob.clone(), fuzziness)
    scaled = weighted_log_prob / (1.0 if fuzziness is None else fuzziness - 1.0)
    reference = torch.softmax(scaled, dim=1)
    below = scaled - scaled.amax(dim=1, keepdim=True) < -700.0
    assert bool(below.any()) and bool((resp[below] == 0).all())
    torch.testing.assert_close(resp[~below], reference[~below], rtol=1e-14, atol=0)
    torch.testing.assert_close(resp.sum(dim=1), torch.ones(2, dtype=torch.float64), rtol=2e-15, atol=0)
    torch.testing.assert_close(log_norm, torch.logsumexp(weighted_log_prob, dim=1), rtol=1e-14, atol=1e-15)


def test_log_sum_exp_is_torch_s_and_keeps_its_infinities():
    from torchcgmm.kernels import log_sum_exp

    generator = torch.Generator().manual_seed(1)
    values = torch.cat([torch.randn(50, 6, dtype=torch.float64, generator=generator) * 3,
                        torch.rand(50, 6, dtype=torch.float64, generator=generator) * -900.0])
    values[7, 2] = -math.inf
    # Measured: equal to torch.logsumexp (0 difference; the terms left out are below 1e-300 of a
    # sum). Every |result| here is 0.61-404, so rtol 1e-14 allows at least 6e-15 absolute, against
    # another machine's exp and summation order moving log Σ by a few ulps (~5e-16).
    torch.testing.assert_close(log_sum_exp(values), torch.logsumexp(values, dim=1), rtol=1e-14, atol=0)
    torch.testing.assert_close(log_sum_exp(values.T, dim=0), torch.logsumexp(values, dim=1), rtol=1e-14, atol=0)
    special = torch.tensor([[-math.inf, -math.inf], [math.inf, 0.0], [math.nan, 0.0]], dtype=torch.float64)
    result = log_sum_exp(special)
    assert result[0] == -math.inf and result[1] == math.inf and math.isnan(result[2])


@pytest.mark.parametrize("fuzziness", [None, 1.5, 3.0])
def test_memberships_of_an_ndarray_are_the_tensor_s(weighted_log_prob, fuzziness):
    # partial_fit's one-sample batches take their memberships in NumPy on the host: the same
    # formulas on the same shifted values, so they differ from torch's only where the two
    # libraries' exp and log round differently: measured 4.1e-16 relative at most on memberships
    # (down to 1e-290) and 1.6e-16 on log densities (up to 85); rtol 1e-13 leaves 240x, a few ulps
    # of any libm. Terms that underflow are 0 in both, exactly.
    import numpy as np

    values = weighted_log_prob.clone()
    values[:20, 0] -= 2000.0  # far below its row: set to 0, not left subnormal
    resp, log_norm = memberships(values.numpy(), fuzziness)
    assert isinstance(resp, np.ndarray) and isinstance(log_norm, np.ndarray)
    oracle_resp, oracle_norm = memberships(values.clone(), fuzziness)
    np.testing.assert_allclose(resp, oracle_resp.numpy(), rtol=1e-13, atol=1e-300)
    # log densities near 0 (0.28 here) sum the row maximum and a log of order 1: atol 1e-12 covers
    # a few ulps of those terms (up to 85) on any libm.
    np.testing.assert_allclose(log_norm, oracle_norm.numpy(), rtol=1e-13, atol=1e-12)
    assert (resp[:20, 0] == 0).all() and (oracle_resp[:20, 0] == 0).all()


def test_memberships_of_an_ndarray_propagate_nan_silently_and_check_the_fuzziness():
    import warnings

    import numpy as np

    values = np.array([[0.0, np.nan, -1.0], [0.0, -1.0, -2.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from NumPy: NaN propagates, as in torch
        resp, log_norm = memberships(values, None)
    assert np.isnan(resp[0]).all() and np.isnan(log_norm[0]) and np.isfinite(resp[1]).all()
    with pytest.raises(ValueError, match=r"fuzziness must be > 1, got 1.0"):
        memberships(values, 1.0)
