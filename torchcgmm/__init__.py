"""torchcgmm: Curved Gaussian Mixture Models in PyTorch for learning robot skills from demonstrations.

Public names (SPEC §10) live here; the math is in :mod:`torchcgmm.kernels`.
"""

from .mixture import CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture

__version__ = "0.1.0"

__all__ = ["CurvedGaussianMixture", "FuzzyGaussianMixture", "GaussianMixture", "__version__"]
