"""Model size by the Bayesian information criterion (thesis Ch. 4: BIC chooses K)."""

from __future__ import annotations

import math
from typing import NamedTuple

from sklearn.base import clone


class SizeSelection(NamedTuple):
    """What :func:`select_n_components` found.

    Attributes
    ----------
    model : fitted mixture
        The candidate with the lowest BIC.
    n_components : int
    bic : dict of int to float
        BIC of every candidate size (``inf`` where the fit failed).
    """

    model: object
    n_components: int
    bic: dict


def select_n_components(mixture, X, n_components_range) -> SizeSelection:
    """Fit ``mixture`` once per candidate ``n_components`` and keep the one with the lowest BIC.

    ``BIC = −2 log L + p log N`` (``mixture.bic``), with ``p`` the free parameters of the model:
    for the CGMM each component's centre, frame, variances and curvatures.

    Parameters
    ----------
    mixture : unfitted mixture estimator
        Cloned for every candidate (its other parameters are kept).
    X : array-like of shape (N, d)
    n_components_range : sequence of int
        Candidate sizes, e.g. ``range(2, 11)``.

    Returns
    -------
    SizeSelection

    Raises
    ------
    ValueError
        If the range is empty or holds a size below 1, or no candidate could be fitted.
    """
    candidates = sorted({int(k) for k in n_components_range})
    if not candidates or candidates[0] < 1:
        raise ValueError(f"n_components_range must hold sizes ≥ 1; got {list(n_components_range)!r}.")
    best, best_bic, table, errors = None, math.inf, {}, []
    for n_components in candidates:
        model = clone(mixture).set_params(n_components=n_components)
        try:
            model.fit(X)
            bic = float(model.bic(X))
        except ValueError as exc:  # too few samples for this size, degenerate data, …
            errors.append(f"n_components={n_components}: {exc}")
            table[n_components] = math.inf
            continue
        table[n_components] = bic
        if bic < best_bic:
            best, best_bic = model, bic
    if best is None:
        raise ValueError("No candidate size could be fitted: " + "; ".join(errors))
    return SizeSelection(best, best.n_components, table)
