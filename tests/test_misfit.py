"""The chi-squared test of each state's fit, and the second mode search that it triggers."""

import dataclasses
import re

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi2

from cspace_bayes import build_problem
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.diagnostics import check
from cspace_bayes.errors import MisfitWarning
from cspace_bayes.fitting import fit, starting_estimates
from cspace_bayes.likelihood import log_likelihood, squared_distances
from cspace_bayes.misfit import MISFIT_P, MISFIT_RATIO, private_features, state_fit, unexplained
from cspace_bayes.models import MODELS
from cspace_bayes.posterior import find_mode, initial_flat
from cspace_bayes.problem import make_layout
from cspace_bayes.search import search_mode
from cspace_bayes.task import Constraint, Feature
from tests.test_posterior import FLOOR, NOISE, WALL, small_task, solve

# A second body vertex j on the floor (edge 10, shared with b-10), seen in its own
# state over a narrow sweep of θ, as j-3 is on the simulated spindle.
J = np.array([0.2, 0.44, -0.011, 0.0, 1.0])
TRUTH = np.array([FLOOR, WALL, J])


def three_task():
    task = small_task()
    vertex_j = Feature("body", "vertex", "j")
    j10 = Constraint("j-10", MODELS["body_vertex_edge"], vertex_j, task.constraints["b-10"].edge)
    return dataclasses.replace(
        task,
        name="three-surfaces",
        constraints={**task.constraints, "j-10": j10},
        states={**task.states, "66": ("j-10",)},
    )


def three_data(seed, noise=True, mislabelled=0):
    """Floor (state 8), wall (9) and vertex j on the floor (66); the last ``mislabelled``
    wall samples carry the floor's label."""
    rng = np.random.default_rng(seed)
    n, nj = 150, 42
    theta = np.radians(np.linspace(-20, 35, n))
    floor = solve(
        FLOOR, np.column_stack([np.linspace(0, 0.1, n), np.zeros(n), theta, 0 * theta]), 1
    )
    wall = solve(
        WALL, np.column_stack([np.zeros(n), np.linspace(0.3, 0.4, n), theta, 0 * theta]), 0
    )
    theta_j = np.radians(np.linspace(-14, 1, nj))
    on_j = solve(
        J, np.column_stack([np.linspace(0, 0.02, nj), np.zeros(nj), theta_j, 0 * theta_j]), 1
    )
    above_floor = floor[:12] + np.array([0, 0.004, 0, 0])
    beside_wall = wall[:12] + np.array([0.004, 0, 0, 0])
    q = np.r_[above_floor, floor, beside_wall, wall, on_j]
    wall_labels = ["9"] * (n - mislabelled) + ["8"] * mislabelled
    states = ["2"] * 12 + ["8"] * n + ["2"] * 12 + wall_labels + ["66"] * nj
    if noise:
        q = q + rng.normal(size=q.shape) * NOISE
    frame = pd.DataFrame({"demo": "D1", "t": np.arange(len(q)) / 120, "state": states})
    for k, c in enumerate(("y", "z", "theta", "delta")):
        frame[c] = q[:, k]
    task = three_task()
    return build_problem(task, demonstrations_from_frame(frame, task))


@pytest.mark.slow
def test_squared_distances_are_the_same_on_both_paths_and_sum_to_the_likelihood():
    problem = three_data(0)
    flat = initial_flat(make_layout(problem), TRUTH, 1.0)
    fast, general = make_layout(problem, fast=True), make_layout(problem, fast=False)
    assert fast.batches is not None and general.batches is None
    a, b = squared_distances(fast, flat), squared_distances(general, flat)
    assert [len(g.q) for g in fast.groups] == [x.size for x in a] == [x.size for x in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-10)
    total = sum(float(np.sum(x)) for x in a)
    assert total == pytest.approx(-2 * float(log_likelihood(fast, jnp.asarray(flat))), rel=1e-12)


def test_at_the_truth_every_state_fits_as_the_noise_says():
    problem = three_data(3)
    layout = make_layout(problem)
    table = state_fit(layout, initial_flat(layout, TRUTH, 1.0))
    assert list(table.state) == ["8", "9", "66"] and list(table.samples) == [150, 150, 42]
    assert not table.misfit.any()
    # mean D² of n χ²₁ variates: 1 ± sqrt(2/n)
    assert np.all(np.abs(table.mean_d2 - 1) < 4 * np.sqrt(2 / table.samples)), table
    np.testing.assert_allclose(
        table.p_value, chi2.sf(table.mean_d2 * table.samples, table.samples), rtol=1e-12
    )
    # noise-free data lie on the surfaces
    layout = make_layout(three_data(3, noise=False))
    assert state_fit(layout, initial_flat(layout, TRUTH, 1.0)).mean_d2.max() < 1e-20


