"""Model comparison and timing helpers used by the recipes (no Hydra, no printing)."""

from __future__ import annotations

import contextlib
import logging
import time
import warnings
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning

logger = logging.getLogger(__name__)


@dataclass
class FitReport:
    """What one fitted mixture scored on its data."""

    model: str
    n_components: int
    bic: float
    aic: float
    mean_log_likelihood: float
    n_iter: int
    converged: bool
    seconds: float

    def as_dict(self) -> dict:
        return asdict(self)


def compare_mixtures(X, models: dict) -> list[FitReport]:
    """Fit every model on ``X`` and report BIC, AIC and mean log-likelihood.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_features)
    models : dict of str to estimator
        Unfitted mixtures; each is cloned before fitting.

    Returns
    -------
    list of FitReport
        In the order of ``models``.
    """
    reports = []
    for name, model in models.items():
        estimator = clone(model)
        start = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            estimator.fit(X)
        seconds = time.perf_counter() - start
        for warning in caught:
            logger.warning("%s: %s", name, warning.message)
        reports.append(
            FitReport(
                model=name,
                n_components=int(estimator.n_components),
                bic=float(estimator.bic(X)),
                aic=float(estimator.aic(X)),
                mean_log_likelihood=float(estimator.score(X)),
                n_iter=int(estimator.n_iter_),
                converged=bool(estimator.converged_),
                seconds=seconds,
            )
        )
        logger.info("%s: BIC %.1f, mean log-likelihood %.4f", name, reports[-1].bic, reports[-1].mean_log_likelihood)
    return reports


def relative_log_likelihood(model, history_model, full_model, X) -> float:
    """The relative log-likelihood increase RL of thesis Eq. 5.11.

    ``RL = (L(Θ_j | X) - L(Θ_his | X)) / (L(Θ_all | X) - L(Θ_his | X))``: 0 for the model fitted on
    the history alone, 1 for the model fitted on all the data in batch; ``model`` is the
    incrementally updated one. On the history itself the denominator is usually negative (the
    history model fits its own data best), so RL(X_his) > 0 then means the update lost likelihood
    on the history; the formula is returned as the thesis defines it.

    Parameters
    ----------
    model, history_model, full_model : fitted mixtures
    X : array-like of shape (n_samples, n_features)

    Returns
    -------
    float
        NaN when the denominator is zero.
    """
    history = history_model.score(X)
    gain = full_model.score(X) - history
    if gain == 0:
        return float("nan")
    return (model.score(X) - history) / gain


def seconds_per_em_iteration(estimator, X, short: int = 2, long: int = 7, repeats: int = 3) -> float:
    """Wall time of one EM iteration, measured as a difference of warm-started fits.

    Fits ``short`` and ``long`` iterations from the same parameters (``warm_start=True``,
    ``tol=0``) and divides the difference of the best-of-``repeats`` times by ``long - short``,
    so that validation, feature construction and initialisation cancel out (if the difference
    is not positive, the long fit's mean time per iteration is returned); a CGMM's split-and-merge
    moves are switched off (``split_merge=0``), as they would follow each timed fit. Works for
    torchcgmm's and scikit-learn's mixtures alike. :func:`paired_seconds_per_em_iteration`
    times several estimators this way, their fits interleaved.

    Parameters
    ----------
    estimator : mixture estimator (unfitted)
    X : array-like of shape (n_samples, n_features)
    short, long : int
        Iteration counts of the two timed fits.
    repeats : int

    Returns
    -------
    float
        Seconds per iteration.
    """
    return paired_seconds_per_em_iteration({"estimator": estimator}, X, short, long, repeats)["estimator"]


