"""Shared fixtures: float64 JAX (set by importing the package) on two CPU devices, and one
simulated task.

The test workers (pytest-xdist, one per core) share the two costliest fixtures, the
spindle's true paths and its map fit: the first worker to ask makes them and pickles
them beside the workers' temporary folders, the other reads them back (a lock on a file
orders the two). With ``-n 0`` they are made in-process. The workers also share JAX's
compilation cache for the run.
"""

import fcntl
import os
import pickle

import numpy as np
import pytest

# Not the user's compilation cache (the package turns it on when imported): the test
# workers share one of their own for the run (below).
os.environ["CSPACE_BAYES_COMPILATION_CACHE"] = "off"

from cspace_bayes.xla_flags import DEVICE_COUNT_FLAG, add_xla_flag  # (the package: x64 on)

# Two CPU devices, as the command line sets up on this machine, so that NUTS's default
# chain method spreads the chains over them (JAX reads this once, when it starts).
add_xla_flag(DEVICE_COUNT_FLAG, "2")
# The tests compile far more programs than they run long: with XLA's backend (LLVM)
# optimisation at level 1 instead of the default, test_sampling and test_robust took
# 1 min 33 s instead of 1 min 57 s, one run after the other (docs/lab/2026-12-18-session-24.md).
# IEEE arithmetic is kept at every level (XLA's fast math is off by default).
add_xla_flag("--xla_backend_optimization_level", "1")


def _shared(tmp_path_factory, worker_id, name, make):
    """``make()``, made once per test run and shared by every xdist worker."""
    if worker_id == "master":
        return make()
    root = tmp_path_factory.getbasetemp().parent
    path = root / f"{name}.pickle"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            return pickle.loads(path.read_bytes())
        value = make()
        path.write_bytes(pickle.dumps(value))
        return value


@pytest.fixture(scope="session", autouse=True)
def _shared_compilation_cache(tmp_path_factory, worker_id):
    """The workers share JAX's persistent compilation cache for this run (a fresh folder
    each run): a function that both compile with the same shapes is compiled once, which
    takes about a tenth off the suite (docs/lab/2026-12-17-redesign.md). Every compilation
    of 0.1 s or more is shared: with 0.5 s, four of the slowest files took 223 s instead of
    204 s. The processes that tests start read and write it too, through JAX's own
    environment variables: test_calibration, test_cli, test_xla_flags and test_end_to_end
    took 132-166 s instead of 184-189 s (docs/lab/2026-12-18-session-27.md)."""
    import jax

    if worker_id != "master":
        root = tmp_path_factory.getbasetemp().parent / "jax-cache"
        jax.config.update("jax_compilation_cache_dir", str(root))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
        # and the processes that tests start (the command line, calibrate's workers)
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(root)
        os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.1"
    yield


@pytest.fixture(scope="session")
def spindle_paths(tmp_path_factory, worker_id):
    """The simulated spindle's noise-free paths (about 8 s to make, so made once)."""
    from cspace_bayes.simulate import true_paths

    return _shared(tmp_path_factory, worker_id, "spindle_paths", true_paths)


@pytest.fixture(scope="session")
def spindle(spindle_paths):
    """The simulated spindle task with seed 0 (``simulate_spindle(seed=0)``)."""
    from cspace_bayes.simulate import measure

    return measure(spindle_paths, 0)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def spindle_map(spindle, tmp_path_factory, worker_id):
    """The simulated task's demonstrations and a map fit of them (joint mode).

    The fit warns, rightly, that the data do not determine g-5: its only data are
    the 240 samples of state 29, which it shares with b-10.
    """
    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.errors import UndeterminedWarning
    from cspace_bayes.fitting import fit

    def make():
        demos = demonstrations_from_frame(spindle.demonstrations, spindle.task)
        with pytest.warns(UndeterminedWarning, match=r"do not determine g-5:"):
            result = fit(build_problem(spindle.task, demos), "map")
        return demos, result

    return _shared(tmp_path_factory, worker_id, "spindle_map", make)


@pytest.fixture(scope="session")
def spindle_flags(spindle_map):
    """The checks and advice of the map fit (made once, by the fit itself)."""
    return spindle_map[1].flags
