"""Mixture estimators (scikit-learn API) on a shared base class that owns the fit loop."""

from ._base import BaseMixture
from ._chunked import ChunkSource
from ._curved_gaussian_mixture import CurvedGaussianMixture, MixedScaleWarning
from ._fuzzy_gaussian_mixture import FuzzyGaussianMixture
from ._gaussian_mixture import GaussianMixture
from ._selection import SizeSelection, select_n_components

__all__ = ["BaseMixture", "ChunkSource", "CurvedGaussianMixture", "FuzzyGaussianMixture", "GaussianMixture", "MixedScaleWarning",
           "SizeSelection", "select_n_components"]