def paired_seconds_per_em_iteration(estimators: dict, X, short: int = 2, long: int = 7, repeats: int = 3,
                                    contexts: dict | None = None) -> dict:
    """:func:`seconds_per_em_iteration` of several estimators, their timed fits interleaved.

    Each repeat times every estimator's ``short`` fit, then every estimator's ``long`` fit, so a
    slow phase of a shared machine falls on all of them alike and their ratios come side by side.
    Pair estimators of one library: after scikit-learn's fits NumPy's BLAS threads keep spinning,
    and slow a torch fit that follows (docs/performance.md, "How the table measures").

    Parameters
    ----------
    estimators : dict of str to mixture estimator (unfitted)
    X : array-like of shape (n_samples, n_features)
    short, long, repeats : int
        As :func:`seconds_per_em_iteration`.
    contexts : dict of str to callable, optional
        A context-manager factory per name, entered around each of that estimator's fits (e.g.
        a different class setting); the others run without one.

    Returns
    -------
    dict of str to float
        Seconds per iteration, by the names of ``estimators``.
    """
    contexts = contexts or {}
    models, snapshots = {}, {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for name, estimator in estimators.items():
            with contexts.get(name, contextlib.nullcontext)():
                model = clone(estimator).set_params(max_iter=1, tol=0.0)
                if "split_merge" in model.get_params():  # EM iterations only: no moves after each timed fit
                    model.set_params(split_merge=0)
                model.fit(X)
            snapshots[name] = {k: v for k, v in vars(model).items() if k.endswith("_")}
            models[name] = model.set_params(warm_start=True)
        best = {(name, n_iter): np.inf for name in estimators for n_iter in (short, long)}
        for _ in range(repeats):
            for n_iter in (short, long):
                for name, model in models.items():
                    for key, value in snapshots[name].items():
                        setattr(model, key, value.clone() if hasattr(value, "clone") else value)
                    model.set_params(max_iter=n_iter)
                    with contexts.get(name, contextlib.nullcontext)():
                        start = time.perf_counter()
                        model.fit(X)
                        elapsed = time.perf_counter() - start
                    best[name, n_iter] = min(best[name, n_iter], elapsed)
    seconds = {}
    for name in estimators:
        difference = (best[name, long] - best[name, short]) / (long - short)
        # Below the timer's resolution the difference can vanish: fall back to the plain mean.
        seconds[name] = difference if difference > 0 else best[name, long] / long
    return seconds


class WholeFit(NamedTuple):
    """Best-of-repeats wall time of a whole ``fit`` (:func:`seconds_per_fit`)."""

    seconds: float
    n_iter: int
    mean_log_likelihood: float
    bic: float


def seconds_per_fit(estimator, X, repeats: int = 3) -> WholeFit:
    """Wall time of a whole ``fit`` from scratch, initialisation included (best of ``repeats``).

    Each repeat fits a fresh clone of ``estimator`` on ``X``; ``n_iter`` and the mean
    log-likelihood per sample (``score``) and ``bic`` are those of the last fit, so a faster fit that
    stops elsewhere shows it. Works for torchcgmm's and scikit-learn's mixtures alike.

    Parameters
    ----------
    estimator : mixture estimator (unfitted)
    X : array-like of shape (n_samples, n_features)
    repeats : int

    Returns
    -------
    WholeFit
    """
    best, model = np.inf, None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for _ in range(repeats):
            model = clone(estimator)
            start = time.perf_counter()
            model.fit(X)
            best = min(best, time.perf_counter() - start)
    return WholeFit(best, int(model.n_iter_), float(model.score(X)), float(model.bic(X)))


def em_flops_per_iteration(n_samples: int, n_features: int, n_components: int) -> float:
    """Floating-point operations of one full-covariance EM iteration on the quadratic features.

    E-step: one ``(N, d + d(d+1)/2) × (d + d(d+1)/2, K)`` GEMM; M-step: its transpose-shaped
    twin; each is ``2 N K (d + d(d+1)/2)`` flops. Elementwise work (``exp``, the softmax) is
    ``O(N K)`` and excluded.
    """
    width = n_features + n_features * (n_features + 1) // 2
    return 2 * (2.0 * n_samples * n_components * width)
