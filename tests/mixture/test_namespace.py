"""Fitted attributes follow the namespace of fit's input (scikit-learn's array-API convention):
NumPy in, NumPy attributes; tensors in, tensors (torchcgmm/_arrays.py)."""

import numpy as np
import pytest
import torch

import torchcgmm
from torchcgmm import CGMR, GMR, CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture

ESTIMATORS = [CurvedGaussianMixture, GaussianMixture, FuzzyGaussianMixture]


def _fitted_names(model):
    names = [n for n in model._parameter_names + model._statistic_names if n in vars(model)]
    assert len(names) >= 4
    return names


@pytest.mark.parametrize("cls", ESTIMATORS)
def test_numpy_in_numpy_attributes_and_tensors_in_tensors(cls, bent):
    X, _ = bent
    numpy_model = cls(3, random_state=0, max_iter=10).fit(X)
    tensor_model = cls(3, random_state=0, max_iter=10).fit(torch.tensor(X))
    for name in _fitted_names(numpy_model):
        assert isinstance(getattr(numpy_model, name), np.ndarray), name
        assert isinstance(getattr(tensor_model, name), torch.Tensor), name
        np.testing.assert_array_equal(getattr(numpy_model, name), getattr(tensor_model, name).numpy())
    list_model = cls(3, random_state=0, max_iter=10).fit(X.tolist())
    assert isinstance(list_model.weights_, np.ndarray)
    # partial_fit and sample keep the namespace; inside tensor_attributes everything is a tensor.
    numpy_model.partial_fit(X[:20])
    assert isinstance(numpy_model.weights_, np.ndarray)
    assert isinstance(numpy_model.sample(5)[0], np.ndarray)
    with torchcgmm.tensor_attributes():
        assert isinstance(numpy_model.weights_, torch.Tensor)
    assert isinstance(numpy_model.weights_, np.ndarray)


def test_derived_attributes_follow_too(bent):
    X, _ = bent
    numpy_model = GaussianMixture(3, random_state=0).fit(X)
    assert isinstance(numpy_model.precisions_, np.ndarray) and numpy_model.precisions_.shape == (3, 2, 2)
    np.testing.assert_allclose(numpy_model.precisions_ @ numpy_model.covariances_, np.broadcast_to(np.eye(2), (3, 2, 2)),
                               atol=1e-9)
    assert isinstance(GaussianMixture(3, random_state=0).fit(torch.tensor(X)).precisions_, torch.Tensor)


def test_the_numpy_view_of_a_cpu_fit_copies_nothing(bent):
    X, _ = bent
    model = GaussianMixture(3, random_state=0).fit(X)
    assert model.means_.ctypes.data == vars(model)["means_"].data_ptr()


def test_a_numpy_array_assigned_to_an_attribute_is_used_as_a_tensor(bent):
    X, _ = bent
    model = GaussianMixture(2, random_state=0).fit(X)
    model.means_ = model.means_ + 1.0  # what scikit-learn users do to edit a fitted model
    assert isinstance(vars(model)["means_"], torch.Tensor) and vars(model)["means_"].dtype == torch.float64
    reference = GaussianMixture(2, random_state=0).fit(X)
    assert model.score(X) < reference.score(X)


def test_out_of_core_fits_follow_their_chunks(bent):
    X, _ = bent
    numpy_chunks = GaussianMixture(3, random_state=0).fit([X[:400], X[400:]])
    tensor_chunks = GaussianMixture(3, random_state=0).fit([torch.tensor(X[:400]), torch.tensor(X[400:])])
    assert isinstance(numpy_chunks.means_, np.ndarray) and isinstance(tensor_chunks.means_, torch.Tensor)


@pytest.mark.parametrize("cls", ESTIMATORS)
def test_a_saved_model_keeps_its_namespace(cls, bent, tmp_path):
    X, _ = bent
    model = cls(3, random_state=0, max_iter=10).fit(X)
    loaded = torchcgmm.load(torchcgmm.save(model, tmp_path / "model.pt"))
    assert isinstance(loaded.weights_, np.ndarray)
    np.testing.assert_array_equal(loaded.weights_, model.weights_)


def test_regressors_on_numpy_fitted_mixtures(bent):
    X, _ = bent
    T = np.linspace(X[:, 0].min(), X[:, 0].max(), 7)[:, None]
    for regressor, mixture in ((CGMR, CurvedGaussianMixture), (GMR, GaussianMixture)):
        fitted = regressor(mixture(3, random_state=0)).fit(X)
        assert isinstance(fitted.mixture_.weights_, np.ndarray)
        prefit = regressor(fitted.mixture_, prefit=True, standardize=False).fit(X)
        prediction = prefit.predict(T)
        assert isinstance(prediction, np.ndarray) and prediction.shape == (7, 1) and np.isfinite(prediction).all()


def test_warnings_point_at_the_callers_line():
    X = np.random.default_rng(0).normal(size=(200, 3))
    X[:, 1] = 1.0  # a constant feature
    with pytest.warns(UserWarning, match="zero variance") as record:
        GaussianMixture(2, random_state=0).fit(X)
    assert record[0].filename == __file__


def test_a_regressors_own_arrays_follow_too(bent):
    X, _ = bent
    assert isinstance(GMR(GaussianMixture(2, random_state=0)).fit(X).location_, np.ndarray)
    assert isinstance(GMR(GaussianMixture(2, random_state=0)).fit(torch.tensor(X)).location_, torch.Tensor)


def test_an_assigned_array_takes_the_models_dtype_not_a_float64_statistics(bent):
    X, _ = bent
    model = CurvedGaussianMixture(2, random_state=0, dtype=torch.float32).fit(X)
    assert vars(model)["moment_sums_"].dtype == torch.float64  # kept in float64 whatever the model's dtype
    # Whatever order the attributes were set in (a loaded model may restore its statistics first).
    state = vars(model)
    items = dict(state)
    state.clear()
    state["moment_sums_"] = items.pop("moment_sums_")
    state.update(items)
    model.centers_ = np.asarray(model.centers_, dtype=np.float64)
    assert vars(model)["centers_"].dtype == torch.float32
    assert np.isfinite(model.score(X))
