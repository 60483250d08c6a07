"""Regression from mixtures as scikit-learn estimators: CGMR, GMR and the GMM-GPR baseline.

``fit(X)`` fits a clone of ``mixture`` on the joint data ``X (N, d)`` (or on aligned
demonstrations: a list of ``(T_i, d)`` arrays or an ``(n, T, d)`` array, which are stacked), or
uses the mixture as is with ``prefit=True``. ``predict(T)`` maps ``T (n, len(input_dims))`` to
``(n, d - len(input_dims))``; ``transform`` is ``predict``; ``score(X)`` is the R² of the
outputs predicted from the inputs of joint data (or of ``(T, S)`` when ``y`` is given).
"""

from ._regressors import CGMR, GMMGPR, GMR, stack_demonstrations

__all__ = ["CGMR", "GMR", "GMMGPR", "stack_demonstrations"]
