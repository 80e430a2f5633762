"""MAP and NUTS: exact on noise-free data, near the truth with noise, ArviZ-ready output."""

import dataclasses
import math
import warnings

import arviz as az
import jax
import numpy as np
import pandas as pd
import pytest

from cspace_bayes import build_problem
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.diagnostics import check
from cspace_bayes.errors import ModeNotFoundWarning, UndeterminedWarning
from cspace_bayes.fitting import fit
from cspace_bayes.kcr import kcr_bound
from cspace_bayes.models import MODELS
from cspace_bayes.problem import make_layout
from cspace_bayes.store import save_results
from cspace_bayes.task import Constraint, Feature, Task
from tests.helpers import anchored_differences

NOISE = np.array([0.00076, 0.00076, math.radians(0.15), 0.00076])
# A body vertex on a floor, then the same vertex against a wall (shared vertex "b"),
# with θ swept widely: every parameter is determined.
FLOOR = np.array([0.2, 0.1, -0.011, 0.0, 1.0])
WALL = np.array([-0.12, 0.1, -0.011, 1.0, 0.0])


def small_task(length_scale=1.0):
    model = MODELS["body_vertex_edge"]
    vertex = Feature("body", "vertex", "b")
    return Task(
        name="two-surfaces",
        angle_unit="rad",
        noise_sd=NOISE,
        tolerance_length=0.002,
        tolerance_angle=math.radians(1.0),
        constraints={
            "b-10": Constraint("b-10", model, vertex, Feature("environment", "edge", "10")),
            "b-8": Constraint("b-8", model, vertex, Feature("environment", "edge", "8")),
        },
        states={"2": (), "8": ("b-10",), "9": ("b-8",), "28": ("b-10", "b-8")},
        length_scale=length_scale,
    )


def solve(params, q, coordinate):
    """Move ``coordinate`` (0 = y, 1 = z) of each q so that the constraint holds (φ is affine)."""
    model = MODELS["body_vertex_edge"]
    phi = jax.vmap(model.phi, (0, None))(q, params)
    slope = jax.vmap(jax.grad(model.phi), (0, None))(q, params)[:, coordinate]
    q = q.copy()
    q[:, coordinate] -= np.asarray(phi / slope)
    return q


def small_data(seed, n=150, noise=True, length_scale=1.0):
    rng = np.random.default_rng(seed)
    theta = np.radians(np.linspace(-20, 35, n)) + 0.02 * np.sin(np.arange(n) / 7)
    floor = solve(
        FLOOR, np.column_stack([np.linspace(0, 0.1, n), np.zeros(n), theta, 0 * theta]), 1
    )
    wall = solve(
        WALL, np.column_stack([np.zeros(n), np.linspace(0.3, 0.4, n), theta, 0 * theta]), 0
    )
    approach_floor = floor[:12] + np.array([0, 0.004, 0, 0])  # above the floor: φ > 0
    approach_wall = wall[:12] + np.array([0.004, 0, 0, 0])
    q = np.r_[approach_floor, floor, approach_wall, wall]
    states = ["2"] * 12 + ["8"] * n + ["2"] * 12 + ["9"] * n
    if noise:
        q = q + rng.normal(size=q.shape) * NOISE
    frame = pd.DataFrame({"demo": "D1", "t": np.arange(len(q)) / 120, "state": states})
    for k, c in enumerate(("y", "z", "theta", "delta")):
        frame[c] = q[:, k]
    task = small_task(length_scale)
    return build_problem(task, demonstrations_from_frame(frame, task))


TRUTH = np.array([FLOOR, WALL])


def test_map_recovers_noise_free_data_exactly():
    # The prior pulls the mode by ~1e-3 posterior sd (~1e-6 m); with a negligible prior
    # the mode is the likelihood's maximum, which noise-free data put at the truth.
    result = fit(small_data(0, noise=False, length_scale=1e4), "map")
    np.testing.assert_allclose(result.params, TRUTH, atol=1e-9)
    assert result.mode.success
    assert result.orientation == ("approach", "approach")


