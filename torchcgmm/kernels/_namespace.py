"""The handful of array operations spelt differently in NumPy and torch, for the kernels written once
for both (the profile frame search and the frame moments: see docs/concepts.md, "Moment statistics").

Everything else those kernels call is common to both namespaces (``where``, ``concatenate``,
``isfinite``, ``linalg.eigh``, ``linalg.diagonal``, reductions with ``axis=`` and ``keepdims=``,
``@``, ``.mT``, indexing), so a kernel takes its namespace from its inputs. Two helpers exist for
speed alone: ``np.clip`` and ``np.linalg.vector_norm`` cost several times ``np.maximum`` and a
sum of squares on the small arrays of the frame search.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch


def namespace(array):
    """``numpy`` for an ndarray, ``torch`` for a tensor."""
    return np if isinstance(array, np.ndarray) else torch


def is_numpy(array) -> bool:
    return isinstance(array, np.ndarray)


def copy(array):
    """A writable copy."""
    return np.array(array, copy=True) if is_numpy(array) else array.clone()


def flip_last(array):
    """The last axis reversed."""
    return np.flip(array, -1) if is_numpy(array) else torch.flip(array, (-1,))


def arange(n: int, like):
    """``0 .. n-1`` as integer indices beside ``like``."""
    return np.arange(n) if is_numpy(like) else torch.arange(n, device=like.device)


def clip_min(array, minimum: float):
    """``max(array, minimum)`` elementwise (``np.maximum`` costs a third of ``np.clip``)."""
    return np.maximum(array, minimum) if is_numpy(array) else torch.clamp_min(array, minimum)


def norm_last(array):
    """The Euclidean norm over the last axis, kept (small arrays of moderate values: no scaling)."""
    return ((array * array).sum(axis=-1, keepdims=True)) ** 0.5


def cast(array, like):
    """``array`` in the dtype of ``like`` (no copy where it already is)."""
    if is_numpy(like):
        return array.astype(like.dtype, copy=False)
    return array.to(like.dtype)


@lru_cache(maxsize=64)
def _torch_identity(n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.eye(n, dtype=dtype, device=device)


@lru_cache(maxsize=64)
def _numpy_identity(n: int, dtype) -> np.ndarray:
    identity = np.eye(n, dtype=dtype)
    identity.flags.writeable = False
    return identity


def identity(n: int, like):
    """The (cached, read-only) ``n × n`` identity in the dtype and on the device of ``like``."""
    if is_numpy(like):
        return _numpy_identity(n, like.dtype)
    return _torch_identity(n, like.dtype, like.device)


def to_numpy(tensor: torch.Tensor) -> np.ndarray:
    """A host ndarray of a tensor (a view on the CPU)."""
    return tensor.detach().cpu().numpy()


def to_torch(array, like: torch.Tensor) -> torch.Tensor:
    """A tensor on the device of ``like`` from an ndarray (kept in its own dtype)."""
    return torch.from_numpy(np.ascontiguousarray(array)).to(like.device)
