"""Save and load estimators: parameters, incremental statistics and hyper-parameters.

File layout: the magic line ``TORCHCGMM 1\\n``, the SHA-256 of the payload (32 bytes), the
payload's length (8 bytes, little endian), then the payload written by :func:`torch.save`:
plain dicts of tensors, numbers, strings and lists. Loading uses ``torch.load(weights_only=True)``
(no arbitrary pickle) and instantiates only torchcgmm's own estimator classes, so a file cannot
run code. A wrong magic, length or checksum is reported before anything is unpickled. Saving
writes a temporary file next to the target and renames it, so an interrupted save never leaves a
half-written model in place of a good one.
"""

from __future__ import annotations

import hashlib
import io
import struct
from pathlib import Path

import numpy as np
import torch

from ._arrays import tensor_view
from ._files import write_atomically
from .mixture import CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture

MAGIC = b"TORCHCGMM 1\n"
_HEADER = len(MAGIC) + 32 + 8
_SCALARS = ("converged_", "n_iter_", "best_iter_", "lower_bound_", "lower_bounds_", "n_features_in_",
            "n_samples_seen_", "_fitted_on_tensor")


def _registry() -> dict:
    return {cls.__name__: cls for cls in (CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture)}


def _encode_params(estimator) -> tuple[dict, dict]:
    plain, arrays = {}, {}
    for name, value in estimator.get_params(deep=False).items():
        if name == "logger":  # a live logging stream is not part of the model
            plain[name] = None
        elif value is None or isinstance(value, (bool, int, float, str)):
            plain[name] = value
        elif isinstance(value, torch.dtype):
            plain[name] = str(value).replace("torch.", "")
        elif isinstance(value, torch.device):
            plain[name] = str(value)
        elif isinstance(value, (np.integer, np.floating)):
            plain[name] = value.item()
        elif isinstance(value, (np.ndarray, torch.Tensor, list, tuple)):
            arrays[name] = torch.as_tensor(np.asarray(value) if not isinstance(value, torch.Tensor) else value).cpu()
        else:
            raise ValueError(
                f"Cannot save {type(estimator).__name__}: its {name!r} parameter is a "
                f"{type(value).__name__}. Set it to an int, a float, a string or None (e.g. "
                f"random_state=0) before saving."
            )
    return plain, arrays


@tensor_view
def save(estimator, path) -> Path:
    """Write ``estimator`` (fitted or not) to ``path``.

    Parameters
    ----------
    estimator : GaussianMixture, CurvedGaussianMixture or FuzzyGaussianMixture
    path : str or os.PathLike

    Returns
    -------
    pathlib.Path
        The file written.
    """
    registry = _registry()
    name = type(estimator).__name__
    if registry.get(name) is not type(estimator):
        raise TypeError(f"torchcgmm.save stores torchcgmm estimators; got {type(estimator).__name__}.")
    plain, arrays = _encode_params(estimator)
    tensors = {
        attribute: getattr(estimator, attribute).detach().cpu()
        for attribute in estimator._parameter_names + estimator._statistic_names
        if hasattr(estimator, attribute)
    }
    scalars = {attribute: getattr(estimator, attribute) for attribute in _SCALARS if hasattr(estimator, attribute)}
    payload = {"class": name, "params": plain, "array_params": arrays, "tensors": tensors, "scalars": scalars}
    if hasattr(estimator, "feature_names_in_"):  # a DataFrame's column names (strings), checked by later calls
        payload["feature_names"] = [str(column) for column in estimator.feature_names_in_]
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    return write_atomically(path, MAGIC + hashlib.sha256(data).digest() + struct.pack("<Q", len(data)) + data)


