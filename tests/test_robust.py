"""The robust likelihood: its parts, its limits, and what it finds on corrupted data."""

import math

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from cspace_bayes.corruption import corrupt
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.fitting import robust_settings, starting_estimates
from cspace_bayes.likelihood import constraint_params, log_likelihood
from cspace_bayes.posterior import find_mode, initial_flat, laplace_cov, log_posterior
from cspace_bayes.problem import build_problem, make_layout
from cspace_bayes.robust import (
    SCALE_PRIOR_SD,
    Robust,
    alternative_labels,
    component_terms,
    likelihood_and_responsibilities,
    log_width,
    model_log_likelihood,
    nuisance_values,
    responsibilities,
)
from cspace_bayes.sample_results import NOISE_COLUMNS, SAMPLE_COLUMNS
from cspace_bayes.simulate import FLOOR_WALL_TRUTH, simulate_floor_wall
from tests.helpers import anchored_differences

USED = np.array([0, 1, 2])  # floor-wall uses no head: delta's scale is not inferred


def _problem(sim):
    return build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))


def _spec(problem, mixture=True, scales=True):
    return Robust(
        mixture, (scales, scales, scales, False), log_width(problem.q, problem.noise_sd, USED)
    )


def _truth_flat(layout):
    """The flat vector of the floor-wall truth: vertex b, edges 10 and 8."""
    b10, b8 = FLOOR_WALL_TRUTH["b-10"], FLOOR_WALL_TRUTH["b-8"]
    return np.array(
        [b10[1], b10[2], b10[0], math.atan2(b10[4], b10[3]), b8[0], math.atan2(b8[4], b8[3])]
    )


@pytest.fixture(scope="module")
def clean():
    return _problem(simulate_floor_wall(seed=3))


def test_alternatives_are_across_the_nearest_transition():
    demo = np.array(["a"] * 7)
    state = np.array(["1", "2", "2", "2", "2", "3", "3"])
    # Run "2" (rows 1-4): rows 1-2 are nearer the transition before, rows 3-4 after.
    assert alternative_labels(demo, state).tolist() == ["2", "1", "1", "3", "3", "2", "2"]
    # A demonstration boundary is no transition.
    demo = np.array(["a", "a", "b", "b"])
    assert alternative_labels(demo, np.array(["1", "1", "2", "2"])).tolist() == [""] * 4


def test_without_mixture_or_scales_it_is_the_plain_likelihood_up_to_a_constant(clean):
    plain = make_layout(clean)
    robust = make_layout(clean, robust=_spec(clean, mixture=False, scales=False))
    x0 = _truth_flat(plain)
    x1 = x0 + np.array([0.002, -0.001, 0.001, 0.01, -0.002, 0.02])
    gaps = [
        float(model_log_likelihood(robust, jnp.asarray(x)) - log_likelihood(plain, jnp.asarray(x)))
        for x in (x0, x1)
    ]
    # The constant: each sample's k (log W - log(2 pi)/2); 150 samples of 1 constraint each.
    expected = 300 * (robust.robust.log_width - 0.5 * math.log(2 * math.pi))
    np.testing.assert_allclose(gaps, expected, rtol=1e-10)


def test_at_the_stated_noise_the_scales_change_nothing(clean):
    fixed = make_layout(clean, robust=_spec(clean, mixture=False, scales=False))
    free = make_layout(clean, robust=_spec(clean, mixture=False, scales=True))
    x = _truth_flat(fixed)
    a = model_log_likelihood(fixed, jnp.asarray(x))
    b = model_log_likelihood(free, jnp.asarray(np.r_[x, 0.0, 0.0, 0.0]))
    assert float(a) == pytest.approx(float(b), rel=1e-12)
    # Twice the noise: D² falls fourfold, and the density's normalisation pays log 2 per
    # sample (one constraint each, so one normal direction).
    terms = component_terms(free, jnp.asarray(np.r_[x, np.log(2.0) * np.ones(3)]))[1]
    plain = component_terms(fixed, jnp.asarray(x))[1]
    np.testing.assert_allclose(terms, plain / 4, rtol=1e-10)


def _custom_alternatives(layout):
    """Alternatives of every kind, in turn: none, the other wall, both walls (sharing a
    constraint with the label), free space."""
    kinds = [None, (1,), (0, 1), ()]
    return [[kinds[i % 4] for i in range(len(g.q))] for g in layout.groups]