def far_start_local_mode():
    """The three-surface scene with vertex j started 2.7 m off, and the local mode that
    the first search reaches from there: the layout, the start and the mode."""
    problem = three_data(0)
    layout = make_layout(problem)
    start = starting_estimates(problem)
    start[2, 1:3] = (-0.49, -2.74)
    flat = initial_flat(layout, start, 1.0)
    return layout, flat, find_mode(layout, flat, 1.0)


@pytest.mark.slow
def test_a_vertex_started_far_off_is_searched_again_from_a_grid():
    # From j 2.7 m off (what FNS gave j-3 on seed 84 of the simulated spindle) the
    # mode search stops in a local mode with j 25 m away and state 66 misfit; the
    # best point of the grid, the rest held, is near the truth, and the second
    # search, j started there, reaches the mode that the truth leads to.
    from cspace_bayes.search import _grid_restart

    layout, flat, local = far_start_local_mode()
    table = state_fit(layout, local.flat)
    assert list(table.state[table.misfit]) == ["66"]
    assert table.mean_d2[2] > 100 * MISFIT_RATIO
    assert private_features(layout, table) == ([1], [])  # vertex j only: edge 10 is b-10's too
    moved = _grid_restart(layout, local.flat, [1], [], 1.0)
    np.testing.assert_array_equal(np.delete(moved, [2, 3]), np.delete(local.flat, [2, 3]))
    # The grid's best point (0.6, 0.0): d, which j's data fix, within half a grid step;
    # c, along the floor, which a narrow sweep of θ leaves loose, within 0.2 m.
    assert abs(moved[3] - J[2]) <= 0.05 and abs(moved[2] - J[1]) <= 0.2, moved[2:4]
    found, table, _ = search_mode(layout, flat, 1.0)
    assert (
        "; searched again with vertex j (misfit 66); moved on a grid from the start: "
        in found.message
    )
    assert "kept: log posterior" in found.message
    assert not table.misfit.any()
    best = find_mode(layout, initial_flat(layout, TRUTH, 1.0), 1.0)
    np.testing.assert_allclose(found.flat, best.flat, atol=1e-7)


