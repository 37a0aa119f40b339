"""The physical cell: robot description, kinematics, dynamics, collision scene, workpieces."""
from numba import config as _numba_config

# The wheel's TBB is too old for numba (it warns and falls back); OpenMP is safe across threads.
_numba_config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]  # type: ignore[attr-defined]
