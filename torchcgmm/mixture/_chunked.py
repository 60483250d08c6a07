"""Out-of-core fitting: EM over a re-iterable of chunks, one chunk in memory at a time.

Every pass reads the chunks in order and sums the same statistics the in-memory fit computes
(membership sums and the moments about the data mean, the log-likelihood, k-means sums; for the
CGMM also the hard-partition moments and the curved-space sums, each M-step pass recomputing the
memberships of its chunk under the E-step's parameters, and the profile frame search gathering
its ≤ 8192-row subsample chunk by chunk), so the iterations are those of the in-memory fit up to
the order of floating-point summation. The
k-means++ draws use the same generator over a vector holding one scalar per sample (the weighted
distance to the nearest centre), so they pick the same rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import torch

from .._validation import check_data
from ..kernels.em import Chunk, Moments, Passes, weighted_moments
from ..kernels.init import kmeans_blocks, kmeans_plusplus_blocks
from ..kernels.memberships import memberships
from ..kernels.quadratic import quadratic_features
from ._base import FitChunk


def is_chunk_source(X) -> bool:
    """Whether ``X`` is a collection of chunks rather than one array."""
    if isinstance(X, (np.ndarray, torch.Tensor)) or hasattr(X, "__array__") or scipy.sparse.issparse(X):
        return False
    if isinstance(X, ChunkSource):
        return True
    if isinstance(X, (list, tuple)):  # a list of 2-D arrays; a nested list of numbers is one array
        return len(X) > 0 and all(isinstance(c, (np.ndarray, torch.Tensor)) and np.ndim(c) == 2 for c in X)
    return hasattr(X, "__iter__") and not isinstance(X, (str, bytes, dict))


class ChunkSource:
    """Base of re-iterable chunk readers: ``__iter__`` yields ``(n_i, d)`` arrays, afresh every time."""

    def __iter__(self):  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass
class ChunkedFitData:
    """The training data of an out-of-core fit (the chunk source and its global statistics)."""

    source: object
    estimator_name: str
    device: torch.device
    dtype: torch.dtype
    n_samples: int
    n_features: int
    shift: torch.Tensor
    total_weight: float
    use_features: bool
    unit_weights: bool = True
    scale: float = 1.0
    tensor_input: bool = False  # the chunks are tensors (the fitted attributes are then tensors too)

    def chunks(self):
        """Validated chunks, each a :class:`~torchcgmm.mixture._base.FitChunk` on the compute device
        (unit weights, no kept monomials)."""
        for index, chunk in enumerate(self.source):
            X, _ = check_data(chunk, estimator_name=self.estimator_name, device=self.device, dtype=self.dtype,
                              n_features=self.n_features, name=f"chunk {index}")
            X_shifted = X - self.shift
            yield FitChunk(X, X_shifted, quadratic_features(X_shifted) if self.use_features else None, None)

    #: Chunks keep no monomial features (each pass builds them block by block).
    monomials = None

    #: The rows are not all in memory (moves that refit components on their rows cannot run).
    in_memory = False

    def keep_monomials(self, max_elements: int) -> None:
        """Nothing is kept between passes over chunks."""

    def shifted_rows(self):
        """``X_shifted`` of every chunk."""
        for chunk in self.chunks():
            yield chunk.X_shifted

    def membership_passes(self, resp, estimator, fuzziness, unit: float = 1.0):
        """:func:`passes` over the chunks: the memberships are recomputed on every pass under the
        estimator's current parameters (the E-step's ``resp`` of the last chunk is not enough)."""
        return passes(self, estimator, fuzziness, unit)


class StandardizedChunks:
    """A chunk source read in a model's units: each chunk validated, then ``(X - mean) / scale``
    (``standardize=True``; re-iterable whenever ``source`` is)."""

    def __init__(self, source, mean: torch.Tensor, scale: torch.Tensor, estimator_name: str, device, dtype):
        self.source, self.mean, self.scale = source, mean, scale
        self.estimator_name, self.device, self.dtype = estimator_name, device, dtype

    def __iter__(self):
        for index, chunk in enumerate(self.source):
            X, _ = check_data(chunk, estimator_name=self.estimator_name, device=self.device, dtype=self.dtype,
                              n_features=self.mean.shape[0], name=f"chunk {index}")
            yield (X - self.mean) / self.scale


def _first_pass(source, estimator_name: str, device, dtype):
    """Validate every chunk of a re-iterable source: its sample count, column sums, extremes and
    whether its first chunk is a tensor (the fitted attributes are then tensors too)."""
    if iter(source) is source:
        raise TypeError("Out-of-core fit needs a re-iterable source (a list of arrays, or torchcgmm.datasets.chunks(...)): "
                        "a generator or iterator can be read only once, and EM reads the data once per iteration.")
    n_samples, total, n_features, highest, lowest, tensor_input = 0, None, None, None, None, False
    for index, chunk in enumerate(source):
        tensor_input = tensor_input or (index == 0 and isinstance(chunk, torch.Tensor))
        X, _ = check_data(chunk, estimator_name=estimator_name, device=device, dtype=dtype, n_features=n_features,
                          name=f"chunk {index}")
        n_features = X.shape[1]
        n_samples += X.shape[0]
        total = X.sum(dim=0) if total is None else total + X.sum(dim=0)
        high, low = X.max(dim=0).values, X.min(dim=0).values
        highest = high if highest is None else torch.maximum(highest, high)
        lowest = low if lowest is None else torch.minimum(lowest, low)
    if n_features is None:
        raise ValueError("The chunk source yielded no chunks; pass at least one (n, d) array.")
    return n_samples, total, n_features, highest, lowest, tensor_input


def chunk_feature_units(source, estimator_name: str, device, dtype):
    """Each column's mean and root-mean-square spread about it over a chunk source (two passes).

    Returns
    -------
    mean, spread : torch.Tensor of shape (d,)
    tensor_input : bool
        Whether the first chunk is a tensor (the fitted attributes are then tensors too).
    """
    n_samples, total, n_features, _, _, tensor_input = _first_pass(source, estimator_name, device, dtype)
    mean = total / n_samples
    squares = sum((check_data(chunk, estimator_name=estimator_name, device=device, dtype=dtype, n_features=n_features,
                              name=f"chunk {index}")[0] - mean).square().sum(dim=0)
                  for index, chunk in enumerate(source))
    return mean, (squares / n_samples).sqrt(), tensor_input


def scan(source, estimator_name: str, device, dtype, use_features) -> ChunkedFitData:
    """First pass: validate every chunk, count the samples, find the mean and any constant feature."""
    n_samples, total, n_features, highest, lowest, tensor_input = _first_pass(source, estimator_name, device, dtype)
    shift = total / n_samples
    # Root-mean-square about the mean, relative to the largest deviation so that no scale overflows.
    peak = float(torch.maximum((highest - shift).abs(), (lowest - shift).abs()).max())
    squares = sum(float(((check_data(chunk, estimator_name=estimator_name, device=device, dtype=dtype,
                                     n_features=n_features, name=f"chunk {index}")[0] - shift) / peak).square().sum())
                  for index, chunk in enumerate(source)) if peak > 0 else 0.0
    scale = peak * (squares / n_samples) ** 0.5 if np.isfinite(peak) and squares > 0 else 1.0
    data = ChunkedFitData(source, estimator_name, torch.device(device), dtype, n_samples, n_features, shift,
                          float(n_samples), use_features(n_features), scale=scale)
    data.constant_features = (highest == lowest).nonzero().flatten().tolist()
    data.tensor_input = tensor_input
    return data


def initial_moments(data: ChunkedFitData, n_components: int, init_params: str, generator: torch.Generator):
    """Moments of the initial hard memberships over chunks (``"kmeans"`` labels or the
    ``"k-means++"`` seeds), as :func:`torchcgmm.mixture._base.initial_memberships`
    followed by ``weighted_moments``; also returns the k-means centres (shifted coordinates)."""
    if init_params not in ("kmeans", "k-means++"):
        raise ValueError(f"init_params={init_params!r} is not available out of core; use 'kmeans' or 'k-means++'.")
    if init_params == "kmeans":
        centers, labels = kmeans_blocks(data.shifted_rows, n_components, generator)
    else:
        centers, seeds = kmeans_plusplus_blocks(data.shifted_rows, n_components, generator)
    columns = torch.arange(n_components, device=data.device)
    total, start = None, 0
    for _, X_shifted, features, _, _ in data.chunks():
        resp = X_shifted.new_zeros(X_shifted.shape[0], n_components)
        if init_params == "kmeans":
            resp[torch.arange(X_shifted.shape[0], device=data.device), labels[start:start + X_shifted.shape[0]]] = 1.0
        else:
            local = seeds - start
            owned = (local >= 0) & (local < X_shifted.shape[0])
            resp[local[owned], columns[owned]] = 1.0
        moments = weighted_moments(X_shifted, resp, features)
        total = moments if total is None else Moments(*(a + b for a, b in zip(total, moments)))
        start += X_shifted.shape[0]
    return total, centers


def data_moments(data: ChunkedFitData):
    """Moments of all the samples (one component), over chunks."""
    total = None
    for _, X_shifted, features, _, _ in data.chunks():
        moments = weighted_moments(X_shifted, X_shifted.new_ones(X_shifted.shape[0], 1), features)
        total = moments if total is None else Moments(*(a + b for a, b in zip(total, moments)))
    return total


def passes(data: ChunkedFitData, estimator, fuzziness, unit: float = 1.0):
    """:class:`~torchcgmm.kernels.em.Passes` over the chunks with memberships under the estimator's
    current parameters, recomputed on every pass (nothing of size N is kept); the chunks' data in
    units of ``unit`` (``(x - shift) / unit`` and its features) when it is not 1."""
    def iterate():
        for X, X_shifted, features, _, _ in data.chunks():
            resp, _ = memberships(estimator._estimate_weighted_log_prob(X, features, data.shift), fuzziness,
                                  overwrite=True)
            if unit != 1.0:
                X_shifted = X_shifted / unit
                features = None if features is None else quadratic_features(X_shifted)
            yield Chunk(X_shifted, resp, X.new_ones(X.shape[0]), features)

    return Passes(iterate, data.n_samples)