@pytest.mark.slow
def test_the_search_restarts_from_the_start_and_from_the_mode_and_goes_on_while_it_gains(
    monkeypatch,
):
    # The first search stops in the local mode of the test above (state 66 misfit).
    # Each round restarts four times: vertex j on the grid's best point or at the
    # prior's centre, each from the start and from the mode. Here every restart of the
    # first round "finds" the same point 10 higher in log posterior, still misfit, so a
    # second round runs from it; that one gains nothing, and the search stops.
    import cspace_bayes.search as search_module
    from cspace_bayes.search import _grid_restart

    layout, flat, local = far_start_local_mode()
    calls = []

    def recorded(layout, point, length_scale):
        calls.append(np.array(point))
        gain = 0.0 if len(calls) == 1 else 10.0
        return local._replace(log_posterior=local.log_posterior + gain, message=f"{len(calls)}")

    monkeypatch.setattr(search_module, "find_mode", recorded)
    found, table, _ = search_mode(layout, flat, 1.0)
    assert len(calls) == 1 + 4 + 4
    moved = _grid_restart(layout, local.flat, [1], [], 1.0)
    centre = local.flat.copy()
    centre[2:4] = 0.0
    from_start = [flat.copy(), flat.copy()]
    from_start[0][2:4], from_start[1][2:4] = moved[2:4], 0.0
    for got, want in zip(calls[1:5], [from_start[0], moved, from_start[1], centre], strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(calls[6], moved)  # the second round, from the same point
    assert found.log_posterior == local.log_posterior + 10
    assert "; searched again with vertex j (misfit 66); moved on a grid from the start: " in (
        found.message
    )
    assert "; and again with vertex j (misfit 66); moved on a grid from the start: " in (
        found.message
    )
    assert found.message.endswith(f"kept: log posterior {local.log_posterior + 10:.6g}")
    assert table.misfit.any()


def test_a_state_beyond_the_noise_by_chance_is_unexplained_and_its_features_searchable():
    problem = three_data(0)
    layout = make_layout(problem)
    table = state_fit(layout, initial_flat(layout, TRUTH, 1.0))
    # state 9 (b-8): beyond chance, not misfit
    table = table._replace(p_value=np.array([0.5, 3e-5, 0.2]), mean_d2=np.array([1.0, 1.3, 1.0]))
    np.testing.assert_array_equal(unexplained(table), [False, True, False])
    assert not table.misfit.any()
    assert private_features(layout, table) == ([], [])
    # b-8 is state 9's only constraint; its vertex b is b-10's too, its edge 8 its own.
    assert private_features(layout, table, unexplained(table)) == ([], [1])
    table.p_value[1] = MISFIT_P  # the test is strict
    assert not unexplained(table).any()


@pytest.mark.slow
def test_a_local_mode_a_little_beyond_the_noise_is_searched_again(spindle_paths):
    """Seed 15 of the simulated spindle: the first search leaves g-5 0.3 m and 60° off
    with Laplace sds of 2.5 mm and its one state, 29, at a mean squared distance of 1.3
    (measured; p = 7e-6): not misfit (under 2), yet far below the mode that the
    truth leads to, which the grid's restart of g-5's features reaches."""
    from cspace_bayes.simulate import measure

    sim = measure(spindle_paths, 15)
    problem = build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
    layout = make_layout(problem)
    start = initial_flat(layout, starting_estimates(problem), 1.0)
    found, table, _ = search_mode(layout, start, 1.0)
    assert "searched again with vertex 5, edge 10, edge g (beyond the noise, p < 1e-04: 29)" in (
        found.message
    )
    first = float(re.search(r"\(log posterior (-?[\d.]+)\)", found.message).group(1))
    assert found.log_posterior > first + 50  # measured: -4697.97 against -4795.57
    assert float(table.mean_d2[list(table.state).index("29")]) < 1.1  # measured 0.90
    assert not unexplained(table).any()
    truth = sim.truth.set_index("constraint").loc[list(problem.constraints)].to_numpy()
    best = find_mode(layout, initial_flat(layout, truth, 1.0), 1.0)
    assert abs(found.log_posterior - best.log_posterior) < 1e-6


@pytest.mark.slow
def test_a_wrong_contact_label_warns_and_flags_the_state():
    # 40 wall samples labelled as floor contact: no mode explains state 8, and the
    # compromise that vertex b makes leaves state 9 misfit too. Searched again, with
    # vertex b and edge 8 (the misfit constraints' own) moved on a grid or to the
    # prior's centre, it finds no better mode; the fit warns and the flags say which
    # states.
    problem = three_data(0, mislabelled=40)
    with pytest.warns(MisfitWarning, match=r"does not explain state 8 \(b-10\): mean"):
        result = fit(problem, "map")
    assert list(result.state_fit.state[result.state_fit.misfit]) == ["8", "9"]
    assert "searched again with vertex b, edge 8 (misfit 8, 9)" in result.mode.message
    assert result.mode.message.endswith("kept: the first")
    flags = check(result).set_index("constraint")
    for name, state in (("b-10", "8"), ("b-8", "9")):
        assert flags.loc[name, "status"] in ("not_converged", "needs_more_demonstration")
        assert f"the fit does not explain state {state} ({name})" in flags.loc[name, "reasons"]
    assert "does not explain" not in flags.loc["j-10", "reasons"]
    # In independent mode the groups are the constraints' data sets.
    with pytest.warns(MisfitWarning, match=r"does not explain the data set of b-10: mean"):
        fit(problem, "map", sharing="independent")


@pytest.mark.slow
def test_a_good_fit_is_not_called_misfit(spindle_map):
    # Seed 0 of the simulated spindle: 16 states, 120 to 1596 samples each.
    _, result = spindle_map
    table = result.state_fit
    assert len(table.state) == 16 and not table.misfit.any()
    assert np.all((table.mean_d2 > 0.7) & (table.mean_d2 < 1.3)), table
    assert "searched again" not in result.mode.message


@pytest.mark.slow
def test_the_command_line_prints_the_misfit_and_writes_it_into_the_flags(tmp_path, capsys):
    from cspace_bayes.cli import main
    from cspace_bayes.task import task_to_toml

    problem = three_data(0, mislabelled=40)
    (tmp_path / "task.toml").write_text(task_to_toml(problem.task))
    problem.demos.frame.to_csv(tmp_path / "data.csv", index=False)
    out = tmp_path / "R"
    args = ["fit", str(tmp_path / "task.toml"), str(tmp_path / "data.csv"), "--out", str(out)]
    assert main([*args, "--method", "map", "--no-report"]) == 0
    assert "warning: the fit does not explain state 8 (b-10): mean" in capsys.readouterr().err
    flags = pd.read_csv(out / "flags.csv").set_index("constraint")
    assert "the fit does not explain state 8 (b-10)" in flags.loc["b-10", "reasons"]
