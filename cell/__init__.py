"""The physical cell: robot description, kinematics, dynamics, collision scene, workpieces."""
from scancell.cell import threads as _threads

_threads.apply()         # before numba (below) and, for every entry point, before numpy and BLAS load

from numba import config as _numba_config  # noqa: E402

# The wheel's TBB is too old for numba (it warns and falls back); OpenMP is safe across threads.
_numba_config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]  # type: ignore[attr-defined]