def test_laplace_covariance_of_an_indefinite_hessian_flips_its_negative_curvature():
    from cspace_bayes.posterior import laplace_cov

    problem = small_data(1)
    result = fit(problem, "map")
    layout = make_layout(problem)
    cov, sd = laplace_cov(layout, result.mode)
    values, vectors = np.linalg.eigh(result.mode.hessian)
    assert values.min() > 0
    # A mode search stalled on a valley's side: the same Hessian, its flattest curvature negative.
    v = vectors[:, 0]
    saddle = result.mode._replace(hessian=result.mode.hessian - 2 * values[0] * np.outer(v, v))
    assert np.linalg.eigvalsh(saddle.hessian).min() < 0
    cov_saddle, sd_saddle = laplace_cov(layout, saddle)
    assert np.linalg.eigvalsh(cov_saddle).min() > 0
    np.testing.assert_allclose(cov_saddle, cov, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(sd_saddle, sd, rtol=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["joint", "independent"])
def test_map_is_near_the_truth_with_honest_laplace_sd(mode):
    problem = small_data(1)
    result = fit(problem, "map", sharing=mode)
    z = (result.params - TRUTH)[:, :3] / result.sd[:, :3]
    assert np.all(np.abs(z) < 4), z
    if mode == "joint":
        layout = make_layout(problem, mode)
        # flat: (c, d) of vertex b, then (b, alpha) of edges 10 and 8
        flat = np.r_[TRUTH[0, 1:3], TRUTH[0, 0], math.pi / 2, TRUTH[1, 0], 0.0]
        bound = kcr_bound(layout, flat, problem.task.length_scale)
        # The Laplace sd at the estimate is the KCR bound at the truth, to within 10 %.
        np.testing.assert_allclose(result.sd[:, :3], bound.sd[:, :3], rtol=0.1)


@pytest.mark.slow
def test_the_mode_is_found_along_the_valley_of_a_barely_determined_constraint(spindle_map):
    # On the simulated spindle Newton crawls along g-5's long curved valley (decrement
    # about 1e-2 after its 50 steps). The trust region then reaches the mode: decrement
    # under 1e-12, Hessian positive definite. In the anchored coordinates the valley is
    # nearly straight: on seed 0, 51 Newton and 37 trust-region steps, where the flat
    # vector took a run of 500 trust-region steps (the most a run may take) and 70 Newton.
    import re

    from cspace_bayes import posterior

    _, result = spindle_map
    message = result.mode.message
    steps = re.search(r"after (\d+) Newton steps and (\d+) trust", message)
    newton, trust = map(int, steps.groups())
    assert newton > posterior.NEWTON_STEPS and 0 < trust < 100, message
    decrement = float(re.match(r"Newton decrement (\S+) after", message).group(1))
    assert decrement < posterior.NEWTON_DECREMENT and result.mode.success, message
    assert np.linalg.eigvalsh(result.mode.hessian).min() > 0


def test_the_trust_region_refuses_points_where_the_objective_is_not_finite():
    # f = Σ (x − 2√x): minimum at x = 1, NaN (with its gradient and Hessian) for x < 0.
    # Scaled by a stale, too flat Hessian, the first step from (5, 3) lands at x < 0;
    # that point must be refused, not handed to SciPy, which then raised "array must
    # not contain infs or NaNs" (seen on seed 84 of the spindle benchmark).
    import jax.numpy as jnp

    from cspace_bayes.posterior import _trust_region

    def objective(x):
        return jnp.sum(x - 2 * jnp.sqrt(x))

    def grad_hess(x):
        return np.asarray(jax.grad(objective)(x)), np.asarray(jax.hessian(objective)(x))

    start = jnp.array([5.0, 3.0])
    assert not np.isfinite(float(objective(start - 10.0)))
    x, f, steps = _trust_region(objective, grad_hess, start, 0.01 * np.eye(2), 0.0, 200)
    np.testing.assert_allclose(np.asarray(x), [1.0, 1.0], atol=1e-8)
    assert f == pytest.approx(-2.0) and 0 < steps < 200


def test_a_trust_region_run_that_scipy_cannot_finish_ends_at_its_best_point(monkeypatch):
    # SciPy 1.18's trust-exact raises UnboundLocalError from its subproblem when every
    # factorisation of one solve fails (seen on training scene 38, next to two surfaces
    # made one). The run must end at the best point it evaluated, not raise.
    import jax.numpy as jnp

    from cspace_bayes import posterior, trust

    def objective(x):
        return jnp.sum((x - 1.0) ** 2)

    def grad_hess(x):
        return np.asarray(jax.grad(objective)(x)), np.asarray(jax.hessian(objective)(x))

    def failing(fun, u0, jac, hess, **options):
        for u in (u0, u0 + 0.5, u0 + 5.0):  # the second is the best of the three
            fun(u), jac(u), hess(u)
        raise UnboundLocalError("cannot access local variable 'p'")

    monkeypatch.setattr(trust, "minimize", failing)
    start = jnp.array([0.0, 0.0])
    x, f, steps = posterior._trust_region(objective, grad_hess, start, 2 * np.eye(2), 0.0, 50)
    scale = 1 / np.sqrt(2.0)  # u is in coordinates scaled by the Hessian's root
    np.testing.assert_allclose(np.asarray(x), [0.5 * scale] * 2, rtol=1e-12)
    assert f == pytest.approx(float(objective(x))) and steps == 3


def test_map_warns_when_the_mode_search_stops_before_the_mode(monkeypatch):
    from cspace_bayes import posterior

    problem = small_data(1)
    monkeypatch.setattr(posterior, "NEWTON_STEPS", 0)
    monkeypatch.setattr(posterior, "TRUST_STEPS", 0)
    monkeypatch.setattr(posterior, "FOUND_DECREMENT", 0.0)
    with pytest.warns(ModeNotFoundWarning, match=r"not found \(Newton decrement \S+ after 0 "):
        result = fit(problem, "map")
    assert not result.mode.success
    assert np.all(np.isfinite(result.sd))
    monkeypatch.undo()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ModeNotFoundWarning)
        assert fit(problem, "map").mode.success


