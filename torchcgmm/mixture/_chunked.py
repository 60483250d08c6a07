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
import torch

from .._validation import check_data
from ..kernels.init import squared_distances
from ..kernels.quadratic import quadratic_features
from ._base import FitChunk


def is_chunk_source(X) -> bool:
    """Whether ``X`` is a collection of chunks rather than one array."""
    import scipy.sparse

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


def scan(source, estimator_name: str, device, dtype, use_features) -> ChunkedFitData:
    """First pass: validate every chunk, count the samples, find the mean and any constant feature."""
    if iter(source) is source:
        raise TypeError("Out-of-core fit needs a re-iterable source (a list of arrays, or torchcgmm.datasets.chunks(...)): "
                        "a generator or iterator can be read only once, and EM reads the data once per iteration.")
    n_samples, total, n_features, highest, lowest = 0, None, None, None, None
    for index, chunk in enumerate(source):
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
    return data


def kmeans_chunks(data: ChunkedFitData, n_clusters: int, generator: torch.Generator, max_iter: int = 100,
                  tol: float = 1e-4, lloyd: bool = True):
    """:func:`torchcgmm.kernels.init.kmeans` (k-means++ seeding, then Lloyd) over chunks.

    Returns
    -------
    centers : torch.Tensor of shape (K, d)
        In the shifted coordinates, like the in-memory version on ``X - shift``.
    seed_indices : torch.Tensor of shape (K,)
        Global rows chosen by the seeding.
    """
    from ..kernels.init import weighted_draw

    n_local_trials = 2 + int(torch.log(torch.tensor(float(n_clusters))).item())

    def rows(indices):
        found = torch.empty(len(indices), data.n_features, dtype=data.dtype, device=data.device)
        start = 0
        for X_shifted in data.shifted_rows():
            local = indices - start
            inside = (local >= 0) & (local < X_shifted.shape[0])
            found[inside] = X_shifted[local[inside]]
            start += X_shifted.shape[0]
        return found

    weights = torch.ones(data.n_samples, dtype=data.dtype, device=data.device)
    indices = torch.empty(n_clusters, dtype=torch.long, device=data.device)
    first = weighted_draw(weights, generator).to(data.device)
    indices[0] = first[0]
    centers = torch.empty(n_clusters, data.n_features, dtype=data.dtype, device=data.device)
    centers[0] = rows(first)[0]
    closest = torch.cat([squared_distances(X_shifted, centers[:1]).squeeze(1) for X_shifted in data.shifted_rows()])
    for c in range(1, n_clusters):
        candidates = weighted_draw(weights * closest, generator, n_local_trials).to(data.device)
        candidate_rows = rows(candidates)
        distances = torch.cat([torch.minimum(closest[start:start + len(X_shifted), None],
                                             squared_distances(X_shifted, candidate_rows))
                               for start, X_shifted in _with_offsets(data)])
        best = int(torch.argmin(distances.sum(dim=0)))
        indices[c] = candidates[best]
        centers[c] = candidate_rows[best]
        closest = distances[:, best]
    if not lloyd:
        return centers, indices
    # Two-pass variance as torch.var: the shifted data have mean 0 up to rounding; recentre exactly.
    mean = sum((X_shifted.sum(dim=0) for X_shifted in data.shifted_rows()), torch.zeros_like(data.shift)) / data.n_samples
    squares = sum(((X_shifted - mean).square().sum(dim=0) for X_shifted in data.shifted_rows()),
                  torch.zeros_like(data.shift))
    threshold = tol * (squares / data.n_samples).mean()
    for _ in range(max_iter):
        counts = torch.zeros(n_clusters, dtype=data.dtype, device=data.device)
        sums = torch.zeros(n_clusters, data.n_features, dtype=data.dtype, device=data.device)
        for X_shifted in data.shifted_rows():
            one_hot = torch.nn.functional.one_hot(squared_distances(X_shifted, centers).argmin(dim=1), n_clusters).to(data.dtype)
            counts += one_hot.sum(dim=0)
            sums += one_hot.T @ X_shifted
        updated = torch.where(counts[:, None] > 0, sums / counts.clamp_min(1e-300)[:, None], centers)
        shift = (updated - centers).square().sum()
        centers = updated
        if bool(shift <= threshold):
            break
    return centers, indices


def _with_offsets(data: ChunkedFitData):
    start = 0
    for X_shifted in data.shifted_rows():
        yield start, X_shifted
        start += X_shifted.shape[0]


def initial_moments(data: ChunkedFitData, n_components: int, init_params: str, generator: torch.Generator):
    """Moments of the initial hard memberships over chunks (``"kmeans"`` labels or the
    ``"k-means++"`` seeds), as :func:`torchcgmm.mixture._gaussian_mixture.initial_memberships`
    followed by ``weighted_moments``; also returns the k-means centres (shifted coordinates)."""
    from ..kernels.em import Moments, weighted_moments

    if init_params not in ("kmeans", "k-means++"):
        raise ValueError(f"init_params={init_params!r} is not available out of core; use 'kmeans' or 'k-means++'.")
    centers, seeds = kmeans_chunks(data, n_components, generator, lloyd=init_params == "kmeans")
    columns = torch.arange(n_components, device=data.device)
    total, start = None, 0
    for _, X_shifted, features, _, _ in data.chunks():
        resp = X_shifted.new_zeros(X_shifted.shape[0], n_components)
        if init_params == "kmeans":
            labels = squared_distances(X_shifted, centers).argmin(dim=1)
            resp[torch.arange(X_shifted.shape[0], device=data.device), labels] = 1.0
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
    from ..kernels.em import Moments, weighted_moments

    total = None
    for _, X_shifted, features, _, _ in data.chunks():
        moments = weighted_moments(X_shifted, X_shifted.new_ones(X_shifted.shape[0], 1), features)
        total = moments if total is None else Moments(*(a + b for a, b in zip(total, moments)))
    return total


def passes(data: ChunkedFitData, estimator, fuzziness, unit: float = 1.0):
    """:class:`~torchcgmm.kernels.em.Passes` over the chunks with memberships under the estimator's
    current parameters, recomputed on every pass (nothing of size N is kept); the chunks' data in
    units of ``unit`` (``(x - shift) / unit`` and its features) when it is not 1."""
    from ..kernels.em import Chunk, Passes
    from ..kernels.memberships import memberships
    from ..kernels.quadratic import quadratic_features

    def iterate():
        for X, X_shifted, features, _, _ in data.chunks():
            resp, _ = memberships(estimator._estimate_weighted_log_prob(X, features, data.shift), fuzziness,
                                  overwrite=True)
            if unit != 1.0:
                X_shifted = X_shifted / unit
                features = None if features is None else quadratic_features(X_shifted)
            yield Chunk(X_shifted, resp, X.new_ones(X.shape[0]), features)

    return Passes(iterate, data.n_samples)
