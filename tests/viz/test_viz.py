"""Rerun logger: component curves, estimator hooks, the file read back with RrdReader."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("rerun")

from torchcgmm import CurvedGaussianMixture, GaussianMixture, load, save  # noqa: E402
from torchcgmm.kernels import curved_map  # noqa: E402
from torchcgmm.viz import RerunLogger, component_curves, read_rrd_entities, skill_entity  # noqa: E402


def test_gaussian_outlines_lie_on_the_two_sigma_ellipse(blobs):
    X = blobs
    model = GaussianMixture(3, random_state=0).fit(X)
    axes, outlines = component_curves(model, n_points=16)
    assert axes.shape == (3, 16, 3) and outlines.shape == (3, 16, 3)
    precisions = np.linalg.inv(np.asarray(model.covariances_))
    centred = outlines - np.asarray(model.means_)[:, None]
    mahalanobis = np.einsum("kni,kij,knj->kn", centred, precisions, centred)
    np.testing.assert_allclose(mahalanobis, 4.0, rtol=1e-8)


def test_curves_of_an_unfitted_mixture_or_of_fewer_than_two_points_are_refused(bent):
    from sklearn.exceptions import NotFittedError

    with pytest.raises(NotFittedError, match="CurvedGaussianMixture instance is not fitted yet"):
        component_curves(CurvedGaussianMixture(3))  # AttributeError on covariances_ before
    with pytest.raises(ValueError, match="n_points must be an int >= 2; got 1"):
        component_curves(GaussianMixture(2, random_state=0).fit(bent[0]), n_points=1)


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
def test_curved_axis_is_the_preimage_of_the_principal_coordinate(bent):
    X, _ = bent
    model = CurvedGaussianMixture(3, random_state=0).fit(X)
    axes, _ = component_curves(model, n_points=9)
    z = curved_map(torch.as_tensor(axes.reshape(-1, 2)), model.centers_, model.rotations_, model.curvatures_)
    z = z.reshape(3, 9, 3, 2)[torch.arange(3), :, torch.arange(3)]  # each curve in its own component
    assert torch.allclose(z[..., 1], torch.zeros_like(z[..., 1]), atol=1e-9)
    assert model.curvatures_[:, 1].abs().max() > 0.01  # the curves really bend


def test_a_standardised_model_s_curves_are_drawn_in_the_data_s_units(bent):
    X, _ = bent
    scale = np.array([100.0, 1.0])
    standardised = CurvedGaussianMixture(3, random_state=0, standardize=True).fit(X * scale)
    mean, spread = np.asarray(standardised.feature_mean_), np.asarray(standardised.feature_scale_)
    inner = CurvedGaussianMixture(3, random_state=0).fit((X * scale - mean) / spread)
    axes, outlines = component_curves(standardised, n_points=9)
    inner_axes, inner_outlines = component_curves(inner, n_points=9)
    np.testing.assert_allclose(axes, inner_axes * spread + mean, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(outlines, inner_outlines * spread + mean, rtol=1e-8, atol=1e-8)


def test_estimator_hooks_write_em_and_incremental_timelines(tmp_path, bent):
    X, _ = bent
    logger = RerunLogger(tmp_path / "fit.rrd")
    model = CurvedGaussianMixture(3, random_state=0, max_iter=15, logger=logger.for_skill("demo")).fit(X[:600])
    model.partial_fit(X[600:700])
    model.partial_fit(X[700:])
    logger.close()
    counts = read_rrd_entities(tmp_path / "fit.rrd")
    # The paths of the table in torchcgmm.viz: one skill's root, the stage below it.
    assert skill_entity("demo", "em/log_likelihood") == "skills/demo/em/log_likelihood"
    assert counts["/skills/demo/em/log_likelihood"] == len(model.lower_bounds_)
    assert counts["/" + skill_entity("demo", "incremental", "log_likelihood")] == 2
    # The logger is not part of the saved model, and a model without one logs nothing.
    save(model, tmp_path / "model.tcgmm")
    assert load(tmp_path / "model.tcgmm").logger is None


def test_logger_is_shared_by_clone(tmp_path):
    from sklearn.base import clone

    logger = RerunLogger(tmp_path / "a.rrd")
    assert clone(GaussianMixture(2, logger=logger)).logger is logger
    logger.close()


def test_a_logger_without_hooks_is_rejected(blobs):
    X = blobs
    with pytest.raises(ValueError, match="The 'logger' parameter of GaussianMixture must be None or an object with "
                                         "log_em_iteration"):
        GaussianMixture(2, logger="rerun").fit(X)


def test_viewer_mode_without_a_display_keeps_the_file(tmp_path, monkeypatch, caplog):
    import rerun as rr

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with caplog.at_level("WARNING"):
        logger = RerunLogger(tmp_path / "viewer.rrd", spawn=True)
    assert "No display for a Rerun viewer" in caplog.text
    logger.log("points", rr.Points3D([[0.0, 0.0, 0.0]]))
    logger.close()
    assert read_rrd_entities(tmp_path / "viewer.rrd")["/points"] == 1
