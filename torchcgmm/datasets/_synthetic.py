"""Seeded synthetic data sampled exactly from curved Gaussian mixtures (through f⁻¹, Eq. 3.11)."""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
import torch

from .._device import make_generator
from ..kernels.curved import curved_map_inverse


def rotation_2d(angle: float) -> np.ndarray:
    """Rotation with rows as axes: row 0 points along ``angle``.

    Returns
    -------
    ndarray of shape (2, 2)
    """
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, s], [-s, c]])


def sample_curved_mixture(weights, centers, rotations, variances, curvatures, n_samples, random_state=None):
    """Draw samples from a curved Gaussian mixture with given parameters (docs/concepts.md, "Conventions").

    Parameters
    ----------
    weights : array-like of shape (K,)
    centers : array-like of shape (K, d)
    rotations : array-like of shape (K, d, d)
        Rows are axes.
    variances : array-like of shape (K, d)
    curvatures : array-like of shape (K, d)
        Column 0 must be 0.
    n_samples : int
    random_state : None, int or generator

    Returns
    -------
    X : ndarray of shape (n_samples, d)
    labels : ndarray of shape (n_samples,)
    """
    generator = make_generator(random_state)
    as_tensor = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))  # noqa: E731
    weights, centers, rotations = as_tensor(weights), as_tensor(centers), as_tensor(rotations)
    variances, curvatures = as_tensor(variances), as_tensor(curvatures)
    if bool((curvatures[:, 0] != 0).any()):
        raise ValueError("curvatures[:, 0] must be 0: the principal axis itself is not bent.")
    labels = torch.multinomial(weights / weights.sum(), n_samples, replacement=True, generator=generator)
    labels = labels.sort().values
    noise = torch.randn(n_samples, centers.shape[1], generator=generator, dtype=torch.float64)
    curved = noise * variances[labels].sqrt()
    X = curved_map_inverse(curved, centers[labels], rotations[labels], curvatures[labels])
    return X.numpy(), labels.numpy()


def make_bent_clusters(n_samples=900, *, curvature=0.6, spread=1.2, width=0.12, random_state=0):
    """Three bent 2-D clusters (banana shapes) on which curved components beat flat ones.

    Parameters
    ----------
    n_samples : int, default=900
    curvature : float, default=0.6
        |a| of each component's second axis.
    spread : float, default=1.2
        Standard deviation along each principal (curved) axis.
    width : float, default=0.12
        Standard deviation across it.
    random_state : None, int or generator

    Returns
    -------
    X : ndarray of shape (n_samples, 2)
    labels : ndarray of shape (n_samples,)
    """
    centers = np.array([[0.0, 0.0], [4.5, 1.0], [1.5, 4.5]])
    angles = [0.0, 1.1, -0.6]
    signs = [1.0, -1.0, 1.0]
    rotations = np.stack([rotation_2d(a) for a in angles])
    variances = np.tile([spread**2, width**2], (3, 1))
    curvatures = np.array([[0.0, s * curvature] for s in signs])
    return sample_curved_mixture(np.ones(3) / 3, centers, rotations, variances, curvatures, n_samples, random_state)


def load_bent_clusters():
    """The bundled bent-clusters data set (900 × 2, ``make_bent_clusters(random_state=0)``).

    Returns
    -------
    X : ndarray of shape (900, 2)
    labels : ndarray of shape (900,)
        The generating component of each sample.
    """
    path = resources.files("torchcgmm.datasets").joinpath("data", "bent_clusters.csv")
    with path.open("r") as handle:
        table = np.loadtxt(handle, delimiter=",", skiprows=1)
    return table[:, :2], table[:, 2].astype(np.int64)
