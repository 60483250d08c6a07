"""Declarative parameter constraints and data checks whose messages name the problem and the fix.

Parameter messages follow scikit-learn's wording, e.g. ``The 'n_components' parameter of
CurvedGaussianMixture must be an int in the range [1, inf). Got 0 instead.``
"""

from __future__ import annotations

import math
import numbers
import sys
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from sklearn.utils.validation import _check_feature_names, check_array

from ._device import resolve_dtype

_PACKAGE_DIR = str(__import__("pathlib").Path(__file__).resolve().parent)


def user_stacklevel() -> int:
    """The ``stacklevel`` that makes a warning point at the first frame outside torchcgmm (the
    user's call), however many library frames lie between; call it in the ``warnings.warn`` line."""
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename.startswith(_PACKAGE_DIR):
        frame, level = frame.f_back, level + 1
    return level

# --------------------------------------------------------------------------------------------
# Parameter constraints
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    """A numeric range; ``kind`` is ``numbers.Integral`` or ``numbers.Real``."""

    kind: type
    left: float | None
    right: float | None
    closed: str = "both"  # "left", "right", "both" or "neither"

    def is_satisfied_by(self, value) -> bool:
        if isinstance(value, bool) or not isinstance(value, self.kind):
            return False
        if isinstance(value, numbers.Real) and math.isnan(value):
            return False
        if self.left is not None:
            if self.closed in ("left", "both"):
                if value < self.left:
                    return False
            elif value <= self.left:
                return False
        if self.right is not None:
            if self.closed in ("right", "both"):
                if value > self.right:
                    return False
            elif value >= self.right:
                return False
        return True

    def __str__(self) -> str:
        kind = "an int" if self.kind is numbers.Integral else "a float"
        left_bracket = "[" if self.closed in ("left", "both") else "("
        right_bracket = "]" if self.closed in ("right", "both") else ")"
        left = "-inf" if self.left is None else f"{self.left}"
        right = "inf" if self.right is None else f"{self.right}"
        if self.left is None:
            left_bracket = "("
        if self.right is None:
            right_bracket = ")"
        return f"{kind} in the range {left_bracket}{left}, {right}{right_bracket}"


@dataclass(frozen=True)
class Options:
    """One of a fixed set of strings."""

    values: frozenset

    def is_satisfied_by(self, value) -> bool:
        return isinstance(value, str) and value in self.values

    def __str__(self) -> str:
        return "a str among {" + ", ".join(repr(v) for v in sorted(self.values)) + "}"


class _NoneConstraint:
    def is_satisfied_by(self, value) -> bool:
        return value is None

    def __str__(self) -> str:
        return "None"


class _BooleanConstraint:
    def is_satisfied_by(self, value) -> bool:
        return isinstance(value, (bool, np.bool_))

    def __str__(self) -> str:
        return "an instance of 'bool'"


class _RandomStateConstraint:
    def is_satisfied_by(self, value) -> bool:
        return (
            value is None
            or (isinstance(value, numbers.Integral) and not isinstance(value, bool))
            or isinstance(value, (np.random.RandomState, np.random.Generator, torch.Generator))
        )

    def __str__(self) -> str:
        return "None, an int, a numpy RandomState/Generator or a torch.Generator"


class _DeviceConstraint:
    def is_satisfied_by(self, value) -> bool:
        if value is None or isinstance(value, torch.device):
            return True
        if isinstance(value, str):
            try:
                torch.device(value)
            except (RuntimeError, TypeError):
                return False
            return True
        return False

    def __str__(self) -> str:
        return "None, a str naming a torch device (e.g. 'cpu', 'cuda:0') or a torch.device"


class _DtypeConstraint:
    def is_satisfied_by(self, value) -> bool:
        if value is None:
            return True
        try:
            resolve_dtype(value, torch.device("cpu"))
        except ValueError:
            return False
        return True

    def __str__(self) -> str:
        return "None, 'float32', 'float64', torch.float32 or torch.float64"


class _ArrayLikeConstraint:
    def is_satisfied_by(self, value) -> bool:
        return isinstance(value, (np.ndarray, torch.Tensor, list, tuple))

    def __str__(self) -> str:
        return "an array-like"


@dataclass(frozen=True)
class InstanceOf:
    """An instance of a class (named in messages by its public path)."""

    cls: type
    name: str

    def is_satisfied_by(self, value) -> bool:
        return isinstance(value, self.cls)

    def __str__(self) -> str:
        return f"an instance of {self.name!r}"


NONE = _NoneConstraint()
BOOLEAN = _BooleanConstraint()
RANDOM_STATE = _RandomStateConstraint()
DEVICE = _DeviceConstraint()
DTYPE = _DtypeConstraint()
ARRAY_LIKE = _ArrayLikeConstraint()


@lru_cache(maxsize=None)
def _constructor_parameter_names(estimator_class: type) -> tuple:
    """``estimator_class._get_param_names()``, read once per class (scikit-learn inspects the
    constructor's signature on every ``get_params``, a cost a stream's per-sample ``partial_fit``
    would pay on every call)."""
    return tuple(estimator_class._get_param_names())