def test_a_search_whose_steps_run_out_near_the_mode_counts_as_found(monkeypatch):
    from cspace_bayes import posterior

    problem = small_data(1)
    monkeypatch.setattr(posterior, "NEWTON_DECREMENT", 0.0)  # a target never reached
    monkeypatch.setattr(posterior, "TRUST_STEPS", 0)
    found = fit(problem, "map").mode
    assert found.success and "below 1e-04: the mode counts as found)" in found.message
    monkeypatch.setattr(posterior, "FOUND_DECREMENT", 1e-30)
    with pytest.warns(ModeNotFoundWarning, match="not below 1e-30: not found"):
        assert not fit(problem, "map").mode.success


@pytest.mark.slow
def test_nuts_posterior_is_an_arviz_datatree(tmp_path):
    problem = small_data(2)
    result = fit(problem, "nuts", chains=2, draws=300, warmup=300, seed=5)
    post = result.posterior.posterior
    assert set(post.data_vars) == set("bcdef")
    assert post["b"].dims == ("chain", "draw", "constraint")
    assert list(post["constraint"].values) == ["b-10", "b-8"]
    summary = result.summary()
    assert (
        summary[["mean", "sd", "q05", "q95", "r_hat", "ess_bulk", "ess_tail"]].notna().all().all()
    )
    assert (summary.r_hat < 1.05).all() and (summary.ess_bulk > 100).all()
    # Known: a few divergent transitions remain even on this well-posed problem (2 of 600
    # with this seed); the posterior issue tracks removing them.
    assert float(result.posterior.sample_stats["diverging"].mean()) < 0.01
    z = (result.params - TRUTH)[:, :3] / result.sd[:, :3]
    assert np.all(np.abs(z) < 4), z
    # Unit normals in every draw; the posterior agrees with the Laplace approximation.
    np.testing.assert_allclose(np.hypot(post["e"], post["f"]), 1.0)
    laplace = fit(problem, "map")
    np.testing.assert_allclose(result.sd[:, :3], laplace.sd[:, :3], rtol=0.25)
    # ArviZ functions take it as it is, and it survives netCDF.
    az.summary(result.posterior)
    save_results(result, tmp_path / "R")
    again = az.from_netcdf(tmp_path / "R" / "posterior.nc")
    np.testing.assert_array_equal(again.posterior["b"].values, post["b"].values)
    # A seed makes the run repeatable.
    same = fit(problem, "nuts", chains=2, draws=300, warmup=300, seed=5)
    np.testing.assert_array_equal(same.posterior.posterior["c"].values, post["c"].values)


