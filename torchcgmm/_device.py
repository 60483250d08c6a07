"""Device, dtype and random-generator resolution shared by every estimator.

Rules (docs/concepts.md, "Conventions"):

- ``device=None`` uses the device of a torch input, else the CPU.
- ``dtype=None`` is ``torch.float64`` on the CPU and ``torch.float32`` on an accelerator.
- ``random_state`` seeds a :class:`torch.Generator` on the CPU (so that a seed gives the same
  draws, bit for bit, whatever the compute device); draws are moved to the compute device.
"""

from __future__ import annotations

import numbers

import numpy as np
import torch

_DTYPE_NAMES = {
    "float32": torch.float32,
    "float64": torch.float64,
    "float": torch.float32,
    "double": torch.float64,
}


def resolve_device(device, X=None) -> torch.device:
    """Return the compute device.

    Parameters
    ----------
    device : None, str or torch.device
        Requested device; ``None`` follows ``X`` when it is a tensor, else the CPU.
    X : array-like or torch.Tensor, optional
        The data being processed.
    """
    if device is None:
        if isinstance(X, torch.Tensor):
            return X.device
        return torch.device("cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(
            f"device={device!r} is not a valid torch device; use e.g. 'cpu', 'cuda' or 'cuda:0'."
        ) from exc
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(
            f"device={device!r} was requested but CUDA is not available on this machine; "
            "use device='cpu' (or None)."
        )
    return resolved


def resolve_dtype(dtype, device: torch.device) -> torch.dtype:
    """Return the floating compute dtype (``float64`` on the CPU, ``float32`` elsewhere by default)."""
    if dtype is None:
        return torch.float64 if device.type == "cpu" else torch.float32
    if isinstance(dtype, str):
        if dtype not in _DTYPE_NAMES:
            raise ValueError(
                f"dtype={dtype!r} is not supported; use 'float32', 'float64', torch.float32 or "
                "torch.float64."
            )
        return _DTYPE_NAMES[dtype]
    if isinstance(dtype, torch.dtype) and dtype in (torch.float32, torch.float64):
        return dtype
    if isinstance(dtype, type) and issubclass(dtype, np.floating):
        if dtype in (np.float32, np.float64):
            return torch.float32 if dtype is np.float32 else torch.float64
    raise ValueError(
        f"dtype={dtype!r} is not supported; use 'float32', 'float64', torch.float32 or "
        "torch.float64."
    )


def make_generator(random_state) -> torch.Generator:
    """Return a CPU :class:`torch.Generator` seeded from ``random_state``.

    Parameters
    ----------
    random_state : None, int, numpy.random.RandomState, numpy.random.Generator or torch.Generator
        ``None`` draws a fresh seed from the OS; an int seeds deterministically; a numpy random
        state contributes one draw as the seed; a torch generator is used as is.
    """
    if isinstance(random_state, torch.Generator):
        return random_state
    generator = torch.Generator(device="cpu")
    if random_state is None:
        generator.seed()
    elif isinstance(random_state, numbers.Integral) and not isinstance(random_state, bool):
        generator.manual_seed(int(random_state) % (2**63))
    elif isinstance(random_state, np.random.RandomState):
        generator.manual_seed(int(random_state.randint(0, 2**31 - 1)))
    elif isinstance(random_state, np.random.Generator):
        generator.manual_seed(int(random_state.integers(0, 2**63 - 1)))
    else:
        raise ValueError(
            f"random_state={random_state!r} cannot seed a generator; use None, an int, a "
            "numpy RandomState/Generator or a torch.Generator."
        )
    return generator
