"""What a ``fleet`` process sets up for itself when it starts (never on import of the package).

Call :func:`process_defaults` first thing in a process's entry point, before numpy is
imported: ``fleet`` (``runtime.__main__:main``, also ``python -m runtime``) does.
"""

from __future__ import annotations

import os

SINGLE_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def process_defaults() -> None:
    """One BLAS thread, unless the environment says otherwise.

    Every robot is its own process on a shared machine and works on small matrices:
    multi-threaded BLAS only adds contention (several times slower here). It must be set
    before numpy is first imported; an explicit setting in the environment wins. Child
    processes (robot agents, the hub, campaign workers) inherit it.
    """
    for var in SINGLE_THREAD_VARS:
        os.environ.setdefault(var, "1")
