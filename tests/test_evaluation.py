"""The timing helpers the benchmarks report (``torchcgmm.evaluation``)."""

import numpy as np

import torchcgmm.evaluation as evaluation
from torchcgmm import CurvedGaussianMixture, GaussianMixture


def test_side_by_side_timing_interleaves_the_estimators_in_every_round(monkeypatch):
    X = np.random.default_rng(0).normal(size=(300, 2))
    order = []
    real_fit = GaussianMixture.fit

    def logged_fit(self, X, y=None, sample_weight=None):
        order.append((self.n_components, self.max_iter))
        return real_fit(self, X, y, sample_weight)

    monkeypatch.setattr(GaussianMixture, "fit", logged_fit)
    seconds = evaluation.seconds_per_em_iterations(
        {"two": GaussianMixture(2, random_state=0), "three": GaussianMixture(3, random_state=0)}, X,
        short=2, long=4, repeats=2)
    # One 1-iteration fit each, then per round each estimator's short and long fits in turn.
    assert order == [(2, 1), (3, 1)] + [(2, 2), (2, 4), (3, 2), (3, 4)] * 2
    assert set(seconds) == {"two", "three"} and all(np.isfinite(v) and v > 0 for v in seconds.values())


def test_the_single_estimator_timing_is_the_side_by_side_one():
    X = np.random.default_rng(1).normal(size=(400, 2))
    seconds = evaluation.seconds_per_em_iteration(CurvedGaussianMixture(2, random_state=0), X, short=1, long=3,
                                                  repeats=1)
    assert np.isfinite(seconds) and seconds > 0
