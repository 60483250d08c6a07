"""FGMM kernels against hand-computed values (docs/concepts.md, "The FGMM baseline")."""

import math

import pytest
import torch

from torchcgmm.kernels.fgmm import (
    curve_coordinates,
    fgmm_log_prob,
    fit_parabolas,
    parabola_arc_length,
    parabola_length_inverse,
    project_onto_parabola,
)

UNIT = (torch.tensor([[0.0, 1.0]], dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64))  # y2 = y1²


@pytest.mark.parametrize(
    "point, expected",
    [
        # 2z³ + (1 - 2·2) z = 0 → z ∈ {0, ±√1.5}; distances² 4 and 1.75: the nearest is ±√1.5.
        ((0.0, 2.0), math.sqrt(1.5)),
        # 2z³ + z - 1 = 0 has the single real root 0.589754...
        ((1.0, 0.0), 0.5897545123014),
        # A point on the curve projects onto itself.
        ((3.0, 9.0), 3.0),
        # 2z³ - z + 2 = 0: single real root -1.165373...
        ((-2.0, 1.0), -1.1653730430),
    ],
)
def test_projection_onto_the_unit_parabola(point, expected):
    y = torch.tensor([[point]], dtype=torch.float64)
    z = project_onto_parabola(y, *UNIT)[0, 0].item()
    if point[0] == 0.0:  # symmetric case: either of the two nearest roots is right
        z = abs(z)
    assert z == pytest.approx(expected, abs=1e-9)


def test_projection_on_a_shifted_parabola_in_3d():
    # y2 = 0.5 z² + 1, y3 = -z² : the point (1, 1.5, -1) lies on it at z = 1.
    c = torch.tensor([[0.0, 0.5, -1.0]], dtype=torch.float64)
    b = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)
    y = torch.tensor([[[1.0, 1.5, -1.0]]], dtype=torch.float64)
    assert project_onto_parabola(y, c, b)[0, 0].item() == pytest.approx(1.0, abs=1e-10)
    arc, distance = curve_coordinates(y, c, b)
    assert distance.item() == pytest.approx(0.0, abs=1e-9)


def test_arc_length_of_the_unit_parabola():
    # ∫₀¹ √(1 + 4t²) dt = ½ [√5 + asinh(2)/2] = 1.478942857...
    z = torch.tensor([[1.0, -1.0, 0.0]], dtype=torch.float64).T
    lengths = parabola_arc_length(z, UNIT[0])[:, 0]
    expected = 0.5 * (math.sqrt(5.0) + math.asinh(2.0) / 2.0)
    torch.testing.assert_close(lengths, torch.tensor([expected, -expected, 0.0], dtype=torch.float64))
    torch.testing.assert_close(parabola_length_inverse(lengths[:, None], UNIT[0])[:, 0], z[:, 0])


def test_flat_parabola_arc_length_is_the_coordinate():
    z = torch.linspace(-3, 3, 7, dtype=torch.float64)[:, None]
    torch.testing.assert_close(parabola_arc_length(z, torch.zeros(1, 2, dtype=torch.float64)), z)


def test_least_squares_parabola_recovers_exact_coefficients():
    t = torch.linspace(-2, 2, 41, dtype=torch.float64)
    y = torch.stack([t, 0.7 * t.square() - 0.3], dim=1)[:, None, :]
    c, b = fit_parabolas(y, torch.ones(41, 1, dtype=torch.float64))
    torch.testing.assert_close(c, torch.tensor([[0.0, 0.7]], dtype=torch.float64))
    torch.testing.assert_close(b, torch.tensor([[0.0, -0.3]], dtype=torch.float64))


def test_flat_components_are_gaussians_in_their_frame():
    X = torch.randn(20, 2, dtype=torch.float64)
    means = torch.zeros(1, 2, dtype=torch.float64)
    rotations = torch.eye(2, dtype=torch.float64)[None]
    variances = torch.tensor([[2.0, 0.5]], dtype=torch.float64)
    zeros = torch.zeros(1, 2, dtype=torch.float64)
    log_prob = fgmm_log_prob(X, means, rotations, variances, zeros, zeros, torch.tensor([False]))
    expected = torch.distributions.MultivariateNormal(means[0], torch.diag(variances[0])).log_prob(X)
    torch.testing.assert_close(log_prob[:, 0], expected)
