"""Two constraints of a state that have become one surface: the test, the features a
restart moves, and the search that leaves such a point."""

import dataclasses
import warnings

import jax
import numpy as np
import pandas as pd
import pytest

import cspace_bayes.search as search_module
from cspace_bayes import build_problem
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.dependence import (
    DEPENDENT_SINGULAR,
    dependence,
    dependent_text,
    one_surface,
    weaker_features,
)
from cspace_bayes.diagnostics import check
from cspace_bayes.errors import DependentWarning
from cspace_bayes.fitting import fit
from cspace_bayes.likelihood import log_likelihood, state_gradients
from cspace_bayes.posterior import Mode, _objective_grad_hess, find_mode, initial_flat, laplace_cov
from cspace_bayes.problem import make_layout
from cspace_bayes.robust import Robust, initial_nuisance, log_width, model_log_likelihood
from cspace_bayes.search import search_mode
from tests.test_posterior import FLOOR, NOISE, WALL, small_task, solve

TRUTH = np.array([FLOOR, WALL])


def corner_data(seed=0, with_wall=True):
    """The floor (state 8, 150 samples), the wall (9, 100; none unless ``with_wall``) and the
    corner between them (28: vertex b on both, θ swept over 20°, 30 samples)."""
    rng = np.random.default_rng(seed)
    theta = np.radians(np.linspace(-20, 35, 150))
    floor = solve(
        FLOOR, np.column_stack([np.linspace(0, 0.1, 150), 0 * theta, theta, 0 * theta]), 1
    )
    theta = np.radians(np.linspace(-20, 35, 100))
    wall = solve(
        WALL, np.column_stack([0 * theta, np.linspace(0.3, 0.4, 100), theta, 0 * theta]), 0
    )
    theta = np.radians(np.linspace(-10, 10, 30))
    corner = np.column_stack([0 * theta, 0 * theta, theta, 0 * theta])
    for _ in range(3):  # on both: the wall fixes y, the floor z
        corner = solve(FLOOR, solve(WALL, corner, 0), 1)
    if not with_wall:
        wall = wall[:0]
    q = np.r_[floor, wall, corner]
    q = q + rng.normal(size=q.shape) * NOISE
    frame = pd.DataFrame({"demo": "D1", "t": np.arange(len(q)) / 120})
    frame["state"] = ["8"] * 150 + ["9"] * len(wall) + ["28"] * 30
    for k, c in enumerate(("y", "z", "theta", "delta")):
        frame[c] = q[:, k]
    task = small_task()
    return build_problem(task, demonstrations_from_frame(frame, task))


def on_the_floor(flat, tilt=1e-5):
    """``flat`` with edge 8 (the wall) moved onto edge 10 (the floor), its normal
    turned by ``tilt``: the corner's two constraints one surface."""
    x = np.array(flat, dtype=np.float64)
    x[4], x[5] = x[2], x[3] + tilt
    return x