def validate_parameters(estimator, *, remember: bool = False) -> None:
    """Check every constructor parameter of ``estimator`` against ``_parameter_constraints``.

    Parameters
    ----------
    estimator : estimator with ``_parameter_constraints``
    remember : bool
        Skip the check where every constrained parameter is the same object as at the last check
        made with ``remember`` (``partial_fit``: a stream's one-sample calls would otherwise pay
        it on every call). Every constraint is on a value's type, or on the value of an immutable
        one, so the same object still satisfies it; ``set_params`` or an assignment gives a new
        object and the check runs again.

    Raises
    ------
    ValueError
        Naming the parameter, the estimator, what is allowed and what was given.
    """
    estimator_class = type(estimator)
    constraints = estimator_class._parameter_constraints
    if remember:
        values = tuple(getattr(estimator, name, _MISSING) for name in constraints)
        last = estimator.__dict__.get(_VALIDATED_VALUES)
        if last is not None and len(last) == len(values) and all(a is b for a, b in zip(last, values)):
            return
    names = _constructor_parameter_names(estimator_class)
    for name, allowed in constraints.items():
        if name not in names:
            raise KeyError(f"{estimator_class.__name__}._parameter_constraints names {name!r}, which is not a "
                           "constructor parameter.")
        value = getattr(estimator, name)
        if any(constraint.is_satisfied_by(value) for constraint in allowed):
            continue
        descriptions = [str(c) for c in allowed]
        if len(descriptions) == 1:
            expected = descriptions[0]
        else:
            expected = ", ".join(descriptions[:-1]) + " or " + descriptions[-1]
        raise ValueError(
            f"The {name!r} parameter of {type(estimator).__name__} must be {expected}. "
            f"Got {value!r} instead."
        )
    if remember:
        estimator.__dict__[_VALIDATED_VALUES] = values


#: Where :func:`validate_parameters` remembers the values it checked (not a parameter, not fitted).
_VALIDATED_VALUES = "_validated_parameter_values"
_MISSING = object()


# --------------------------------------------------------------------------------------------
# Data checks
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InputInfo:
    """What the caller passed, so that outputs can follow its type, device and dtype."""

    is_tensor: bool
    device: torch.device | None
    dtype: torch.dtype | None


def _describe_non_finite(mask: torch.Tensor) -> str:
    count = int(mask.sum())
    first = torch.nonzero(mask)[0].tolist()
    where = ", ".join(f"{axis} {index}" for axis, index in zip(("row", "column"), first))
    return f"{count} value{'s' if count != 1 else ''}, first at {where}"


def check_data(
    X,
    *,
    estimator_name: str,
    device: torch.device,
    dtype: torch.dtype,
    min_samples: int = 1,
    n_features: int | None = None,
    name: str = "X",
) -> tuple[torch.Tensor, InputInfo]:
    """Validate a data matrix and convert it to a tensor on ``device`` with ``dtype``.

    Parameters
    ----------
    X : array-like or torch.Tensor of shape (n_samples, n_features)
    estimator_name : str
        Used in messages.
    device, dtype
        Target of the conversion.
    min_samples : int
        Fewest samples accepted.
    n_features : int, optional
        The feature count seen in ``fit``; a different count is an error.

    Returns
    -------
    X : torch.Tensor of shape (n_samples, n_features)
    info : InputInfo
        The input's type, device and dtype.
    """
    if isinstance(X, torch.Tensor):
        if X.is_complex():
            raise ValueError(f"Complex data not supported: {name} has dtype {X.dtype}.")
        if X.layout != torch.strided:
            raise TypeError(
                f"Sparse tensors are not supported for {name}; convert with {name}.to_dense()."
            )
        info = InputInfo(True, X.device, X.dtype if X.is_floating_point() else None)
        tensor = X.detach()
    elif type(X) is np.ndarray and X.dtype.kind in "fiu" and X.dtype.isnative:
        # A plain numeric array is what check_array would return as it is (the checks below are
        # the rest); skipping it saves most of a one-sample partial_fit's validation.
        tensor = torch.tensor(X)
        info = InputInfo(False, None, tensor.dtype if tensor.is_floating_point() else None)
    else:
        array = check_array(
            X,
            accept_sparse=False,
            dtype="numeric",
            ensure_2d=False,
            allow_nd=True,
            ensure_all_finite=False,
            ensure_min_samples=0,
            ensure_min_features=0,
            input_name=name,
        )
        array = np.asarray(array)
        if not array.dtype.isnative:  # e.g. big-endian data read from a file: torch takes native byte order only
            array = array.astype(array.dtype.newbyteorder("="))
        tensor = torch.tensor(array)
        info = InputInfo(False, None, tensor.dtype if tensor.is_floating_point() else None)
    if tensor.dim() != 2:
        shape = tuple(tensor.shape)
        if tensor.dim() < 2:
            hint = (
                f"Reshape your data with {name}.reshape(-1, 1) if it has a single feature or "
                f"{name}.reshape(1, -1) if it is a single sample."
            )
        else:
            hint = (
                f"Stack samples into rows, e.g. {name}.reshape(-1, {name}.shape[-1]) for a stack "
                "of demonstrations."
            )
        raise ValueError(
            f"Expected a 2-D array {name} of shape (n_samples, n_features), got a "
            f"{tensor.dim()}-D array of shape {shape}. {hint}"
        )
    n_rows, n_cols = tensor.shape
    if n_rows < min_samples:
        raise ValueError(
            f"Found array with {n_rows} sample(s) (shape={tuple(tensor.shape)}) while a minimum of "
            f"{min_samples} is required by {estimator_name}."
        )
    if n_cols == 0:
        raise ValueError(
            f"Found array with 0 feature(s) (shape={tuple(tensor.shape)}) while a minimum of 1 is "
            f"required by {estimator_name}."
        )
    if n_features is not None and n_cols != n_features:
        raise ValueError(
            f"{name} has {n_cols} features, but {estimator_name} is expecting {n_features} features "
            "as input. Pass data with the columns used in fit, or refit the estimator."
        )
    tensor = tensor.to(device=device, dtype=dtype)
    finite = torch.isfinite(tensor)
    if not bool(finite.all()):
        nan = torch.isnan(tensor)
        if bool(nan.any()):
            raise ValueError(
                f"Input {name} contains NaN ({_describe_non_finite(nan)}). {estimator_name} does "
                "not accept missing values: remove or impute them (e.g. with "
                "sklearn.impute.SimpleImputer) first."
            )
        raise ValueError(
            f"Input {name} contains infinity or a value too large for {dtype} "
            f"({_describe_non_finite(~finite)}). Remove those rows or rescale the data."
        )
    return tensor, info


