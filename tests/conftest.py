"""Shared fixtures: float64 JAX (set by importing the package) on two CPU devices, and one
simulated task."""

import numpy as np
import pytest

from cspace_bayes.xla_flags import DEVICE_COUNT_FLAG, add_xla_flag  # (the package: x64 on)

# Two CPU devices, as the command line sets up on this machine, so that NUTS's default
# chain method spreads the chains over them (JAX reads this once, when it starts).
add_xla_flag(DEVICE_COUNT_FLAG, "2")


@pytest.fixture(scope="session")
def spindle_paths():
    """The simulated spindle's noise-free paths (about 8 s to make, so made once)."""
    from cspace_bayes.simulate import true_paths

    return true_paths()


@pytest.fixture(scope="session")
def spindle(spindle_paths):
    """The simulated spindle task with seed 0 (``simulate_spindle(seed=0)``)."""
    from cspace_bayes.simulate import measure

    return measure(spindle_paths, 0)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def spindle_map(spindle):
    """The simulated task's demonstrations and a map fit of them (joint mode).

    The fit warns, rightly, that the data do not determine g-5: its only data are
    the 240 samples of state 29, which it shares with b-10.
    """
    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.errors import UndeterminedWarning
    from cspace_bayes.fitting import fit

    demos = demonstrations_from_frame(spindle.demonstrations, spindle.task)
    with pytest.warns(UndeterminedWarning, match=r"do not determine g-5:"):
        result = fit(build_problem(spindle.task, demos), "map")
    return demos, result


@pytest.fixture(scope="session")
def spindle_flags(spindle_map):
    """The checks and advice of the map fit (about 10 s with its compilations, so made once)."""
    from cspace_bayes.diagnostics import check

    return check(spindle_map[1])
