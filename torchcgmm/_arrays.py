"""Fitted attributes in the namespace of ``fit``'s input (scikit-learn's array-API convention).

An estimator fitted on NumPy arrays (or lists, or anything array-like) shows its fitted arrays as
NumPy arrays; one fitted on tensors shows tensors on their device. The estimators keep tensors
inside either way: a :class:`FittedArray` descriptor stores the tensor and converts it only when
it is read from outside the library. Library code runs under :func:`tensor_attributes`, where
every fitted attribute reads as the tensor itself:

- each public method of an estimator is wrapped by :func:`tensor_view` (see
  :func:`wrap_public_methods`);
- code that reads another estimator's attributes (a regressor its mixture's, ``io.save``) runs
  inside it too.

The NumPy view of a CPU tensor shares its memory (``Tensor.numpy()``), so reading an attribute
copies nothing; a tensor on an accelerator is copied to the host. Assigning a NumPy array to a
fitted attribute stores it as a tensor on the estimator's device and in its floating dtype.
"""

from __future__ import annotations

import contextvars
import functools
from contextlib import contextmanager

import numpy as np
import torch

_TENSOR_VIEW: contextvars.ContextVar = contextvars.ContextVar("torchcgmm_tensor_view", default=False)

#: The instance attribute that records the namespace of ``fit``'s input (True: tensors).
NAMESPACE_FLAG = "_fitted_on_tensor"


@contextmanager
def tensor_attributes():
    """Within this context every fitted attribute of every torchcgmm estimator reads as a tensor,
    whatever the estimator was fitted on (what library code and ``torch``-side users want)."""
    token = _TENSOR_VIEW.set(True)
    try:
        yield
    finally:
        _TENSOR_VIEW.reset(token)


def tensor_view(function):
    """Run ``function`` under :func:`tensor_attributes` (a no-op when already inside)."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        if _TENSOR_VIEW.get():
            return function(*args, **kwargs)
        token = _TENSOR_VIEW.set(True)
        try:
            return function(*args, **kwargs)
        finally:
            _TENSOR_VIEW.reset(token)

    wrapper.__tensor_view__ = True
    return wrapper


def shows_numpy(estimator) -> bool:
    """Whether ``estimator``'s fitted arrays read as NumPy arrays here (fitted on non-tensors,
    and read from outside the library)."""
    return not _TENSOR_VIEW.get() and not estimator.__dict__.get(NAMESPACE_FLAG, True)


def to_namespace(estimator, value):
    """``value`` (a tensor, or a tuple of them) as ``estimator``'s fitted arrays read here."""
    if isinstance(value, torch.Tensor) and shows_numpy(estimator):
        return value.detach().cpu().numpy()
    if isinstance(value, tuple) and shows_numpy(estimator):
        return tuple(to_namespace(estimator, item) for item in value)
    return value


class FittedArray:
    """A fitted attribute stored as a tensor and read in the namespace of ``fit``'s input."""

    def __init__(self, name: str | None = None):
        self.name = name

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        try:
            value = obj.__dict__[self.name]
        except KeyError:
            raise AttributeError(f"'{type(obj).__name__}' object has no attribute '{self.name}'") from None
        return to_namespace(obj, value)

    def __set__(self, obj, value):
        if isinstance(value, (np.ndarray, np.generic)):
            # The estimator's own device and dtype, as its weights carry them (not a float64 statistic's).
            reference = obj.__dict__.get("weights_")
            if not isinstance(reference, torch.Tensor):
                reference = next((v for v in obj.__dict__.values()
                                  if isinstance(v, torch.Tensor) and v.is_floating_point()), None)
            value = torch.as_tensor(np.asarray(value))
            if reference is not None:
                dtype = reference.dtype if value.is_floating_point() else value.dtype
                value = value.to(device=reference.device, dtype=dtype)
        obj.__dict__[self.name] = value

    def __delete__(self, obj):
        try:
            del obj.__dict__[self.name]
        except KeyError:
            raise AttributeError(self.name) from None


def wrap_public_methods(cls, fitted_names=()) -> None:
    """Install :class:`FittedArray` for ``fitted_names`` and run ``cls``'s public methods (and its
    properties, whose tensors are then converted) under :func:`tensor_view`."""
    for name in fitted_names:
        if not isinstance(cls.__dict__.get(name), FittedArray) and not any(
                isinstance(base.__dict__.get(name), (FittedArray, property)) for base in cls.__mro__):
            setattr(cls, name, FittedArray(name))
    for name, member in list(cls.__dict__.items()):
        if name.startswith("_"):
            continue
        if isinstance(member, property) and member.fget is not None and not getattr(member.fget, "__tensor_view__", False):
            getter = member.fget

            def converted(self, _getter=getter):
                numpy = shows_numpy(self)  # decided by the caller's context, before entering the library's
                value = tensor_view(_getter)(self)
                return value.detach().cpu().numpy() if numpy and isinstance(value, torch.Tensor) else value

            converted.__doc__, converted.__name__ = getter.__doc__, getter.__name__
            converted.__tensor_view__ = True
            setattr(cls, name, property(converted, member.fset, member.fdel, member.__doc__))
        elif callable(member) and not isinstance(member, (type, staticmethod, classmethod)) and \
                not getattr(member, "__tensor_view__", False):
            setattr(cls, name, tensor_view(member))