def degenerate_data(seed=0, n=150):
    """The floor swept widely, but the wall touched at one configuration only (20 samples)."""
    rng = np.random.default_rng(seed)
    theta = np.radians(np.linspace(-20, 35, n)) + 0.02 * np.sin(np.arange(n) / 7)
    floor = solve(
        FLOOR, np.column_stack([np.linspace(0, 0.1, n), np.zeros(n), theta, 0 * theta]), 1
    )
    still = np.column_stack([np.zeros(20), np.full(20, 0.35), np.full(20, 0.1), np.zeros(20)])
    wall = solve(WALL, still, 0)
    above, beside = np.array([0, 0.004, 0, 0]), np.array([0.004, 0, 0, 0])  # approach: φ > 0
    q = np.r_[floor[:12] + above, floor, wall[:1] + beside, wall]
    q = q + rng.normal(size=q.shape) * NOISE
    frame = pd.DataFrame(
        {
            "demo": "D1",
            "t": np.arange(len(q)) / 120,
            "state": ["2"] * 12 + ["8"] * n + ["2"] + ["9"] * 20,
        }
    )
    for k, c in enumerate(("y", "z", "theta", "delta")):
        frame[c] = q[:, k]
    task = small_task()
    return build_problem(task, demonstrations_from_frame(frame, task))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["map", "nuts"])
def test_degenerate_data_give_a_wide_posterior_and_a_warning(method):
    problem = degenerate_data()
    settings = {"chains": 2, "draws": 100, "warmup": 100} if method == "nuts" else {}
    with pytest.warns(UndeterminedWarning, match="the data do not determine b-8"):
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*(ess|rhat|R-hat).*")
            result = fit(problem, method, sharing="independent", **settings)
    assert np.isfinite(result.params).all() and np.isfinite(result.sd).all()
    b8 = result.constraints.index("b-8")
    assert result.sd[b8, :3].max() > 0.1  # metres: the prior's scale, not a point value
    assert result.sd[1 - b8, :3].max() < 0.01  # the widely swept floor stays determined
    flags = check(result).set_index("constraint")
    assert flags.loc["b-8", "status"] == "needs_more_demonstration"
    if method == "nuts":
        # In the plain coordinates b-8's posterior is a curved valley, so its features are
        # sampled in a block of their own (cspace_bayes.sampling), whose statistics travel
        # beside the main block's. At its anchor it looks near Gaussian (test_sampling):
        # this fails if the blocks are decided in the anchored coordinates.
        attrs = result.posterior.posterior.attrs
        assert attrs["loose_constraints"] == "b-8"
        assert attrs["loose_features"] == "vertex b-8:b, edge b-8:8"
        assert attrs["main_constraints"] == "b-10"  # the main block's counts spare b-8
        assert "loose_diverging" in result.posterior.sample_stats
        assert "in the block of" not in flags.loc["b-10", "reasons"]


