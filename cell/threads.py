"""The thread policy: numerics run single-threaded inside one planning worker (BLAS, OpenMP, numba),
and parallelism goes across workers, so two workers on a 2-core cell computer do not oversubscribe it.

Work that splits into independent chunks (a population's evaluation) runs on one process-wide
compute pool of ``SCANCELL_COMPUTE_THREADS`` threads (default: the machine's cores). Every planning
worker shares it, so however many plans run, no more chunks compute at once than there are cores; a
plan alone on the machine uses them all. The chunks run compiled kernels that release the GIL.

``SCANCELL_NUMERIC_THREADS`` (default 1) sets the threads of each numeric library, unless its own
variable (``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS``, ``NUMBA_NUM_THREADS``,
``VECLIB_MAXIMUM_THREADS``) is already set. The variables are read when those libraries load, so the
policy is applied on the first import of ``scancell.cell`` (which every entry point does before numpy).
"""
from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")

VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS")


def apply(environ=None) -> dict:
    """Set the numeric libraries' thread variables that are not set yet; returns them all."""
    env = os.environ if environ is None else environ
    n = str(env.get("SCANCELL_NUMERIC_THREADS", "1"))
    if not n.isdigit() or int(n) < 1:
        raise ValueError(f"SCANCELL_NUMERIC_THREADS must be a positive integer, got {n!r}")
    compute_threads(env)            # refused now, at start, rather than at a plan's first evaluation
    for var in VARIABLES:
        env.setdefault(var, n)
    return {var: env[var] for var in VARIABLES}


_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()
_IN_POOL = threading.local()


def compute_threads(environ=None) -> int:
    """Threads of the compute pool: ``SCANCELL_COMPUTE_THREADS`` or the machine's cores."""
    env = os.environ if environ is None else environ
    n = str(env.get("SCANCELL_COMPUTE_THREADS", os.cpu_count() or 1))
    if not n.isdigit() or int(n) < 1:
        raise ValueError(f"SCANCELL_COMPUTE_THREADS must be a positive integer, got {n!r}")
    return int(n)


def _mark() -> None:
    _IN_POOL.active = True


def compute_map(fn: Callable[..., T], chunks: Sequence) -> list[T]:
    """fn(chunk) for every chunk, on the compute pool (in order); in the caller's thread when the pool
    has one thread, for a single chunk, or when called from inside the pool (no nested waits)."""
    global _POOL
    threads = compute_threads()
    if threads == 1 or len(chunks) < 2 or getattr(_IN_POOL, "active", False):
        return [fn(c) for c in chunks]
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="compute", initializer=_mark)
    futures: list[Future] = [_POOL.submit(fn, c) for c in chunks]
    return [f.result() for f in futures]
