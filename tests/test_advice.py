"""Advice: flagged constraints get a motion to demonstrate, and following it works."""

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from cspace_bayes import build_problem
from cspace_bayes.advice import COLUMN, _path_on_surface, advise, data_rate
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.diagnostics import check
from cspace_bayes.errors import UndeterminedWarning
from cspace_bayes.fitting import fit
from cspace_bayes.kcr import kcr_bound
from cspace_bayes.posterior import initial_flat
from cspace_bayes.problem import make_layout


@pytest.mark.slow
def test_flags_follow_the_accuracy_limit_and_flagged_ones_get_advice(
    spindle, spindle_map, spindle_flags
):
    _, result = spindle_map
    problem, task = result.problem, result.problem.task
    truth = spindle.truth.set_index("constraint").loc[list(problem.constraints)].to_numpy()
    layout = make_layout(problem)
    bound = kcr_bound(layout, initial_flat(layout, truth, 1.0), 1.0)
    flags = spindle_flags.set_index("constraint")
    ratios = []
    for m, name in enumerate(problem.constraints):
        ratio = max(
            bound.sd[m, :3].max() / task.tolerance_length,
            bound.angle_sd[m] / task.tolerance_angle,
        )
        ratios.append(ratio)
        if ratio > 2:
            assert flags.loc[name, "status"] == "needs_more_demonstration", name
        if ratio < 0.5:
            assert flags.loc[name, "status"] == "ok", name
        flagged = flags.loc[name, "status"] == "needs_more_demonstration"
        assert bool(flags.loc[name, "advice"]) == flagged, name
    # Both halves of the rule are exercised: b-10 is under half its tolerance.
    assert any(r < 0.5 for r in ratios) and any(r > 2 for r in ratios)
    # The constraints built to mirror the paper's poorly determined ones (passing,
    # straight line, confined) are flagged; the pivotal, widely demonstrated ones are not.
    for name in ("j-3", "c-13", "c-15"):
        assert flags.loc[name, "status"] == "needs_more_demonstration"
    for name in ("h-3", "b-10"):
        assert flags.loc[name, "status"] == "ok", flags.loc[name, "reasons"]
    assert flags.loc["e-1", "advice"].startswith("vary theta from ")
    assert "same vertex c" in flags.loc["c-13", "advice"]
    # Where a motion is advised, it is in a state that holds the constraint alone, or in
    # a new one with the co-contacts of its smallest state broken (c-15: only ever held
    # with d-16, in state 47, or with d-16 and b-10).
    kinds = set()
    for m, name in enumerate(problem.constraints):
        advice = flags.loc[name, "advice"]
        if not advice.startswith("vary "):
            continue
        alone = [s.label for s in problem.states if s.constraints == (m,)]
        if alone:
            assert f"with only {name} in contact (state {alone[0]})" in advice
            kinds.add("alone")
        else:
            assert f"with only {name} in contact, a new contact state: {name} with " in advice
            kinds.add("new state")
    assert kinds == {"alone", "new state"}
    assert "c-15 with d-16 broken" in flags.loc["c-15", "advice"]


@pytest.mark.slow
def test_following_the_advice_determines_the_constraint(spindle, spindle_map):
    demos, result = spindle_map
    # e-1 (head end face on the support corner) is flagged; its advice is a theta sweep.
    advice = advise(result, ["e-1"])["e-1"]
    assert advice.variable == "theta" and advice.seconds is not None
    problem, task = result.problem, result.problem.task
    q = problem.q[problem.data_set("e-1")]
    assert advice.lo < q[:, 2].min() and advice.hi > q[:, 2].max()

    # The advised segment, demonstrated on the TRUE surface and measured with the task's noise.
    true_e1 = spindle.truth.set_index("constraint").loc["e-1"].to_numpy()
    n = round(advice.seconds * data_rate(problem))
    j = COLUMN[advice.variable]
    desired = np.tile(spindle.true_q[demos.state == "4"][0], (n, 1))
    desired[:, j] = np.linspace(advice.lo, advice.hi, n)
    metric = np.diag(task.noise_sd**2)
    metric[j, j] *= 1e-12
    path, residual = _path_on_surface(
        problem.models[problem.constraints.index("e-1")].phi,
        jnp.asarray(true_e1),
        jnp.asarray(desired),
        jnp.asarray(metric),
    )
    assert np.abs(np.asarray(residual)).max() < 1e-9
    measured = np.asarray(path) + np.random.default_rng(5).normal(0, task.noise_sd, (n, 4))
    extra = pd.DataFrame(
        {
            "demo": "advised",
            "t": np.arange(n) / data_rate(problem),
            "state": "4",
            "y": measured[:, 0],
            "z": measured[:, 1],
            "theta": measured[:, 2] / task.angle_factor,
            "delta": measured[:, 3],
        }
    )
    frame = pd.concat([spindle.demonstrations, extra], ignore_index=True)
    with pytest.warns(UndeterminedWarning, match=r"do not determine g-5:"):  # as before
        refit = fit(build_problem(task, demonstrations_from_frame(frame, task)), "map")
    flags = check(refit, advise_flagged=False).set_index("constraint")
    assert flags.loc["e-1", "status"] == "ok", flags.loc["e-1", "reasons"]
    before = result.sd[problem.constraints.index("e-1"), :3]
    after = refit.sd[refit.constraints.index("e-1"), :3]
    assert np.all(after < task.tolerance_length) and np.all(after < before / 2)
    # The first-order prediction holds: the refit's sds are those the advice promised.
    np.testing.assert_allclose(after, advice.predicted_sd, rtol=0.2)