def test_the_fast_derivatives_are_those_of_the_likelihood(clean):
    import jax

    from cspace_bayes.likelihood import squared_distances
    from cspace_bayes.robust import robust_derivatives, robust_samples

    layout = make_layout(clean, robust=_spec(clean))
    layout = layout.replace(robust_samples=robust_samples(layout, _custom_alternatives(layout)))
    # a block for the samples without an alternative, one for those with
    assert any(b.has_alternative for b in layout.robust_samples.blocks)
    rng = np.random.default_rng(1)
    x = np.r_[_truth_flat(layout), 0.1, -0.2, 0.05, np.log(0.05), np.log(0.02)]
    x = jnp.asarray(x + 1e-3 * rng.standard_normal(x.shape))
    gradient, hessian = robust_derivatives(layout, x)
    # the mode search's values come from the program of the responsibilities
    value, p, _ = likelihood_and_responsibilities(layout, x)
    assert float(value) == pytest.approx(float(model_log_likelihood(layout, x)), rel=1e-12)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, rtol=1e-12)
    expected = jax.jit(jax.grad(model_log_likelihood, argnums=1))(layout, x)
    np.testing.assert_allclose(gradient, expected, rtol=1e-9, atol=1e-9 * abs(expected).max())
    # the Hessian against central differences of that (exact) gradient
    step = 1e-6
    columns = [
        (
            robust_derivatives(layout, x.at[j].add(step))[0]
            - robust_derivatives(layout, x.at[j].add(-step))[0]
        )
        / (2 * step)
        for j in range(len(x))
    ]
    expected = np.array(columns).T
    np.testing.assert_allclose(hessian, expected, rtol=1e-5, atol=1e-6 * abs(expected).max())
    np.testing.assert_allclose(
        hessian, np.asarray(hessian).T, rtol=1e-12, atol=1e-12 * abs(expected).max()
    )
    # the distances come back in the order of the groups, whatever the blocks
    stated = x.at[6:9].set(0.0)  # the noise scales at 1
    _, d2 = jax.jit(component_terms)(layout, stated)
    plain = np.concatenate(squared_distances(make_layout(clean), stated[:6]))
    np.testing.assert_allclose(d2, plain, rtol=1e-10)


def test_a_glitch_is_called_a_glitch_and_clean_samples_are_not(clean):
    layout = make_layout(clean, robust=_spec(clean))
    q = clean.q.copy()
    x = np.r_[_truth_flat(layout), 0.0, 0.0, 0.0, np.log(0.01), np.log(0.01)]
    p, d2 = responsibilities(layout, x)
    assert p.shape == (len(d2), 3)
    assert (1 - p[:, 0]).max() < 0.5 and np.median(d2) < 2
    # One sample 20 noise sds off its surface.
    q[50, 1] += 20 * clean.noise_sd[1]
    demos = clean.demos
    bad = build_problem(clean.task, type(demos)(demos.frame, q, demos.has_delta, demos.source))
    p, _ = responsibilities(make_layout(bad, robust=_spec(bad)), x)
    order = np.concatenate([s.samples for s in bad.states])
    glitched = int(np.flatnonzero(order == 50)[0])
    assert p[glitched, 0] < 0.01  # a glitch, or free space across a transition
    assert (1 - np.delete(p[:, 0], glitched)).max() < 0.5


def test_the_anchored_steps_carry_the_nuisance_parameters_through(clean):
    # The mode search's anchored maps are compiled for the plain layout (the features);
    # with the nuisance parameters free, they pass through, and the gradient and Hessian
    # in the anchored coordinates must still be those of the robust objective composed
    # with the map, in every coordinate, the nuisance parameters' too.
    from cspace_bayes.anchors import make_anchors, to_anchored
    from cspace_bayes.posterior import _anchored_grad_hess, _to_flat

    layout = make_layout(clean, robust=_spec(clean))
    anchors = make_anchors(layout)
    rng = np.random.default_rng(2)
    x = np.r_[_truth_flat(layout) + 0.01 * rng.standard_normal(6), 0.1, -0.2, 0.05, -3.0, -4.0]
    y = to_anchored(layout, anchors, x)
    np.testing.assert_array_equal(y[layout.size :], x[layout.size :])
    np.testing.assert_allclose(_to_flat(layout, anchors, y), x, rtol=0, atol=1e-15)

    gradient, hessian = _anchored_grad_hess(layout, anchors, y, 1.0)
    numeric_g, numeric_h = anchored_differences(layout, anchors, y)
    np.testing.assert_allclose(gradient, numeric_g, rtol=1e-5, atol=1e-5 * np.abs(gradient).max())
    np.testing.assert_allclose(hessian, numeric_h, rtol=1e-5, atol=1e-6 * np.abs(hessian).max())
    # the nuisance parameters' rows are there, and coupled to the features
    assert np.abs(hessian[layout.size :, : layout.size]).max() > 1e-3 * np.abs(hessian).max()


