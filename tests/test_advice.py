"""Advice: flagged constraints get a motion to demonstrate, and following it works."""

import warnings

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


#: A trammel: a block whose rear corner r slides on the floor (z = 0) and whose front
#: corner f then touches a wall (y = 0.5, approached from y < 0.5) while r stays down.
TRAMMEL_TASK = """name = "trammel"
angle_unit = "rad"

[noise]
y = 0.00076
z = 0.00076
theta = 0.002617993877991494

[tolerance]
length = 0.002
angle = 0.017453292519943295

[constraints]
"r-floor" = { model = "body_vertex_edge", vertex = "r", edge = "floor" }
"f-wall" = { model = "body_vertex_edge", vertex = "f", edge = "wall" }

[states]
"free" = []
"floor" = ["r-floor"]
"wall" = ["r-floor", "f-wall"]
"wall-only" = ["f-wall"]
"""
_R, _F, _WALL = np.array([-0.1, 0.0]), np.array([0.2, 0.05]), 0.5


def _corner(vertex, theta):
    """A body vertex's offset from the reference point in the world frame."""
    c, s = np.cos(theta), np.sin(theta)
    return c * vertex[0] - s * vertex[1], s * vertex[0] + c * vertex[1]


def _on_floor(y, theta):
    return np.column_stack([y, -_corner(_R, theta)[1], theta, 0 * y])


def _trammel_frame(rng, demos=3, n=200):
    frames = []
    for k in range(demos):
        floor = _on_floor(np.linspace(0.0, 0.15, n), np.radians(np.linspace(-10, 20, n)))
        theta = np.radians(np.linspace(20, 5, n))
        both = np.column_stack(
            [_WALL - _corner(_F, theta)[0], -_corner(_R, theta)[1], theta, 0 * theta]
        )
        slide = _on_floor(
            np.linspace(both[0, 0] - 0.004, both[0, 0] - 1e-4, 12), theta[:12] * 0 + theta[0]
        )
        above = floor[:12] + np.array([0, 0.004, 0, 0])  # free space above the floor
        q = np.r_[above, floor, slide, both]
        frames.append(_frame(rng, f"D{k}", q, ["free"] * 12 + ["floor"] * (n + 12) + ["wall"] * n))
    return pd.concat(frames, ignore_index=True)


def _frame(rng, demo, q, states):
    noisy = q + rng.normal(size=q.shape) * np.array([0.00076, 0.00076, np.radians(0.15), 0])
    return pd.DataFrame(
        {
            "demo": demo,
            "t": np.arange(len(q)) / 120.0,
            "state": states,
            **{c: noisy[:, k] for k, c in enumerate(["y", "z", "theta"])},
        }
    )


@pytest.mark.slow
def test_a_trammel_gets_a_new_state_and_following_it_determines_the_wall(tmp_path):
    """f-wall is only ever held with r-floor: a one-parameter family of wall and corner
    positions fits the state's motion, so the advice is a new state (f on the wall, r
    lifted), and demonstrating it as advised determines f-wall."""
    import cspace_bayes as cb

    (tmp_path / "task.toml").write_text(TRAMMEL_TASK, encoding="utf-8")
    task = cb.load_task(tmp_path / "task.toml")
    rng = np.random.default_rng(1)
    frame = _trammel_frame(rng)
    demos = demonstrations_from_frame(frame, task)
    found = [f for f in cb.validate(task, demos) if "only ever held together" in f]
    assert len(found) == 1 and found[0].startswith("constraint f-wall is only ever held")
    # The mechanism leaves a flat valley: where along it the mode search stops depends
    # on rounding, and with it whether f-wall's sd passes the "undetermined" line.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cb.UndeterminedWarning)
        result = fit(build_problem(task, demos), "map")
    flags = result.flags.set_index("constraint")
    assert flags.loc["f-wall", "status"] == "needs_more_demonstration"
    advice = advise(result, ["f-wall"])["f-wall"]
    assert "a new contact state: f-wall with r-floor broken" in advice.text
    assert advice.variable is not None  # a motion of f-wall alone reaches the tolerance
    before = result.sd[result.constraints.index("f-wall"), :3]
    assert before.max() > 0.05  # tens of mm: the mechanism leaves the wall free
    # The advised segment: f on the wall, r lifted off the floor, sweeping as advised.
    n = round(advice.seconds * 120)
    sweep = np.linspace(advice.lo, advice.hi, n)
    assert advice.variable == "theta"
    f_only = np.column_stack(
        [_WALL - _corner(_F, sweep)[0], 0.05 - _corner(_F, sweep)[1], sweep, 0 * sweep]
    )
    lifted = np.r_[f_only[:12] - np.array([0.004, 0, 0, 0]), f_only]  # from y < 0.5
    extra = _frame(rng, "advised", lifted, ["free"] * 12 + ["wall-only"] * n)
    more = demonstrations_from_frame(pd.concat([frame, extra], ignore_index=True), task)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cb.FitWarning)
        refit = fit(build_problem(task, more), "map")
    m = refit.constraints.index("f-wall")
    after = refit.sd[m, :3]
    assert after.max() < before.max() / 10  # measured: 163 or 264 mm (by rounding), then 5.5 mm
    # And the wall and the corner are where they are: (b, c, d) = (-0.5, 0.2, 0.05) m with
    # the normal (-1, 0) towards the approach side. (The advice's predicted sds, 2, 0.33
    # and 2 mm, were computed at the first fit's parameters, which the mechanism left
    # far off, c by 0.3 m: a first-order guess there.)
    error = refit.params[m, :3] - np.array([-0.5, *_F])
    assert np.all(np.abs(error) < 4 * after), (error, after)
    np.testing.assert_allclose(refit.params[m, 3:], [-1.0, 0.0], atol=0.02)
