"""Unit tests on the small floor-wall scene (two constraints sharing one vertex, 324
samples): the KCR bound, FNS, the projection, the advice, denoising and the report, each
on a problem of its own size, with no whole scene fitted."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import cspace_bayes as cb
from cspace_bayes.fns import fns_params
from cspace_bayes.kcr import kcr_bound
from cspace_bayes.models import MODELS
from cspace_bayes.posterior import initial_flat
from cspace_bayes.problem import make_layout
from cspace_bayes.projection import project
from cspace_bayes.report import report_html
from cspace_bayes.simulate import FLOOR_WALL_TRUTH, example_problem, simulate_floor_wall

TRUTH = np.array(list(FLOOR_WALL_TRUTH.values()))


@pytest.fixture(scope="module")
def map_fit():
    return cb.fit(example_problem(seed=7), "map")


def _bound(copies=1, sharing="joint"):
    """The KCR bound of the noise-free scene, its demonstration repeated ``copies`` times."""
    sim = simulate_floor_wall(noise=False)
    frame = pd.concat(
        [sim.demonstrations.assign(demo=f"D{k}") for k in range(copies)], ignore_index=True
    )
    problem = cb.build_problem(sim.task, cb.demonstrations_from_frame(frame, sim.task))
    layout = make_layout(problem, sharing)
    return kcr_bound(layout, initial_flat(layout, TRUTH, 1.0), problem.task.length_scale)


def _oriented(params, truth):
    """``params`` with (b, e, f) flipped where its normal points away from the truth's."""
    return params if params[3:] @ truth[3:] > 0 else params * np.array([-1, 1, 1, -1, -1])


def test_the_kcr_bound_falls_as_one_over_root_n():
    # The demonstration shown four times: four times the Fisher information of the data,
    # so half the sds (the prior's 1/L² is about 1e-5 of the data's information here).
    coarse, fine = _bound(1), _bound(4)
    np.testing.assert_allclose(fine.sd[:, :3] / coarse.sd[:, :3], 0.5, rtol=1e-3)
    np.testing.assert_allclose(fine.angle_sd / coarse.angle_sd, 0.5, rtol=1e-3)
    assert np.all(coarse.sd[:, :3] < 0.01)  # millimetres, as the swept data allow


def test_fns_recovers_noise_free_data_exactly_and_noisy_data_near_the_bound():
    model = MODELS["body_vertex_edge"]
    clean = example_problem(noise=False)
    for m, truth in enumerate(TRUTH):
        got = _oriented(fns_params(model, clean.q[clean.data_set(m)], clean.noise_sd), truth)
        np.testing.assert_allclose(got, truth, atol=1e-9)
    # FNS fits each constraint on its own data set: the independent bound is its limit.
    bound = _bound(1, "independent")
    for seed in range(3):
        noisy = example_problem(seed=seed)
        for m, truth in enumerate(TRUTH):
            got = fns_params(model, noisy.q[noisy.data_set(m)], noisy.noise_sd)
            error = np.abs(_oriented(got, truth) - truth)[:3]
            assert np.all(error < 4 * bound.sd[m, :3]), (seed, m, error / bound.sd[m, :3])


def test_the_projection_lands_on_both_surfaces_and_moves_least_in_the_noise_metric(rng):
    model = MODELS["body_vertex_edge"]
    params = jnp.asarray(TRUTH)

    def residual(x):
        return jnp.stack([model.phi(x, params[0]), model.phi(x, params[1])])

    corner = np.array([-0.12 - 0.1, 0.2 + 0.011, 0.0, 0.0])  # the vertex in the corner
    assert np.allclose(residual(jnp.asarray(corner)), 0.0, atol=1e-12)
    noise = np.diag(np.array([0.00076, 0.00076, math.radians(0.15), 0.00076]) ** 2)
    for _ in range(5):
        q = corner + rng.normal(size=4) * np.sqrt(np.diag(noise))
        x, r = project(residual, jnp.asarray(q), jnp.asarray(noise))
        assert np.all(np.abs(np.asarray(r)) < 1e-10)
        # No other point of the intersection near x is closer to q in the metric Σ⁻¹.
        g = np.asarray(jax.jacfwd(residual)(x))
        along = np.linalg.svd(g)[2][-2:]  # the intersection's tangent directions
        d = np.asarray(x) - q
        gradient = along @ np.linalg.solve(noise, d)
        assert np.all(np.abs(gradient) < 1e-6 * np.linalg.norm(np.linalg.solve(noise, d)))


def test_advice_names_a_motion_whose_predicted_sds_meet_the_tolerance(map_fit):
    advice = cb.advise(map_fit, ["b-10"])["b-10"]
    assert advice.variable == "theta" and advice.lo < advice.hi and advice.seconds > 0
    assert advice.text.startswith("vary theta from ")
    assert max(advice.predicted_sd) <= map_fit.problem.task.tolerance_length
    assert max(advice.predicted_sd) < map_fit.sd[0, :3].max()  # better than now