def test_held_constraints_keep_their_features_and_the_rest_find_their_mode(clean):
    from cspace_bayes.anchors import make_anchors, to_anchored
    from cspace_bayes.posterior import FOUND_DECREMENT, _anchored_grad_hess, held_positions

    layout = make_layout(clean, robust=_spec(clean))
    _, plain = _plain_mode(clean)
    start = plain.flat + 0.002  # off the plain mode, so that every coordinate has to move
    free_mode = find_mode(layout, start, 1.0)
    held = find_mode(layout, start, 1.0, held=[1])
    anchors = make_anchors(layout)
    fixed = held_positions(layout, anchors, [1])
    # b-8: its vertex b (which b-10 shares) and edge 8; edge 10 and the nuisance move
    assert fixed.tolist() == [0, 1, 4, 5]
    np.testing.assert_array_equal(held.flat[fixed], start[fixed])
    free = np.setdiff1d(np.arange(len(held.flat)), fixed)
    assert np.abs(held.flat[free] - free_mode.flat[free]).min() > 0
    assert np.abs(held.flat[2:4] - start[2:4]).max() > 1e-4  # edge 10 moved
    # the point reached is the mode of the coordinates that move: Newton decrement ~ 0
    g, h = _anchored_grad_hess(layout, anchors, to_anchored(layout, anchors, held.flat), 1.0)
    g, h = g[free], h[np.ix_(free, free)]
    assert held.success and 0.5 * g @ np.linalg.solve(h, g) < FOUND_DECREMENT


def test_the_robust_search_holds_a_pair_that_it_took_further_into_one(clean, monkeypatch):
    # Where the robust search ends with two surfaces of a state far closer to one than
    # the plain mode has them (COLLAPSE_RATIO), the pair's features go back to the plain
    # mode and stay there, and the rest is searched again; where the plain mode has
    # them closer, or the robust end only a little closer, they stay.
    import cspace_bayes.search as search
    from cspace_bayes.dependence import Dependence

    layout = make_layout(clean, robust=_spec(clean))
    _, plain = _plain_mode(clean)
    real = search.dependence

    def pair(singular):
        constraints = np.empty(1, dtype=object)
        constraints[0] = (0, 1)
        return Dependence(
            np.array(["8"], dtype=object),
            constraints,
            np.array([150]),
            np.array([singular]),
            np.array([singular < 1e-2]),
        )

    def judged(robust_end, at_plain):
        calls = []

        def fake(layout_, flat):
            calls.append(np.array(flat))
            if len(calls) > 2:
                return real(layout_, flat)
            return pair(robust_end if len(calls) == 1 else at_plain)

        monkeypatch.setattr(search, "dependence", fake)
        return search.robust_mode(layout, plain, 1.0), calls

    (found, _, pairs), calls = judged(1e-7, 1e-3)
    # the first search's end was judged (its features had moved), and the plain mode;
    # then the held search's end
    assert len(calls) == 3 and np.abs(calls[0] - plain.flat).max() > 0
    np.testing.assert_array_equal(calls[1], plain.flat)
    # both constraints held: every feature is the plain mode's; the nuisance parameters
    # found their mode given them (the free search's start is the scales at 1)
    np.testing.assert_array_equal(found.flat[: layout.size], plain.flat)
    np.testing.assert_array_equal(calls[2], plain.flat)
    assert found.success and np.abs(found.flat[layout.size : layout.size + 3]).max() > 1e-3
    said = f"b-10 and b-8 (state 8) were over {search.COLLAPSE_RATIO:g} times closer to one"
    assert said in found.message
    assert "features of b-10, b-8 were held there" in found.message
    assert found.held == (0, 1)
    assert not pairs.dependent.any()

    # the plain mode deeper in, or the robust end only a little deeper: nothing held
    ratio = 0.9 * search.COLLAPSE_RATIO
    for robust_end, at_plain in ((1e-7, 1e-8), (4e-3, ratio * 4e-3), (1e-7, ratio * 1e-7)):
        (kept, _, pairs), calls = judged(robust_end, at_plain)
        assert len(calls) == 2 and "held" not in kept.message and pairs.dependent.all()
        assert kept.held == ()
        np.testing.assert_array_equal(kept.flat[: layout.size], calls[0])


