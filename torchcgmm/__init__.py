"""torchcgmm: Curved Gaussian Mixture Models in PyTorch for learning robot skills from demonstrations.

Public names live here (listed in docs/api.md); the math is in :mod:`torchcgmm.kernels`.
"""

from ._arrays import tensor_attributes
from .evaluation import relative_log_likelihood
from .io import load, save
from .mixture import CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture
from .regression import CGMR, GMMGPR, GMR

__version__ = "0.1.0"

__all__ = [
    "CGMR",
    "CurvedGaussianMixture",
    "FuzzyGaussianMixture",
    "GaussianMixture",
    "GMMGPR",
    "GMR",
    "load",
    "relative_log_likelihood",
    "save",
    "tensor_attributes",
    "__version__",
]