@pytest.mark.parametrize("loose", [True, False])
def test_nuts_does_not_judge_determination_by_a_loose_blocks_spread(monkeypatch, loose):
    """The chains of a loose block do not cover its tube (cspace_bayes.sampling): draws
    that stay near the mode must not hide that the data leave b-8 to the prior."""
    import cspace_bayes.fitting as fit_module
    from cspace_bayes.likelihood import constraint_params
    from cspace_bayes.sampling import Samples

    def tight_draws(layout, mode, length_scale, *, chains, draws, **settings):
        params = np.asarray(constraint_params(layout, mode.flat))
        spread = np.random.default_rng(0).normal(size=(chains, draws, *params.shape))
        stats = {
            prefix + name: np.zeros((chains, draws))
            for prefix in ("", "loose_")
            for name in ("diverging", "energy", "n_steps", "acceptance_rate")
        }
        names = (("vertex b-8:b", "edge b-8:8"), ("b-8",)) if loose else ((), ())
        return Samples(params + 1e-5 * spread, stats, *names)

    monkeypatch.setattr(fit_module, "run_nuts", tight_draws)
    problem = degenerate_data()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = fit(problem, "nuts", sharing="independent", chains=2, draws=50)
    said = [str(w.message) for w in caught if issubclass(w.category, UndeterminedWarning)]
    assert result.sd.max() < 1e-4  # the reported sds are the draws'
    if loose:
        assert len(said) == 1 and "the data do not determine b-8:" in said[0]
        assert "for b-8, sampled apart by chains that do not cover" in said[0]
    else:  # the draws alone say nothing is wide
        assert said == []


def test_a_start_where_two_surfaces_coincide_is_turned_until_finite():
    """Found by the calibration on catalogue scene 1016, where map failed with "Residuals
    are not finite in the initial point": FNS started two constraints of a state on one
    surface, whose noise covariance is then singular. Here: the floor-wall samples in
    the state of both constraints, started with the wall on the floor."""
    import jax.numpy as jnp

    from cspace_bayes.posterior import _residuals_jit, finite_start
    from cspace_bayes.problem import make_layout

    problem = small_data(2)
    frame = problem.demos.frame.copy()
    frame.loc[frame.state == "9", "state"] = "28"  # the wall's samples in state 28
    problem = build_problem(problem.task, demonstrations_from_frame(frame, problem.task))
    layout = make_layout(problem, "joint")
    # vertex b's (c, d), then (b, alpha) of edges 10 and 8: the two edges one line.
    start = np.r_[FLOOR[1:3], FLOOR[0], math.pi / 2, FLOOR[0], math.pi / 2]
    assert not np.isfinite(_residuals_jit(jnp.asarray(start), layout, 1.0)).all()
    moved = finite_start(layout, start, 1.0)
    assert np.isfinite(_residuals_jit(jnp.asarray(moved), layout, 1.0)).all()
    changed = np.flatnonzero(moved != start)
    nv = len(layout.vertices)
    assert set(changed) <= set(2 * nv + 2 * np.arange(len(layout.edges)) + 1)  # normals only
    assert np.abs(moved - start).max() <= 0.5
    np.testing.assert_array_equal(finite_start(layout, moved, 1.0), moved)  # finite: kept


def test_each_part_may_have_its_own_prior_length_scale():
    """The prior's scale per length parameter follows its feature's part; the log prior and
    the information's prior term use each its own."""
    from cspace_bayes.kcr import fisher_information
    from cspace_bayes.posterior import log_prior, prior_scales
    from cspace_bayes.problem import prior_length_scale

    problem = degenerate_data()
    task = dataclasses.replace(problem.task, part_length_scales=(("body", 0.1),))
    layout = make_layout(problem, "independent")
    assert prior_length_scale(problem.task, layout) == 1.0  # no part of its own: one L
    scales = prior_scales(layout, task.prior_scale)
    assert scales == prior_length_scale(task, layout)
    # Vertices (body) first, two lengths each, then each edge's b (environment).
    parts = [f.part for f in layout.vertices for _ in "cd"] + [f.part for f in layout.edges]
    assert scales == tuple(0.1 if p == "body" else 1.0 for p in parts) and "body" in parts
    flat = np.random.default_rng(1).normal(size=layout.size)
    lengths = flat[layout.length_index]
    expected = -0.5 * np.sum((lengths / np.array(scales)) ** 2)
    np.testing.assert_allclose(float(log_prior(layout, flat, scales)), expected, rtol=1e-14)
    extra = fisher_information(layout, flat, scales) - fisher_information(layout, flat, 1.0)
    np.testing.assert_allclose(
        np.diag(extra)[layout.length_index], 1 / np.array(scales) ** 2 - 1.0, atol=1e-9
    )


