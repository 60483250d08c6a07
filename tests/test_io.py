"""torchcgmm.save / torchcgmm.load: exact round trips, safe loading, clear errors."""

import os

import numpy as np
import pytest
import torch

import torchcgmm
from torchcgmm import CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture

pytestmark = pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")


@pytest.fixture
def data(bent):
    X, _ = bent
    return X[:600], X[600:], X


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
@pytest.mark.parametrize("Estimator", [CurvedGaussianMixture, GaussianMixture, FuzzyGaussianMixture])
def test_round_trip_predicts_and_continues_identically(tmp_path, data, Estimator):
    history, new, X = data
    model = Estimator(3, random_state=0, dtype="float64").fit(history)
    path = torchcgmm.save(model, tmp_path / "model.tcgmm")
    loaded = torchcgmm.load(path)
    assert type(loaded) is Estimator and loaded.get_params() == model.get_params()
    np.testing.assert_array_equal(loaded.predict(X), model.predict(X))
    np.testing.assert_array_equal(loaded.score_samples(X), model.score_samples(X))
    assert loaded.lower_bounds_ == model.lower_bounds_ and loaded.converged_ == model.converged_
    model.partial_fit(new)
    loaded.partial_fit(new)
    for name in model._parameter_names + model._statistic_names:
        assert torch.equal(getattr(loaded, name), getattr(model, name)), name


@pytest.mark.usefixtures("tensor_view")
def test_a_standardised_model_round_trips_its_units(tmp_path, data):
    history, new, X = data
    scale = np.array([100.0, 1.0])
    model = CurvedGaussianMixture(3, random_state=0, standardize=True).fit(history * scale)
    loaded = torchcgmm.load(torchcgmm.save(model, tmp_path / "model.tcgmm"))
    assert torch.equal(loaded.feature_scale_, model.feature_scale_) and not bool((model.feature_scale_ == 1).all())
    np.testing.assert_array_equal(loaded.score_samples(X * scale), model.score_samples(X * scale))
    np.testing.assert_array_equal(loaded.sample(50)[0], model.sample(50)[0])
    model.partial_fit(new * scale)
    loaded.partial_fit(new * scale)
    for name in model._parameter_names + model._statistic_names:
        assert torch.equal(getattr(loaded, name), getattr(model, name)), name


def test_a_dataframes_column_names_round_trip_and_files_without_them_load(tmp_path, data):
    import pandas as pd

    history, new, X = data
    model = CurvedGaussianMixture(3, random_state=0).fit(pd.DataFrame(history, columns=["x", "y"]))
    loaded = torchcgmm.load(torchcgmm.save(model, tmp_path / "model.tcgmm"))
    np.testing.assert_array_equal(loaded.feature_names_in_, ["x", "y"])
    assert loaded.feature_names_in_.dtype == object
    with pytest.raises(ValueError, match="The feature names should match those that were passed during fit"):
        loaded.score(pd.DataFrame(X, columns=["y", "x"]))
    # A model saved before the names were kept (no "feature_names" entry) loads without them.
    path = torchcgmm.save(model, tmp_path / "old.tcgmm")
    _rewrite(path, lambda payload: payload.pop("feature_names"))
    assert not hasattr(torchcgmm.load(path), "feature_names_in_")


def test_array_parameters_round_trip(tmp_path, data):
    history, _, _ = data
    means = np.array([[0.0, 0.0], [4.5, 1.0], [1.5, 4.5]])
    model = GaussianMixture(3, means_init=means, random_state=1).fit(history)
    loaded = torchcgmm.load(torchcgmm.save(model, tmp_path / "gmm.tcgmm"))
    np.testing.assert_array_equal(loaded.means_init, means)


def test_an_unfitted_estimator_round_trips_its_hyper_parameters(tmp_path):
    model = CurvedGaussianMixture(4, fuzziness=1.2, algorithm="em_opt")
    loaded = torchcgmm.load(torchcgmm.save(model, tmp_path / "m.tcgmm"))
    assert loaded.get_params() == model.get_params() and not hasattr(loaded, "weights_")


