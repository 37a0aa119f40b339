"""The thread policy: numerics run single-threaded inside one planning worker (BLAS, OpenMP, numba),
and parallelism goes across workers, so two workers on a 2-core cell computer do not oversubscribe it.

``SCANCELL_NUMERIC_THREADS`` (default 1) sets the threads of each numeric library, unless its own
variable (``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS``, ``NUMBA_NUM_THREADS``,
``VECLIB_MAXIMUM_THREADS``) is already set. The variables are read when those libraries load, so the
policy is applied on the first import of ``scancell.cell`` (which every entry point does before numpy).
"""
from __future__ import annotations

import os

VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS")


def apply(environ=None) -> dict:
    """Set the numeric libraries' thread variables that are not set yet; returns them all."""
    env = os.environ if environ is None else environ
    n = str(env.get("SCANCELL_NUMERIC_THREADS", "1"))
    if not n.isdigit() or int(n) < 1:
        raise ValueError(f"SCANCELL_NUMERIC_THREADS must be a positive integer, got {n!r}")
    for var in VARIABLES:
        env.setdefault(var, n)
    return {var: env[var] for var in VARIABLES}