def _plain_mode(problem):
    layout = make_layout(problem)
    length = problem.task.length_scale
    return layout, find_mode(
        layout, initial_flat(layout, starting_estimates(problem), length), length
    )


@pytest.mark.slow
def test_the_mode_resists_glitches(glitched_fit):
    _, result, _, _ = glitched_fit
    clean_layout, clean = _plain_mode(_problem(simulate_floor_wall(seed=4)))
    plain_layout, plain = _plain_mode(result.problem)
    assert result.mode.success
    reference = np.array(constraint_params(clean_layout, clean.flat))[:, :3]
    sd = laplace_cov(clean_layout, clean)[1][:, :3]
    off = {
        "plain": np.array(constraint_params(plain_layout, plain.flat))[:, :3],
        "robust": np.array(constraint_params(clean_layout, result.mode.flat))[:, :3],
    }
    off = {name: np.abs(value - reference) / sd for name, value in off.items()}
    # The glitches drag the plain fit many sds away; the robust one stays where the clean
    # data's fit is.
    assert off["plain"].max() > 5 and off["robust"].max() < 0.25, off
    layout = make_layout(result.problem, robust=robust_settings(result.problem))
    length = result.problem.task.length_scale
    value = float(log_posterior(layout, result.mode.flat, length))
    assert result.mode.log_posterior == pytest.approx(value)


@pytest.mark.slow
def test_understated_noise_is_estimated():
    sim = corrupt(simulate_floor_wall(seed=5, n=600), seed=5, noise_scale=1.5).sim
    problem = _problem(sim)
    length = problem.task.length_scale
    layout = make_layout(problem, robust=_spec(problem, mixture=False))
    start = initial_flat(layout, starting_estimates(problem), length)
    mode = find_mode(layout, start, length)
    scale = np.exp(np.asarray(nuisance_values(layout, mode.flat)[0]))
    sd = np.sqrt(np.diag(laplace_cov(layout, mode)[0]))[layout.size :]  # of log scale
    # y and z are seen along the floor's and the wall's normals, n samples each: found
    # to a few per cent. theta is seen only through the vertex's short lever arm (its
    # part of the noise along a normal is a tenth), so its scale stays near the prior,
    # and the Laplace sd says so.
    np.testing.assert_allclose(scale[:2], 1.5, rtol=0.1)
    assert sd[0] < 0.05 and sd[1] < 0.05
    assert sd[2] > 0.5 * SCALE_PRIOR_SD
    assert scale[3] == 1.0  # not inferred


@pytest.fixture(scope="module")
def glitched_fit(tmp_path_factory):
    """A map fit with the robust likelihood and inferred scales, on the floor-wall scene
    with 5 % glitches, and its results folder read back."""
    import dataclasses
    import warnings

    import cspace_bayes as cb

    hit = corrupt(simulate_floor_wall(seed=4), seed=4, outliers=0.05)
    task = dataclasses.replace(hit.sim.task, robust=True, noise_scales="inferred")
    problem = build_problem(task, demonstrations_from_frame(hit.sim.demonstrations, task))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cb.FitWarning)
        result = cb.fit(problem, "map")
    folder = cb.save_results(result, tmp_path_factory.mktemp("fit") / "R")
    return hit, result, folder, cb.load_results(folder)


@pytest.mark.slow
def test_a_robust_fit_reports_its_samples_and_flags_them(glitched_fit):
    hit, result, folder, _ = glitched_fit
    samples = result.samples
    assert tuple(samples.columns) == SAMPLE_COLUMNS
    assert len(samples) == len(hit.sim.demonstrations)  # one row per input row, in order
    np.testing.assert_array_equal(samples.t, hit.sim.demonstrations.t)
    glitch = hit.corrupted == "glitch"
    flagged = samples.p_outlier.to_numpy() >= 0.5
    labelled = samples.state.isin(["8", "9"]).to_numpy()  # in contact (free space: none)
    assert flagged[glitch & labelled].all() and not flagged[~glitch].any()
    assert (samples.distance[glitch & labelled] > 5).all()
    # Every constraint's flags name its set-aside samples, with their times.
    for reason in result.flags.reasons:
        assert "that no state explains (D1 t = " in reason
    assert (folder / "samples.csv").exists() and (folder / "noise_scales.csv").exists()


