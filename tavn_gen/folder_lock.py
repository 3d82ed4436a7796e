"""An exclusive per-folder lock between the processes of one machine (``fcntl.flock`` on
``<folder>.lock``), held around every build into the library cache: two processes that
generate or compile the same folder at once would interleave codegen's writes and make's
outputs and could load a half-written library.

The lock is per open file, not per process: two threads of a process exclude each other
too, and a thread that already holds a folder's lock must not take it again (it waits on
itself)."""
from __future__ import annotations

import contextlib
from pathlib import Path


@contextlib.contextmanager
def folder_lock(path):
    """Hold the exclusive lock of folder ``path`` (the lock file sits beside it)."""
    import fcntl
    lock = Path(str(path) + ".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
