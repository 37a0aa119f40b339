"""The thread policy: one numeric thread per worker by default, configurable, never overriding a
library variable the user set."""
import os
import subprocess
import sys

import pytest

from scancell.cell import threads

PROBE = ("import scancell.service.cli.main, numba, os, json; "
         "print(json.dumps([numba.get_num_threads(), os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS']]))")


def _probe(**env) -> list:
    clean = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS") and k != "SCANCELL_NUMERIC_THREADS"}
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env={**clean, **env},
                         timeout=120, check=True)
    import json

    return json.loads(out.stdout)


def test_the_entry_points_run_numerics_single_threaded_by_default():
    assert _probe() == [1, "1", "1"]


def test_the_policy_is_configurable_and_a_library_s_own_variable_wins():
    assert _probe(SCANCELL_NUMERIC_THREADS="2") == [2, "2", "2"]
    assert _probe(OPENBLAS_NUM_THREADS="2") == [1, "2", "1"]


def test_a_bad_setting_is_refused_with_its_name():
    with pytest.raises(ValueError, match="SCANCELL_NUMERIC_THREADS"):
        threads.apply({"SCANCELL_NUMERIC_THREADS": "lots"})
    env = {"SCANCELL_NUMERIC_THREADS": "3", "MKL_NUM_THREADS": "1"}
    assert threads.apply(env) == {"OMP_NUM_THREADS": "3", "OPENBLAS_NUM_THREADS": "3", "MKL_NUM_THREADS": "1",
                                  "NUMBA_NUM_THREADS": "3", "VECLIB_MAXIMUM_THREADS": "3"}


def test_the_compute_pool_keeps_order_and_runs_on_as_many_threads_as_it_is_given(monkeypatch):
    import threading

    monkeypatch.setenv("SCANCELL_COMPUTE_THREADS", "2")
    names = threads.compute_map(lambda k: (k, threading.current_thread().name), list(range(6)))
    assert [k for k, _ in names] == list(range(6))
    assert all(n.startswith("compute") for _, n in names)
    # a chunk that maps again runs its own chunks in place rather than waiting on the pool it occupies
    nested = threads.compute_map(lambda k: threads.compute_map(lambda j: j * k, [1, 2]), [3, 4])
    assert nested == [[3, 6], [4, 8]]
    monkeypatch.setenv("SCANCELL_COMPUTE_THREADS", "1")
    assert threads.compute_map(lambda k: threading.current_thread().name, [0, 1]) == [threading.current_thread().name] * 2


def test_a_bad_compute_pool_size_is_refused_with_its_name():
    with pytest.raises(ValueError, match="SCANCELL_COMPUTE_THREADS"):
        threads.compute_threads({"SCANCELL_COMPUTE_THREADS": "0"})
    with pytest.raises(ValueError, match="SCANCELL_COMPUTE_THREADS"):
        threads.apply({"SCANCELL_COMPUTE_THREADS": "two"})
    assert threads.compute_threads({"SCANCELL_COMPUTE_THREADS": "3"}) == 3