@tensor_view
def load(path, map_location=None):
    """Read an estimator written by :func:`save`.

    Parameters
    ----------
    path : str or os.PathLike
    map_location : str or torch.device, optional
        Device for the tensors; default the CPU (a model saved on a GPU loads on any machine).

    Returns
    -------
    estimator
        Predicts identically to the saved one and continues ``partial_fit`` identically.

    Raises
    ------
    ValueError
        When the file is not a torchcgmm model, is truncated or corrupt, or names an unknown class.
    """
    path = Path(path)
    raw = path.read_bytes()
    if not raw.startswith(MAGIC):
        raise ValueError(f"{path} is not a torchcgmm model file (no 'TORCHCGMM' header); save models "
                         "with torchcgmm.save.")
    if len(raw) < _HEADER:
        raise ValueError(f"{path} is truncated: {len(raw)} bytes, shorter than the file header.")
    digest = raw[len(MAGIC): len(MAGIC) + 32]
    (length,) = struct.unpack("<Q", raw[len(MAGIC) + 32: _HEADER])
    data = raw[_HEADER:]
    if len(data) != length:
        raise ValueError(f"{path} is truncated or has trailing bytes: the header announces {length} bytes of "
                         f"model, the file holds {len(data)}. Re-save the model.")
    if hashlib.sha256(data).digest() != digest:
        raise ValueError(f"{path} is corrupt: its checksum does not match its content. Re-save the model.")
    try:
        payload = torch.load(io.BytesIO(data), map_location=map_location or "cpu", weights_only=True)
    except Exception as exc:  # a valid checksum over content torch cannot read
        raise ValueError(f"{path} could not be read as a torchcgmm model: {exc}") from exc
    registry = _registry()
    if payload.get("class") not in registry:
        raise ValueError(f"{path} holds an unknown estimator class {payload.get('class')!r}.")
    params = dict(payload["params"])
    params.update({name: value.numpy() for name, value in payload["array_params"].items()})
    try:
        estimator = registry[payload["class"]](**params)
    except TypeError as exc:
        raise ValueError(f"{path} does not hold the parameters of a {payload['class']}: {exc}") from exc
    _check_tensors(path, estimator, payload["tensors"])
    for name, value in payload["tensors"].items():
        setattr(estimator, name, value)
    for name, value in payload["scalars"].items():
        setattr(estimator, name, value)
    names = payload.get("feature_names")  # absent in files saved before names were kept
    if names is not None:
        if not (isinstance(names, list) and all(isinstance(column, str) for column in names)
                and len(names) == payload["scalars"].get("n_features_in_", len(names))):
            raise ValueError(f"{path}: its feature names are not one string per feature; the file is corrupt. Re-save "
                             "the model.")
        estimator.feature_names_in_ = np.asarray(names, dtype=object)
    return estimator


def _check_tensors(path: Path, estimator, tensors: dict) -> None:
    """Refuse a payload whose fitted tensors are incomplete, of the wrong shapes, or not finite."""
    known = set(estimator._parameter_names) | set(estimator._statistic_names)
    unknown = sorted(set(tensors) - known)
    if unknown:
        raise ValueError(f"{path} holds tensors {unknown} that a {type(estimator).__name__} does not have: "
                         "the file is not a model of this class.")
    for name, value in tensors.items():
        if not isinstance(value, torch.Tensor):
            raise ValueError(f"{path}: {name} is a {type(value).__name__}, not a tensor.")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ValueError(f"{path}: {name} contains NaN or infinity; the model cannot be used. Re-fit and re-save it.")
    if not tensors:
        return  # an unfitted estimator
    missing = [name for name in estimator._parameter_names if name not in tensors]
    if missing:
        raise ValueError(f"{path} is a {type(estimator).__name__} without {missing}: the file is incomplete.")
    n_components = tensors["weights_"].shape[0] if tensors["weights_"].dim() == 1 else -1
    if n_components != getattr(estimator, "n_components", n_components):
        raise ValueError(f"{path}: weights_ has shape {tuple(tensors['weights_'].shape)}, but n_components is "
                         f"{estimator.n_components}.")
    for name in getattr(estimator, "_component_parameter_names", estimator._parameter_names):
        if tensors[name].dim() == 0 or tensors[name].shape[0] != n_components:
            raise ValueError(f"{path}: {name} has shape {tuple(tensors[name].shape)}; a model of {n_components} "
                             "components needs it to start with that many rows.")
