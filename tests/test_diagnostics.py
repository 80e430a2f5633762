"""Flags: determined constraints are ok, undetermined ones say why, broken fits say so."""

import dataclasses

import pytest

from cspace_bayes import build_problem
from cspace_bayes.diagnostics import check
from cspace_bayes.fitting import fit
from tests.test_posterior import small_data


def with_tolerance(problem, length, angle=None):
    angle = problem.task.tolerance_angle if angle is None else angle
    task = dataclasses.replace(problem.task, tolerance_length=length, tolerance_angle=angle)
    return build_problem(task, problem.demos)


def test_determined_constraints_are_ok():
    result = fit(with_tolerance(small_data(4), 0.02), "map")  # sds are about 2–5 mm
    flags = check(result)
    assert list(flags.status) == ["ok", "ok"]
    assert flags.reasons.str.contains("every check passed").all()
    assert flags.reasons.str.contains(r"range of data: y .* m, z .* m, theta .* rad").all()


def test_tolerance_tighter_than_the_sd_asks_for_more_demonstration():
    result = fit(with_tolerance(small_data(4), 0.0005), "map")
    flags = check(result).set_index("constraint")
    assert (flags.status == "needs_more_demonstration").all()
    assert flags.loc["b-10", "reasons"].startswith("sd(b) = ")
    assert "mm > tolerance 0.5 mm" in flags.loc["b-10", "reasons"]


@pytest.mark.slow
def test_too_few_draws_is_not_converged_with_its_figures():
    # Tolerances far above the sds, so that only the convergence checks can fail.
    problem = with_tolerance(small_data(4), 0.2, angle=0.5)
    result = fit(problem, "nuts", chains=2, draws=30, warmup=30)
    flags = check(result)
    assert (flags.status == "not_converged").all()
    assert flags.reasons.str.contains(r"ess\([bcdef]\) = \d+ < 400").all()