def test_a_file_that_is_not_a_model(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("hello")
    with pytest.raises(ValueError, match="is not a torchcgmm model file"):
        torchcgmm.load(path)


def test_truncated_and_corrupt_files_are_reported_and_left_untouched(tmp_path, data):
    model = CurvedGaussianMixture(3, random_state=0).fit(data[0])
    raw = torchcgmm.save(model, tmp_path / "m.tcgmm").read_bytes()
    truncated = tmp_path / "truncated.tcgmm"
    truncated.write_bytes(raw[:-100])
    with pytest.raises(ValueError, match="is truncated"):
        torchcgmm.load(truncated)
    assert truncated.read_bytes() == raw[:-100]
    corrupt = bytearray(raw)
    corrupt[-50] ^= 0xFF
    corrupt_path = tmp_path / "corrupt.tcgmm"
    corrupt_path.write_bytes(bytes(corrupt))
    with pytest.raises(ValueError, match="is corrupt: its checksum does not match"):
        torchcgmm.load(corrupt_path)
    assert corrupt_path.read_bytes() == bytes(corrupt)
    header_only = tmp_path / "header.tcgmm"
    header_only.write_bytes(raw[:20])
    with pytest.raises(ValueError, match="is truncated"):
        torchcgmm.load(header_only)


def test_a_failed_save_leaves_the_previous_file_in_place(tmp_path, data, request):
    model = CurvedGaussianMixture(3, random_state=0).fit(data[0])
    path = torchcgmm.save(model, tmp_path / "m.tcgmm")
    good = path.read_bytes()
    request.getfixturevalue("failing_rename")
    with pytest.raises(OSError, match="disk full"):
        torchcgmm.save(model, path)
    assert path.read_bytes() == good
    assert [p.name for p in tmp_path.iterdir()] == ["m.tcgmm"]


def test_unsaveable_parameters_and_foreign_objects_are_refused(tmp_path):
    with pytest.raises(ValueError, match="'random_state' parameter is a RandomState. Set it to an int"):
        torchcgmm.save(CurvedGaussianMixture(random_state=np.random.RandomState(0)), tmp_path / "m.tcgmm")
    from sklearn.mixture import GaussianMixture as SklearnGaussianMixture

    with pytest.raises(TypeError, match="stores torchcgmm estimators"):
        torchcgmm.save(SklearnGaussianMixture(), tmp_path / "m.tcgmm")


def _rewrite(path, change):
    """Load a saved model's payload, let ``change`` edit it, and write it back with a valid header."""
    import hashlib
    import io
    import struct

    from torchcgmm.io import _HEADER, MAGIC

    payload = torch.load(io.BytesIO(path.read_bytes()[_HEADER:]), weights_only=True)
    change(payload)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    path.write_bytes(MAGIC + hashlib.sha256(data).digest() + struct.pack("<Q", len(data)) + data)


@pytest.mark.parametrize("change, message", [
    (lambda p: p["tensors"]["means_"].fill_(float("nan")), r"means_ contains NaN or infinity"),
    (lambda p: p["tensors"].__setitem__("means_", torch.zeros(5, 2, dtype=torch.float64)),
     r"means_ has shape \(5, 2\); a model of 3 components needs it to start with that many rows"),
    (lambda p: p.__setitem__("class", "CurvedGaussianMixture"),
     r"does not hold the parameters of a CurvedGaussianMixture: .*'covariance_type'"),
    (lambda p: (p.__setitem__("class", "CurvedGaussianMixture"), p["params"].clear(), p["array_params"].clear()),
     r"holds tensors \[.*'means_'.*\] that a CurvedGaussianMixture does not have"),
    (lambda p: p["tensors"].pop("covariances_"), r"is a GaussianMixture without \['covariances_'\]"),
    (lambda p: p.__setitem__("feature_names", ["x"]), r"its feature names are not one string per feature"),
    (lambda p: p.__setitem__("feature_names", [0, 1]), r"its feature names are not one string per feature"),
])
def test_payloads_that_passed_the_checksum_but_are_not_a_usable_model(tmp_path, data, change, message):
    path = torchcgmm.save(GaussianMixture(3, random_state=0).fit(data[0]), tmp_path / "model.tcgmm")
    _rewrite(path, change)
    with pytest.raises(ValueError, match=message):
        torchcgmm.load(path)


def test_a_temporary_left_by_a_killed_save_is_removed_by_the_next_save(tmp_path, data):
    from torchcgmm._files import STALE_TEMPORARY_SECONDS

    stale = tmp_path / ".model.tcgmm.abc123.tmp"
    stale.write_bytes(b"half a model")
    old = os.path.getmtime(stale) - STALE_TEMPORARY_SECONDS - 1
    os.utime(stale, (old, old))
    fresh = tmp_path / ".model.tcgmm.def456.tmp"  # perhaps another save in progress: kept
    fresh.write_bytes(b"in progress")
    torchcgmm.save(GaussianMixture(2, random_state=0).fit(data[0]), tmp_path / "model.tcgmm")
    assert not stale.exists() and fresh.exists()