@pytest.mark.slow
def test_check_samples_is_the_status_when_nothing_else_fails(glitched_fit):
    import dataclasses

    import cspace_bayes as cb

    _, result, _, _ = glitched_fit
    task = result.problem.task
    loose = dataclasses.replace(task, tolerance_length=1.0, tolerance_angle=1.0)
    relaxed = dataclasses.replace(result, problem=dataclasses.replace(result.problem, task=loose))
    assert set(cb.check(relaxed).status) == {"check_samples"}
    assert set(result.flags.status) == {"needs_more_demonstration"}  # its reasons say why


@pytest.mark.slow
def test_the_noise_scales_and_samples_survive_the_folder(glitched_fit):
    _, result, _, loaded = glitched_fit
    noise = result.noise
    assert tuple(noise.columns) == NOISE_COLUMNS
    assert noise.inferred.tolist() == [True, True, True, False]
    assert ((noise.q05 < noise.scale) & (noise.scale < noise.q95))[:3].all()
    assert 0.8 < noise.scale[0] < 1.2 and 0.8 < noise.scale[1] < 1.2  # the stated noise
    pd.testing.assert_frame_equal(loaded.noise, noise)
    pd.testing.assert_frame_equal(loaded.samples, result.samples, check_dtype=False)
    # posterior.nc carries the same table, over the dimension coordinate
    scales = loaded.posterior["noise_scales"].to_dataset().to_dataframe().reset_index()
    pd.testing.assert_frame_equal(scales[list(NOISE_COLUMNS)], noise, check_dtype=False)


@pytest.mark.slow
def test_denoise_passes_the_set_aside_samples_through_as_suspect(glitched_fit, tmp_path, capsys):
    from cspace_bayes.cli import main

    hit, result, folder, _ = glitched_fit
    data = tmp_path / "demonstrations.csv"
    hit.sim.demonstrations.to_csv(data, index=False)
    (tmp_path / "task.toml").write_text((folder / "task.toml").read_text())
    args = ["denoise", str(tmp_path / "task.toml"), str(data), "--posterior", str(folder)]
    assert main([*args, "--out", str(tmp_path / "d.csv"), "--draws", "5"]) == 0
    assert "passed through as 'suspect'" in capsys.readouterr().out
    table = pd.read_csv(tmp_path / "d.csv")
    suspect = table.status == "suspect"
    flagged = (result.samples.p_outlier >= 0.5).to_numpy()
    np.testing.assert_array_equal(suspect.to_numpy(), flagged)
    assert table.y_denoised_sd[suspect].isna().all() and (table.draws[suspect] == 0).all()
    np.testing.assert_array_equal(table.y_denoised[suspect], table.y[suspect])  # as measured
    assert main([*args, "--out", str(tmp_path / "e.csv"), "--draws", "5", "--project-suspect"]) == 0
    again = pd.read_csv(tmp_path / "e.csv")
    assert not (again.status == "suspect").any()
    assert set(again.status[suspect]) <= {"far", "projected"}


@pytest.mark.slow
def test_the_report_marks_the_set_aside_samples(glitched_fit):
    from cspace_bayes.report import report_html

    _, result, _, loaded = glitched_fit
    for fit in (result, loaded):  # from the fit, and from its folder read back
        assert report_html(fit).count("<img") >= 2
    # The cross is drawn on the residual figure: compare with the figure without it.
    from cspace_bayes.report import residual_figure
    from cspace_bayes.sample_results import set_aside_samples

    suspect = set_aside_samples(result.problem.demos, result.samples)
    m = 0
    mine = suspect[result.problem.data_set(m)]
    assert mine.sum() >= 3
    fig = residual_figure(result.problem, m, result.params[m], suspect=mine)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "set aside (samples.csv)" in labels
    plain = residual_figure(result.problem, m, result.params[m])
    assert "set aside (samples.csv)" not in [
        t.get_text() for t in plain.axes[0].get_legend().get_texts()
    ]


