"""Shared fixtures: float64 JAX (set by importing the package) and one simulated task."""

import numpy as np
import pytest

import cspace_bayes  # noqa: F401  (turns on jax_enable_x64)
from cspace_bayes.simulate import simulate_spindle


@pytest.fixture(scope="session")
def spindle():
    """The simulated spindle task with seed 0 (about 8 s to make, so made once)."""
    return simulate_spindle(seed=0)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def spindle_map(spindle):
    """The simulated task's demonstrations and a map fit of them (joint mode)."""
    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.fit import fit

    demos = demonstrations_from_frame(spindle.demonstrations, spindle.task)
    return demos, fit(build_problem(spindle.task, demos), "map")


@pytest.fixture(scope="session")
def spindle_flags(spindle_map):
    """The checks and advice of the map fit (about 30 s, so made once)."""
    from cspace_bayes.diagnostics import check

    return check(spindle_map[1])
