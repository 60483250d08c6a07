"""A pytest plugin that runs scikit-learn's own mixture tests against torchcgmm.GaussianMixture.

Used by tests/mixture/test_sklearn_suite.py: ``python -m pytest -p tests.sklearn_swap <the installed
sklearn/mixture/tests/test_*.py>``. Before the test files are imported it rebinds
``sklearn.mixture.GaussianMixture`` to torchcgmm's class, so their ``from sklearn.mixture import
GaussianMixture`` gets ours; their code is scikit-learn's, unchanged.
"""

import sklearn.mixture

import torchcgmm


def pytest_configure(config):
    sklearn.mixture.GaussianMixture = torchcgmm.GaussianMixture
