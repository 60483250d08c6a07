"""Re-iterable chunk readers for out-of-core fitting."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..mixture import ChunkSource


class chunks(ChunkSource):  # noqa: N801 - used like a function
    """Read an array, or a ``.npy`` file by memory map, ``chunk_size`` rows at a time, afresh on
    every iteration (EM reads the data once per iteration).

    Parameters
    ----------
    source : array-like of shape (N, d), or str / path of a ``.npy`` file
    chunk_size : int

    Examples
    --------
    >>> np.save("points.npy", X)                                    # doctest: +SKIP
    >>> GaussianMixture(16).fit(chunks("points.npy", 100_000))      # doctest: +SKIP
    """

    def __init__(self, source, chunk_size: int = 100_000):
        if not (isinstance(chunk_size, (int, np.integer)) and chunk_size >= 1):
            raise ValueError(f"chunk_size must be a positive int; got {chunk_size!r}.")
        if isinstance(source, (str, Path)):
            path = Path(source)
            if path.suffix != ".npy" or not path.is_file():
                raise ValueError(f"{str(path)!r} is not a .npy file; save the array with numpy.save first.")
            self.path, self.array = path, None
            self._data()  # a truncated file is reported here, not in the middle of a fit
        else:
            self.path, self.array = None, source
        self.chunk_size = int(chunk_size)

    def _data(self):
        if self.path is None:
            return self.array
        try:
            return np.load(self.path, mmap_mode="r")
        except (ValueError, OSError, EOFError) as exc:  # a truncated or foreign file
            raise ValueError(f"{str(self.path)!r} cannot be read as a .npy array ({exc}); it may be truncated. "
                             "Save the array again with numpy.save.") from exc

    def __len__(self) -> int:
        return -(-len(self._data()) // self.chunk_size)

    def __iter__(self):
        data = self._data()
        for start in range(0, len(data), self.chunk_size):
            yield np.asarray(data[start:start + self.chunk_size])
