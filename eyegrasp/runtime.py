"""Process-level settings: thread counts and atomic file writes."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def limit_threads(n: int = 1) -> None:
    """Set numpy/BLAS, OpenMP and torch thread counts to ``n``.

    On the 2-core target a (307200x3)@(3x3) product took 33-155 ms with OpenBLAS
    threading against 4 ms single-threaded (shared/notes/simulation.md), so every
    service runs with a deliberate, small thread count. The environment variables
    reach libraries loaded later and child processes; BLAS/OpenMP pools already
    loaded (numpy's OpenBLAS) are limited through threadpoolctl.
    """
    if n < 1:
        raise ValueError(f"thread count must be >= 1, got {n}")
    for var in _THREAD_VARS:
        os.environ[var] = str(n)
    # torch reads OMP_NUM_THREADS when it is first imported; only a torch that is
    # already loaded needs telling. Importing it here would cost every service
    # process seconds of start-up for a library most of them never use.
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=n)
    torch = sys.modules.get("torch")
    if torch is None:
        return
    torch.set_num_threads(n)
    with contextlib.suppress(RuntimeError):  # can only be set before first use
        torch.set_num_interop_threads(1)


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Write ``path`` atomically: a temp file in the same folder, fsync, rename.

    Readers see either the old file or the complete new one, never a partial
    write; on an exception the temp file is removed and the old file is kept.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic_write(path, "w") as f:
        f.write(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_write(path, "wb") as f:
        f.write(data)