def check_feature_names(estimator, X, *, reset: bool) -> None:
    """scikit-learn's column-name contract for ``X`` as the caller passed it (a DataFrame's
    string column names).

    With ``reset`` (``fit``) the names become ``feature_names_in_``, or it is removed for data
    without names. Otherwise names that differ from fit's are an error, and names on one side
    only warn, in scikit-learn's words. This is scikit-learn's own check (``validate_data``
    runs it before the feature count; the count is :func:`check_data`'s, with its own message),
    so call it before :func:`check_data` outside ``fit``.
    """
    if not reset and isinstance(X, (torch.Tensor, np.ndarray)) and "feature_names_in_" not in vars(estimator):
        return  # no names on either side: scikit-learn's check returns at once (a one-sample call's time)
    _check_feature_names(estimator, X, reset=reset)


def check_sample_weight(sample_weight, n_samples: int, device, dtype, allow_all_zero: bool = False) -> torch.Tensor:
    """Validate ``sample_weight`` of shape (n_samples,): finite, non-negative, not all zero
    (unless ``allow_all_zero``, e.g. for a masked batch in ``partial_fit``).

    Returns
    -------
    torch.Tensor of shape (n_samples,)
        The weights (ones when ``sample_weight`` is None).
    """
    if sample_weight is None:
        return torch.ones(n_samples, device=device, dtype=dtype)
    if isinstance(sample_weight, numbers.Real):
        weights = torch.full((n_samples,), float(sample_weight), device=device, dtype=dtype)
    elif isinstance(sample_weight, torch.Tensor):
        weights = sample_weight.detach().to(device=device, dtype=dtype)
    else:
        weights = torch.as_tensor(np.asarray(sample_weight, dtype=np.float64)).to(device, dtype)
    if weights.dim() != 1 or weights.shape[0] != n_samples:
        raise ValueError(
            f"sample_weight must have shape ({n_samples},) to match X; got shape "
            f"{tuple(weights.shape)}."
        )
    if not bool(torch.isfinite(weights).all()):
        raise ValueError("sample_weight contains NaN or infinity; pass finite weights.")
    if bool((weights < 0).any()):
        raise ValueError("Negative values in sample_weight are not allowed; pass weights >= 0.")
    if not allow_all_zero and not bool((weights > 0).any()):
        raise ValueError("sample_weight is zero for every sample; at least one must be positive.")
    return weights


def to_output(tensor: torch.Tensor, info: InputInfo):
    """Return ``tensor`` in the caller's type: numpy for array-likes, a tensor on the input's
    device for tensors; floating results in the input's floating dtype (as scikit-learn keeps
    float32; a list of numbers converts to float64), float64 for integer inputs. Half-precision
    inputs get float32 results: log-densities overflow float16's range (−65504) and lose its 3
    digits."""
    if tensor.is_floating_point() and info.dtype is not None and info.dtype.is_floating_point:
        tensor = tensor.to(info.dtype if torch.finfo(info.dtype).bits >= 32 else torch.float32)
    if info.is_tensor:
        return tensor.to(info.device)
    return tensor.detach().cpu().numpy()