@pytest.mark.slow
def test_a_parts_own_length_scale_bounds_what_the_data_leave_open():
    """b-8's wall is touched at one configuration: its sds are the prior's (over 0.4 m with
    L = 1 m, test above). With 0.1 m for the body's and the environment's features they
    are bounded by that instead, the flags say so, and the floor's b-10 is as before."""
    problem = degenerate_data()
    parts = (("body", 0.1), ("environment", 0.1))
    problem = dataclasses.replace(
        problem, task=dataclasses.replace(problem.task, part_length_scales=parts)
    )
    with pytest.warns(UndeterminedWarning, match="the data do not determine b-8"):
        result = fit(problem, "map", sharing="independent")
    b8, b10 = result.constraints.index("b-8"), result.constraints.index("b-10")
    assert 0.04 < result.sd[b8, :3].min() and result.sd[b8, :3].max() < 0.1  # measured 63-86 mm
    assert result.sd[b10, :3].max() < 0.006  # measured 2.9-5.2 mm, as with L = 1 m
    assert "prior's 0.1 m" in check(result).set_index("constraint").loc["b-8", "reasons"]
    attrs = result.posterior["posterior"].attrs
    assert attrs["body_length_scale"] == attrs["environment_length_scale"] == 0.1
    assert "0.1 m for the body's features, 0.1 m for the environment's" in attrs["prior"]


def test_the_anchored_coordinates_carry_the_gradient_and_hessian_exactly():
    # The mode search steps in the anchored coordinates: b = s + g_k(q̄_k; c, d, α). Its
    # gradient and Hessian there come from the flat vector's by the chain rule with the
    # map's own second derivatives; they must be those of the objective composed with
    # the map, also away from the mode (where the second-derivative term matters).
    import jax.numpy as jnp

    from cspace_bayes.anchors import from_anchored, make_anchors, to_anchored
    from cspace_bayes.likelihood import constraint_params
    from cspace_bayes.posterior import (
        _anchor_chain,
        _anchored_grad_hess,
        _objective_grad_hess,
        initial_flat,
    )

    problem = small_data(1)  # the other tests' problem: their compiled functions
    layout = make_layout(problem)
    anchors = make_anchors(layout)
    assert anchors.anchor_of == (0, 1)  # each edge at its one constraint's samples
    flat = initial_flat(layout, np.r_[FLOOR, WALL].reshape(2, 5), 1.0) + 0.05
    y = jnp.asarray(to_anchored(layout, anchors, flat))
    np.testing.assert_allclose(np.asarray(from_anchored(layout, anchors, y)), flat, atol=1e-15)
    # s = −φ_k(q̄_k): minus the anchor constraint's residual at its samples' mean
    params = constraint_params(layout, jnp.asarray(flat))
    for e, k in enumerate(anchors.anchor_of):
        residual = float(layout.models[k].phi(anchors.anchor_q[e], params[k]))
        assert float(y[layout.offset_index[e]]) == pytest.approx(-residual, abs=1e-15)

    gradient, hessian = _anchored_grad_hess(layout, anchors, y, 1.0)  # what find_mode uses
    g = _objective_grad_hess(from_anchored(layout, anchors, y), layout, 1.0)[0]
    curvature = np.asarray(_anchor_chain(layout, anchors, y, g)[1])
    numeric_g, numeric_h = anchored_differences(layout, anchors, y)
    np.testing.assert_allclose(gradient, numeric_g, rtol=1e-5, atol=1e-5 * np.abs(gradient).max())
    big = np.abs(hessian).max()
    np.testing.assert_allclose(hessian, numeric_h, rtol=1e-5, atol=1e-6 * big)
    assert np.abs(curvature).max() > 1e-3 * big  # away from the mode the term matters
