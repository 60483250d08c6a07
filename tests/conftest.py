"""Shared fixtures: seeded data, device parametrisation (CPU always, CUDA when present)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcgmm.datasets import load_bent_clusters, rotation_2d

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=DEVICES)
def device(request):
    return torch.device(request.param)


@pytest.fixture
def tensor_view():
    """Fitted attributes read as tensors (``torchcgmm.tensor_attributes``): for tests of the math,
    which compare attributes with torch; tests/mixture/test_namespace.py checks the NumPy view."""
    import torchcgmm

    with torchcgmm.tensor_attributes():
        yield


@pytest.fixture
def failing_rename(monkeypatch):
    """Every ``os.replace`` raises ``OSError("disk full")``: a save that fails at its last step."""
    import os

    def replace(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", replace)


@pytest.fixture
def interrupted_csv(monkeypatch):
    """CSV writers raise ``KeyboardInterrupt`` at their third row: a save stopped half-way."""
    import csv

    make_writer = csv.writer

    class Interrupted:
        def __init__(self, *args, **kwargs):
            self.writer, self.rows = make_writer(*args, **kwargs), 0

        def writerow(self, row):
            self.rows += 1
            if self.rows == 3:
                raise KeyboardInterrupt
            return self.writer.writerow(row)

    monkeypatch.setattr(csv, "writer", Interrupted)


@pytest.fixture
def bent():
    """The bundled bent clusters (900 × 2) and their generating labels."""
    return load_bent_clusters()


@pytest.fixture
def blobs():
    """Three well separated Gaussian blobs in 3-D (600 × 3)."""
    rng = np.random.default_rng(0)
    centers = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 1.0], [0.0, 6.0, -1.0]])
    scales = np.array([[1.0, 0.5, 0.3], [0.4, 1.2, 0.5], [0.6, 0.6, 1.0]])
    X = np.concatenate([c + s * rng.standard_normal((200, 3)) for c, s in zip(centers, scales)])
    return X


def random_curved_params(K=3, d=3, seed=0, curvature=0.8, dtype=torch.float64):
    """Random but valid CGMM parameters (docs/concepts.md, "Conventions")."""
    generator = torch.Generator().manual_seed(seed)
    centers = torch.randn(K, d, generator=generator, dtype=dtype) * 3
    q, _ = torch.linalg.qr(torch.randn(K, d, d, generator=generator, dtype=dtype))
    variances = torch.rand(K, d, generator=generator, dtype=dtype) * 2 + 0.1
    curvatures = (torch.rand(K, d, generator=generator, dtype=dtype) * 2 - 1) * curvature
    curvatures[:, 0] = 0.0
    return centers, q.mT.contiguous(), variances, curvatures


TRUE_BENT = dict(
    weights=np.ones(3) / 3,
    centers=np.array([[0.0, 0.0], [4.5, 1.0], [1.5, 4.5]]),
    rotations=np.stack([rotation_2d(a) for a in [0.0, 1.1, -0.6]]),
    variances=np.tile([1.2**2, 0.12**2], (3, 1)),
    curvatures=np.array([[0.0, 0.6], [0.0, -0.6], [0.0, 0.6]]),
)