@pytest.mark.slow
def test_a_state_whose_surfaces_cross_is_independent_and_one_surface_is_not():
    layout = make_layout(corner_data())
    truth = initial_flat(layout, TRUTH, 1.0)
    table = dependence(layout, truth)
    # the only state with two constraints; the floor's and the wall's whitened
    # gradients (e, f, lever arm in θ) are far from parallel
    assert list(table.state) == ["28"] and table.constraints[0] == (0, 1)
    assert table.samples[0] == 30 and not table.dependent.any()
    # the singular value is that of the stacked unit gradients, sample by sample
    units = []
    for k, params in enumerate(TRUTH):
        model = layout.models[k]
        g = np.asarray(jax.vmap(jax.grad(model.phi), (0, None))(layout.groups[-1].q, params))
        g = g * np.sqrt(layout.noise_var)
        units.append(g / np.linalg.norm(g, axis=1, keepdims=True))
    smallest = np.linalg.svd(np.stack(units, axis=1), compute_uv=False)[:, -1]
    assert table.singular[0] == pytest.approx(np.median(smallest), rel=1e-9)
    assert table.singular[0] > 0.5
    # the general path (any model, JAX's ∂φ/∂q) gives the same as the linear forms'
    general = make_layout(corner_data(), fast=False)
    assert layout.batches is not None and general.batches is None
    for a, b in zip(state_gradients(layout, truth), state_gradients(general, truth), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    assert dependence(general, truth).singular[0] == pytest.approx(table.singular[0], rel=1e-12)
    # the wall on the floor: one surface, the singular value about tilt / √2
    table = dependence(layout, on_the_floor(truth))
    assert table.dependent[0] and table.singular[0] < 1e-5 < DEPENDENT_SINGULAR
    assert dependent_text(table, layout.constraints) == ["b-10 and b-8 (state 28)"]
    # b-8 has fewer samples (130 against 180) and shares vertex b: edge 8 moves
    assert weaker_features(layout, table) == ([], [1])
    assert weaker_features(layout, dependence(layout, truth)) == ([], [])
    # independent mode has no state of two constraints
    apart = make_layout(corner_data(), "independent")
    assert len(dependence(apart, initial_flat(apart, TRUTH, 1.0)).state) == 0


def floor_alone(problem):
    """``problem`` with state 28 declared as the floor's contact alone: no b-8, no edge 8."""
    states = {**problem.task.states, "28": ("b-10",)}
    return build_problem(dataclasses.replace(problem.task, states=states), problem.demos)


@pytest.mark.slow
def test_one_surface_takes_the_state_of_a_dependent_pair_as_its_stronger_surface():
    problem = corner_data(with_wall=False)
    layout = make_layout(problem)
    truth = initial_flat(layout, TRUTH, 1.0)
    assert one_surface(layout, dependence(layout, truth)) is layout  # nothing dependent
    x = on_the_floor(truth)
    pairs = dependence(layout, x)
    reduced = one_surface(layout, pairs)
    # b-8 has fewer samples (30 against 180): state 28 keeps b-10 alone; the same
    # constraints, features and flat vector
    assert [(g.label, g.constraints) for g in reduced.groups] == [("8", (0,)), ("28", (0,))]
    assert reduced.constraints == layout.constraints and reduced.size == layout.size
    # the likelihood is that of the task whose state 28 is the floor's contact alone
    alone = floor_alone(problem)
    want = float(log_likelihood(make_layout(alone), x[:4]))
    assert float(log_likelihood(reduced, x)) == pytest.approx(want, rel=1e-12)
    assert float(log_likelihood(layout, x)) != pytest.approx(want, rel=1e-3)
    # and so is the robust likelihood's, whose floor samples next to the corner keep the
    # corner, now one surface, as their alternative
    spec = Robust(
        True, (True, True, True, False), log_width(problem.q, problem.noise_sd, [0, 1, 2])
    )
    robust = one_surface(make_layout(problem, robust=spec), pairs)
    nuisance = initial_nuisance(spec)
    want = float(model_log_likelihood(make_layout(alone, robust=spec), np.r_[x[:4], nuisance]))
    assert float(model_log_likelihood(robust, np.r_[x, nuisance])) == pytest.approx(want, rel=1e-12)
    keys = {key for block in robust.robust_samples.blocks for key, _ in block.runs}
    assert keys == {((0,), None), ((0,), (0,))}


@pytest.mark.slow
def test_laplace_sds_at_a_dependent_pair_take_its_state_as_one_surface():
    # The wall on the floor, the wall without data of its own: the corner's two residuals
    # differ by almost nothing, which the first-order likelihood takes as measured almost
    # exactly, pinning edge 8 to the floor and the floor's own features beyond their data.
    problem = corner_data(with_wall=False)
    layout = make_layout(problem)
    x = on_the_floor(initial_flat(layout, TRUTH, 1.0))
    pairs = dependence(layout, x)
    mode = Mode(x, np.asarray(_objective_grad_hess(x, layout, 1.0)[1]), True, "", 0, 0.0)
    pinned = laplace_cov(layout, mode)[1]
    sd = laplace_cov(layout, mode, pairs, 1.0)[1]
    assert pinned[1, 0] < 1e-3 < 0.999 < sd[1, 0] < 1.001  # b-8's b: edge 8 left to the prior
    assert sd[0, 0] > 3 * pinned[0, 0]  # b-10's b: its data's, not the pin's
    # b-10's sds are those of the task whose state 28 is the floor's contact alone
    alone = make_layout(floor_alone(problem))
    hessian = np.asarray(_objective_grad_hess(x[:4], alone, 1.0)[1])
    want = laplace_cov(alone, Mode(x[:4], hessian, True, "", 0, 0.0))[1]
    np.testing.assert_allclose(sd[:1], want, rtol=1e-9)
    with pytest.raises(ValueError, match="length_scale"):
        laplace_cov(layout, mode, pairs)


@pytest.mark.slow
def test_the_search_leaves_a_point_where_two_surfaces_are_one(monkeypatch):
    # As on seeds 12 and 16 of the simulated spindle (cspace_bayes.dependence): the
    # first search stops where two constraints of a state are one surface, with a
    # log posterior (here made) higher than the mode's. The search starts again with
    # the weaker constraint's own feature moved, and keeps the mode without the pair.
    # Without the wall's own data the corner fixes only a point of edge 8, so the
    # floor through it fits the data as well as the wall (no state misfit) and the
    # mode is the line through that point that the prior on b likes best.
    problem = corner_data(with_wall=False)
    layout = make_layout(problem)
    start = initial_flat(layout, TRUTH, 1.0)
    best = find_mode(layout, start, 1.0)
    stuck = best._replace(flat=on_the_floor(best.flat), log_posterior=best.log_posterior + 50)
    calls = []

    def first_stuck(layout, start, length_scale):
        calls.append(np.array(start))
        return stuck if len(calls) == 1 else find_mode(layout, start, length_scale)

    monkeypatch.setattr(search_module, "find_mode", first_stuck)
    found, table, _ = search_mode(layout, start, 1.0)
    assert len(calls) == 5  # the first search, then four restarts
    # the first-order distance fails at such a point, so state 28 also looks misfit
    # there, and the misfit states' features move too
    assert "(log posterior -46.4235, a dependent pair); searched again with " in found.message
    want = "(misfit 28; dependent b-10 and b-8 (state 28)); moved on a grid from the start: "
    assert want in found.message
    assert "kept: log posterior -96.4235" in found.message
    assert found.log_posterior == pytest.approx(best.log_posterior, abs=1e-9)
    np.testing.assert_allclose(found.flat[:4], best.flat[:4], atol=1e-7)
    # edge 8: the same line, its normal either way, b at 0. Neither is determined (the
    # Laplace sds are the prior's: 1 m for b, 4.3 rad for the angle), so they agree
    # only as far as the search's precision goes (a Newton decrement of 1e-12 leaves
    # about 1e-6 sd): measured up to 1.5e-6 rad and 4e-7 m, as the rounding goes.
    turn = (found.flat[5] - best.flat[5] + np.pi / 2) % np.pi - np.pi / 2
    assert abs(turn) < 1e-5 and abs(found.flat[4]) < 1e-5 and abs(best.flat[4]) < 1e-5
    assert not dependence(layout, found.flat).dependent.any() and not table.misfit.any()


@pytest.mark.slow
def test_a_fit_whose_surfaces_stay_one_warns(monkeypatch):
    problem = corner_data(with_wall=False)
    layout = make_layout(problem)
    best = find_mode(layout, initial_flat(layout, TRUTH, 1.0), 1.0)
    stuck = best._replace(flat=on_the_floor(best.flat))
    monkeypatch.setattr(search_module, "find_mode", lambda *args: stuck)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = fit(problem, "map")
    dependent = [w for w in caught if w.category is DependentWarning]
    assert len(dependent) == 1
    assert "b-10 and b-8 (state 28) are one C-surface at their data" in str(dependent[0].message)
    assert "kept: the first" in result.mode.message
    assert list(result.dependence.dependent) == [True]
    flags = check(result, advise_flagged=False).set_index("constraint")
    for name in ("b-10", "b-8"):
        assert flags.status[name] != "ok"
        assert "at the mode, b-10 and b-8 (state 28) are one C-surface" in flags.reasons[name]
        assert "the Laplace sds take that state as one surface" in flags.reasons[name]
    assert "the Laplace sds take each such state as one surface" in str(dependent[0].message)
    assert result.sd[1, 0] > 0.5  # b-8's b: no data reach edge 8 where the corner is one surface
    # state 28 looks misfit there too (the first-order distance fails), and edge 8's
    # normal, which the corner leaves to the prior, is undetermined
    names = {w.category.__name__ for w in caught}
    assert "MisfitWarning" in names
    assert names <= {"DependentWarning", "MisfitWarning", "UndeterminedWarning"}


@pytest.mark.slow
def test_a_robust_fit_whose_surfaces_stay_one_takes_the_state_as_one_surface(monkeypatch):
    # The robust search made to end with the wall on the floor and the corner's two
    # surfaces judged one (on all its samples: at this point the mixture itself explains
    # the corner by the floor alone, so the samples it keeps hold no pair): map's
    # Laplace sds are those of the robust posterior with state 28 as the floor's contact
    # alone, at the same point.
    import cspace_bayes.fitting as fitting_module
    from cspace_bayes.fitting import robust_settings
    from cspace_bayes.misfit import state_fit
    from cspace_bayes.robust import explained_layout

    plain = corner_data(with_wall=False)
    task = dataclasses.replace(plain.task, robust=True, noise_scales="inferred")
    problem = build_problem(task, plain.demos)
    spec = robust_settings(problem)
    layout = make_layout(problem, robust=spec)
    x = np.r_[on_the_floor(initial_flat(layout, TRUTH, 1.0)), initial_nuisance(spec)]
    stuck = Mode(x, np.asarray(_objective_grad_hess(x, layout, 1.0)[1]), True, "", 0, 0.0)
    assert not dependence(explained_layout(layout, x), x[: layout.size]).dependent.any()
    pairs = dependence(make_layout(problem), x[: layout.size])
    assert list(pairs.dependent) == [True]
    found = (stuck, state_fit(make_layout(problem), x[: layout.size]), pairs)
    monkeypatch.setattr(fitting_module, "robust_mode", lambda *args: found)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = fit(problem, "map")
    assert result.sd[1, 0] > 0.5  # b-8's b: no data reach edge 8 where the corner is one
    alone = make_layout(floor_alone(problem), robust=spec)
    y = np.r_[x[:4], x[layout.size :]]
    mode = Mode(y, np.asarray(_objective_grad_hess(y, alone, 1.0)[1]), True, "", 0, 0.0)
    np.testing.assert_allclose(result.sd[:1], laplace_cov(alone, mode)[1], rtol=1e-6)
    flags = check(result, advise_flagged=False).set_index("constraint")
    assert "the Laplace sds take that state as one surface" in flags.reasons["b-8"]
