"""The timing helpers the benchmark recipes report (torchcgmm.evaluation)."""

import contextlib
import math

import numpy as np
import pytest
from sklearn.mixture import GaussianMixture as SklearnGaussianMixture

from torchcgmm import CurvedGaussianMixture, GaussianMixture
from torchcgmm.evaluation import WholeFit, paired_seconds_per_em_iteration, seconds_per_em_iteration, seconds_per_fit


@pytest.fixture
def points():
    rng = np.random.default_rng(0)
    return np.concatenate([rng.normal(loc, 0.5, size=(200, 2)) for loc in (-3.0, 0.0, 3.0)])


@pytest.mark.parametrize("estimator", [GaussianMixture(3, random_state=0), CurvedGaussianMixture(3, random_state=0),
                                       SklearnGaussianMixture(3, random_state=0)])
def test_a_whole_fit_reports_the_fit_it_timed(points, estimator):
    timed = seconds_per_fit(estimator, points, repeats=2)
    direct = estimator.__class__(**estimator.get_params()).fit(points)
    assert isinstance(timed, WholeFit)
    assert timed.seconds > 0 and math.isfinite(timed.seconds)
    assert timed.n_iter == direct.n_iter_
    # The same estimator, seed and data in the same process: the same fit, so the same score.
    assert timed.mean_log_likelihood == pytest.approx(direct.score(points), rel=1e-9)
    assert not hasattr(estimator, "n_iter_")  # the estimator passed in stays unfitted


def test_one_em_iteration_is_timed_from_warm_started_fits(points):
    seconds = seconds_per_em_iteration(GaussianMixture(3, random_state=0), points, short=1, long=3, repeats=1)
    assert seconds > 0 and math.isfinite(seconds)


def test_paired_timings_interleave_the_estimators_and_enter_each_context_around_its_own_fits(points):
    entered = []

    @contextlib.contextmanager
    def recorded():
        entered.append(len(entered))
        yield

    estimators = {"gmm": GaussianMixture(3, random_state=0), "cgmm": CurvedGaussianMixture(3, random_state=0)}
    seconds = paired_seconds_per_em_iteration(estimators, points, short=1, long=3, repeats=2, contexts={"cgmm": recorded})
    assert set(seconds) == {"gmm", "cgmm"} and all(value > 0 and math.isfinite(value) for value in seconds.values())
    # The CGMM's first fit and its 2 repeats × (short, long) timed fits, and none of the GMM's.
    assert len(entered) == 1 + 2 * 2
    assert not any(hasattr(estimator, "n_iter_") for estimator in estimators.values())  # passed in unfitted, left so


def test_timed_em_iterations_make_no_split_merge_moves(points, monkeypatch):
    # The moves would follow every timed fit; only EM iterations are timed.
    from torchcgmm.mixture._base import BaseMixture

    evaluated = []
    original = BaseMixture._split_merge_move
    monkeypatch.setattr(BaseMixture, "_split_merge_move", lambda self, data: evaluated.append(1) or original(self, data))
    CurvedGaussianMixture(3, random_state=0, split_merge=2).fit(points)
    assert evaluated  # the moves are evaluated in a plain fit ...
    evaluated.clear()
    estimator = CurvedGaussianMixture(3, random_state=0, split_merge=2)
    seconds = seconds_per_em_iteration(estimator, points, short=1, long=3, repeats=1)
    assert seconds > 0 and not evaluated  # ... and not in the timed ones
    assert estimator.split_merge == 2  # the estimator passed in keeps its parameters
