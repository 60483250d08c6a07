"""Files written whole or not at all: what a user saves through torchcgmm (models, skill libraries,
joint trajectories, recordings) goes through :func:`write_atomically`; a job's own outputs (figures,
metrics) are written afresh in its run directory.

The bytes are written to a temporary file next to the target, then renamed over it
(:func:`os.replace`, atomic on POSIX and Windows within one file system), so an interrupted or
failed save never leaves a half-written file in place of a good one: the previous file stays
until the new one is complete.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

#: Age after which :func:`write_atomically` removes a temporary file that an interrupted write of
#: the same path left behind (no exception handler runs on SIGKILL).
STALE_TEMPORARY_SECONDS = 600


def write_atomically(path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename.

    Parameters
    ----------
    path : str or os.PathLike
        The target; its directory is created if missing.
    data : bytes or str
        The whole content (a str is encoded as UTF-8).

    Returns
    -------
    pathlib.Path
        The file written.
    """
    path = Path(path)
    data = data.encode("utf-8") if isinstance(data, str) else data
    path.parent.mkdir(parents=True, exist_ok=True)
    now = time.time()
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            if now - stale.stat().st_mtime > STALE_TEMPORARY_SECONDS:
                stale.unlink()
        except OSError:  # removed meanwhile, or not ours to remove
            pass
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as out:
            out.write(data)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path