def test_the_sample_table_is_in_the_files_order_whatever_the_sharing(clean):
    from cspace_bayes.likelihood import squared_distances
    from cspace_bayes.sample_results import sample_table

    joint = make_layout(clean)
    x = _truth_flat(joint)
    table = sample_table(clean, joint, x)
    assert tuple(table.columns) == SAMPLE_COLUMNS and len(table) == len(clean.demos)
    assert table.p_outlier.isna().all() and (table.suggested_state == "").all()
    order = np.concatenate([s.samples for s in clean.states])
    expected = np.sqrt(np.concatenate(squared_distances(joint, x)))
    rows = clean.demos.frame.index.to_numpy()[order]
    np.testing.assert_allclose(table.distance.to_numpy()[rows], expected, rtol=1e-10)
    assert (table.distance[table.state == "2"] == 0).all()  # free space
    # Independent sharing: one vertex per constraint, the same parameters.
    independent = make_layout(clean, "independent")
    x_ind = np.r_[x[:2], x[:2], x[2:6]]  # (c, d) of each constraint's vertex, then the edges
    again = sample_table(clean, independent, x_ind)
    np.testing.assert_allclose(again.distance, table.distance, rtol=1e-10)


@pytest.mark.slow
def test_nuts_with_the_robust_likelihood_samples_given_the_nuisance(glitched_fit):
    import warnings

    import cspace_bayes as cb

    _, mapped, _, _ = glitched_fit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cb.FitWarning)
        result = cb.fit(mapped.problem, "nuts", chains=2, draws=100, warmup=100, seed=1)
    assert result.posterior.posterior["b"].dims == ("chain", "draw", "constraint")
    assert result.posterior.posterior.attrs["loose_features"] == ""  # one block
    pd.testing.assert_frame_equal(result.samples, mapped.samples)  # both at the mode
    pd.testing.assert_frame_equal(result.noise, mapped.noise)
    z = np.abs(result.params - mapped.params)[:, :3] / mapped.sd[:, :3]
    assert z.max() < 1.0, z  # near the map estimate


@pytest.mark.slow
def test_a_sample_near_a_state_with_one_constraint_more_is_not_set_aside():
    """Near a transition into a state with one constraint more, a clean sample also lies
    near the other surface, and the more specific state can explain it best; it then
    still lies on every surface of its label, so it is not counted against it."""
    import dataclasses

    from cspace_bayes.catalogue import simulate_random
    from cspace_bayes.models import PARAMETER_NAMES
    from cspace_bayes.robust import alternative_contains_label, label_explained
    from cspace_bayes.sample_results import sample_table

    sim = simulate_random(2, constraints=3)  # 400 samples, 12 next to a larger state
    task = dataclasses.replace(sim.task, robust=True, noise_scales="inferred")
    problem = build_problem(task, demonstrations_from_frame(sim.demonstrations, task))
    layout = make_layout(problem, robust=robust_settings(problem))
    truth = sim.truth.set_index("constraint").loc[list(problem.constraints)]
    x = initial_flat(layout, truth[list(PARAMETER_NAMES)].to_numpy(), task.length_scale)
    x = np.r_[x, np.zeros(layout.robust.size - 2), np.log(0.02), np.log(0.02)]
    p, _ = responsibilities(layout, x)
    contains = alternative_contains_label(layout)
    # the flags, against the states' constraint sets across each nearest transition
    order = np.concatenate([s.samples for s in problem.states])
    sets = {s.label: set(s.constraints) for s in problem.states}
    across = alternative_labels(problem.demos.demo, problem.demos.state)[order]
    labels = problem.demos.state[order]
    expected = [a in sets and sets[s] < sets[a] for s, a in zip(labels, across, strict=True)]
    np.testing.assert_array_equal(contains, expected)
    # At the truth, with clean data: the larger state wins some of these samples ...
    won = (p[:, 1] > 0.5) & contains
    assert won.sum() >= 4
    explained = label_explained(layout, p)
    np.testing.assert_allclose(explained[~contains], p[~contains, 0])
    # ... and not one sample is set aside.
    assert explained.min() > 0.9
    table = sample_table(problem, layout, x)
    assert (table.p_outlier < 0.5).all()
    suggested = table.suggested_state.to_numpy()[order]
    assert (suggested[won] == across[won]).all()  # the larger state is still named
