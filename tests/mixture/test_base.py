"""The shared fit loop: best iterate, stall detection, ConvergenceWarning, n_init."""

import math

import numpy as np
import pytest
import torch
from sklearn.exceptions import ConvergenceWarning

from torchcgmm.mixture import BaseMixture


class ScriptedMixture(BaseMixture):
    """One fixed Gaussian whose mean follows a script, so the log-likelihood sequence is known."""

    _parameter_names = ("weights_", "means_")
    _parameter_constraints = {**BaseMixture._parameter_constraints}

    def __init__(self, n_components=1, *, offsets=(0.0,), n_iter_no_change=None, tol=1e-3, reg_covar=1e-6,
                 max_iter=100, n_init=1, init_params="kmeans", random_state=None, warm_start=False,
                 device=None, dtype=None):
        self.n_components = n_components
        self.offsets = offsets
        self.n_iter_no_change = n_iter_no_change
        self.tol, self.reg_covar, self.max_iter, self.n_init = tol, reg_covar, max_iter, n_init
        self.init_params, self.random_state, self.warm_start = init_params, random_state, warm_start
        self.device, self.dtype = device, dtype

    def _initialize(self, data, generator):
        self.weights_ = torch.ones(1, dtype=data.X.dtype)
        self.means_ = torch.full((1, data.X.shape[1]), self.offsets[0], dtype=data.X.dtype)
        self._step = 0

    def _reference_shift(self):
        return self.means_[0]

    def _use_features(self, n_features):
        return False

    def _estimate_weighted_log_prob(self, X, features=None, shift=None):
        return -0.5 * (X - self.means_).square().sum(dim=1, keepdim=True)

    def _m_step(self, data, resp, state):
        self._step += 1
        self.means_ = torch.full_like(self.means_, self.offsets[self._step % len(self.offsets)])

    def _n_parameters(self):
        return 1

    def _sample_components(self, labels, generator):
        return self.means_[labels]


X = np.zeros((10, 1))  # a constant feature: the scripted log-likelihood is -½ mean²
pytestmark = pytest.mark.filterwarnings("ignore:Feature.*zero variance:UserWarning")


def test_a_limit_cycle_stops_with_a_warning_and_returns_the_best_iterate():
    # The mean cycles through offsets; the best (offset 0) is the initial parameters.
    model = ScriptedMixture(offsets=(0.0, 1.0, 2.0, 1.0), n_iter_no_change=6, tol=1e-6)
    with pytest.warns(ConvergenceWarning, match="limit cycle or a stall"):
        model.fit(X)
    assert not model.converged_
    assert model.n_iter_ == 7  # six iterations without improvement after the first
    assert model.best_iter_ == 0
    assert model.means_.item() == 0.0
    assert model.lower_bound_ == pytest.approx(0.0)
    assert model.lower_bound_ == max(model.lower_bounds_)


def test_non_convergence_warns_and_names_the_fix():
    model = ScriptedMixture(offsets=(3.0, 2.0, 1.0, 0.5, 0.25, 0.125), max_iter=3)
    with pytest.warns(ConvergenceWarning, match="did not converge in max_iter=3.*Increase max_iter"):
        model.fit(X)
    assert not model.converged_ and model.n_iter_ == 3
    assert model.best_iter_ == 3  # the final parameters are the best and are kept


def test_convergence_when_the_change_is_below_tol():
    model = ScriptedMixture(offsets=(1.0, 0.0, 0.0, 0.0)).fit(X)
    assert model.converged_ and model.lower_bound_ == pytest.approx(0.0)
    assert not math.isnan(model.lower_bound_)


def test_max_iter_zero_returns_the_initialisation_without_warning(recwarn):
    model = ScriptedMixture(offsets=(2.0,), max_iter=0).fit(X)
    assert model.lower_bounds_ == [] and model.n_iter_ == 0
    assert model.lower_bound_ == pytest.approx(-2.0)
    assert not any(issubclass(w.category, ConvergenceWarning) for w in recwarn)


def test_select_n_components_finds_the_number_of_clusters():
    from torchcgmm.mixture import GaussianMixture, select_n_components

    rng = np.random.default_rng(0)
    X = np.concatenate([rng.normal(loc=center, scale=0.3, size=(150, 2)) for center in ((0, 0), (5, 0), (0, 5))])
    selection = select_n_components(GaussianMixture(random_state=0), X, range(1, 7))
    assert selection.n_components == 3 == selection.model.n_components
    assert selection.bic[3] == min(selection.bic.values()) == pytest.approx(selection.model.bic(X))
    with pytest.raises(ValueError, match=r"n_components_range must hold sizes ≥ 1; got \[0, 1\]"):
        select_n_components(GaussianMixture(), X, [0, 1])


def test_small_fits_run_on_one_intra_op_thread_and_restore_the_setting(monkeypatch):
    import torchcgmm._threads as threads
    from torchcgmm.mixture import GaussianMixture

    seen = []
    original = GaussianMixture._m_step_from_moments

    def spy(self, *args, **kwargs):
        seen.append(torch.get_num_threads())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(GaussianMixture, "_m_step_from_moments", spy)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        X = np.random.default_rng(0).normal(size=(200, 2))
        GaussianMixture(2, random_state=0, max_iter=3).fit(X)
        assert seen and set(seen) == {1} and torch.get_num_threads() == 2
        seen.clear()
        monkeypatch.setattr(threads, "SMALL_WORK", 0)  # everything counts as large: the pool is kept
        GaussianMixture(2, random_state=0, max_iter=3).fit(X)
        assert set(seen) == {2}
    finally:
        torch.set_num_threads(before)
    assert threads.fit_work([[0.0, 1.0]], 3) is None and threads.fit_work(X, 3) == 200 * 5 * 3


def test_a_mixture_without_any_m_step_names_what_it_must_define():
    class Incomplete(ScriptedMixture):
        _m_step = BaseMixture._m_step  # neither its own _e_step nor an _m_step

    with pytest.raises(NotImplementedError, match="Incomplete defines neither _e_step nor _m_step"):
        Incomplete(max_iter=2).fit(X)