def test_denoised_samples_lie_on_their_surfaces_and_free_ones_pass_through(map_fit):
    sim = simulate_floor_wall(seed=7)
    table, _ = cb.denoise(sim.task, sim.demonstrations, map_fit.posterior, n_draws=8)
    assert len(table) == len(sim.demonstrations)
    free = table.state == "2"
    assert (table.status[free] == "free").all()
    np.testing.assert_array_equal(table.y_denoised[free], table.y[free])
    on = table[~free]
    assert (on.status == "projected").all()
    model = MODELS["body_vertex_edge"]
    for m, label in enumerate(("8", "9")):  # each contact state's one constraint
        rows = on[on.state == label]
        q = rows[["y_denoised", "z_denoised", "theta_denoised", "delta_denoised"]].to_numpy()
        phi = jax.vmap(model.phi, (0, None))(jnp.asarray(q), jnp.asarray(map_fit.params[m]))
        # The mean over draws of points on nearby surfaces: within the surface's sd.
        assert np.abs(np.asarray(phi)).max() < 3 * map_fit.sd[m, 0] + 1e-4
    assert on.distance.median() < 3  # moved by about the noise


def test_the_report_has_table_one_figures_and_flags_for_each_constraint(map_fit):
    page = report_html(map_fit)
    assert page.startswith("<!DOCTYPE html>") and 'content="cspace-bayes"' in page
    for name in ("b-10", "b-8"):
        assert f">{name}<" in page
    assert page.count("<img") >= 2 * 2  # residuals and a pair plot per flagged constraint
    assert "needs_more_demonstration" in page and "vary theta" in page


def test_the_posterior_states_its_prior(map_fit):
    attrs = map_fit.posterior["posterior"].attrs
    assert attrs["length_scale"] == map_fit.task.length_scale == 1.0
    assert attrs["prior"].startswith("c, d ~ N(0, L^2) per vertex and b ~ N(0, L^2) per edge")
    assert "with L = 1 m;" in attrs["prior"] and "body_length_scale" not in attrs


def test_the_geometry_figure_draws_each_feature_in_its_frame(map_fit):
    from cspace_bayes.report import geometry_figure

    fig, left_out = geometry_figure(map_fit)
    assert left_out == []
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["environment (world frame)", "body (its frame)"]
    world, body = fig.axes
    # Edges 10 and 8 in the world (estimate and 40 draws each); vertex b on the body.
    labels = {t.get_text() for t in world.texts}
    assert labels == {"edge 10", "edge 8"} and {t.get_text() for t in body.texts} == {"b"}
    estimates = map_fit.estimates()
    lines = [line for line in world.lines if line.get_gid() == "estimate"]
    assert len(lines) == 2
    for line, name in zip(lines, ("b-10", "b-8"), strict=True):  # the data sets' order
        p = np.column_stack(line.get_data()) / 1e3  # each estimate's edge: n·p = b
        n = estimates.loc[name, ["e", "f"]].to_numpy(dtype=float)
        np.testing.assert_allclose(p @ n, estimates.loc[name, "b"], atol=1e-12)
    page = report_html(map_fit)
    assert "<h2>The fitted geometry</h2>" in page and "draws from the posterior" in page


def test_a_one_chain_posterior_that_did_not_converge_says_why_it_has_no_rank_plot(map_fit):
    # map's posterior is one chain of Laplace draws; rank and trace plots need two or more
    # (arviz-plots raises on one), so the report leaves them out with a sentence.
    flags = map_fit.flags.assign(status="not_converged")
    page = report_html(dataclasses.replace(map_fit, flags=flags))
    assert page.count("Rank and trace plots compare chains") == 2
    assert page.count("<img") == 4  # the state timeline, the geometry, two residual figures


STATUSES = ("ok", "needs_more_demonstration", "not_converged", "check_samples", "unchecked")


@pytest.mark.slow
@pytest.mark.parametrize("method", ["tls", "map", "nuts"])
def test_every_method_and_status_gives_a_report_and_no_traceback(method, map_fit):
    """Whatever a constraint's status, the report is made for every method's posterior
    (none for tls, one chain of Laplace draws for map, two chains for nuts): a figure that
    needs two or more chains is left out of a one-chain posterior with a sentence."""
    if method == "map":
        result = map_fit
    else:
        options = {"chains": 2, "draws": 60, "warmup": 60} if method == "nuts" else {}
        result = cb.fit(example_problem(seed=7), method, **options)
    for status in STATUSES:
        page = report_html(dataclasses.replace(result, flags=result.flags.assign(status=status)))
        assert page.rstrip().endswith("</html>") and page.count(status) >= 2
        one_chain = method == "map" and status == "not_converged"
        assert ("Rank and trace plots compare chains" in page) == one_chain
