"""NUTS in one block or two: which features are loose, the split density, the two-block
sampler's wiring, chains spread over devices, and where its figures count in the flags."""

import functools
import math
import types

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer import NUTS, Gibbs
from numpyro.infer.gibbs import GIBBS_SITES_KWARG
from numpyro.infer.util import log_density

from cspace_bayes.diagnostics import _run_figures
from cspace_bayes.fitting import starting_estimates
from cspace_bayes.likelihood import constraint_params
from cspace_bayes.posterior import initial_flat, log_posterior
from cspace_bayes.problem import make_layout
from cspace_bayes.sampling import (
    LOOSE_RATIO,
    Coordinates,
    chain_devices,
    coordinates,
    feature_names,
    loose_features,
    moving_constraints,
    profile_ratios,
    run_nuts,
    spread_chains,
    whitened_model,
    whitening,
)
from cspace_bayes.sampling.blocks import split_blocks
from cspace_bayes.sampling.coordinates import flat_from_y, log_density_y
from cspace_bayes.sampling.kernels import ConditionalNUTS, blocked_log_density
from cspace_bayes.sampling.whitening import inverse_root, y_from_z
from cspace_bayes.search import search_mode
from tests.test_misfit import three_data
from tests.test_posterior import degenerate_data, small_data


def mode_of(problem, mode="joint"):
    layout = make_layout(problem, mode)
    scale = problem.task.length_scale
    start = initial_flat(layout, starting_estimates(problem), scale)
    return layout, search_mode(layout, start, scale)[0]


@pytest.mark.slow
def test_the_sampler_coordinates_hessian_is_the_one_jax_computes_in_them():
    """The chain rule from the mode's flat Hessian (no second compiled Hessian) against
    ``jax.hessian`` of −log p(y) at the mode, on data whose constraints share features."""
    problem = three_data(1)
    layout, found = mode_of(problem)
    coords = coordinates(layout, found)
    frame = coords.frame
    direct = jax.hessian(lambda y: -log_density_y(layout, y, frame, 1.0))(jnp.asarray(coords.y0))
    direct = np.asarray(direct)
    scale = np.abs(direct).max()
    np.testing.assert_allclose(coords.hessian, direct, rtol=1e-9, atol=1e-12 * scale)
    nv = len(layout.vertices)
    assert np.all(coords.y0[2 * nv + 1 :: 2] == 0.0)  # w = 0 at the mode
    np.testing.assert_array_equal(coords.y0[: 2 * nv], found.flat[: 2 * nv])


@pytest.mark.slow
def test_a_tube_is_loose_and_the_anchored_offset_takes_it_out():
    """The wall (b-8) is touched at one configuration. With its offset b as the
    coordinate, its posterior is a thin tube bounded by the prior that turns as the
    normal turns (b moves with the vertex and the normal): measured ratios 4.4e3 and
    5.3e3, loose. The floor (b-10), swept over 55° of θ, is curved too (its normal and
    lever arm trade off over y's 0.1 m): 36 and 39. At the anchor (the offset at the mean
    configuration of each edge's samples) both are near Gaussian near the mode: measured
    1.01–2.09, which is why run_nuts decides the blocks in the plain coordinates."""
    problem = degenerate_data()
    layout, found = mode_of(problem, "independent")
    names = feature_names(layout)
    plain = coordinates(layout, found, anchored=False)
    assert plain.frame.anchor_of == (-1, -1)
    ratios = dict(zip(names, profile_ratios(layout, plain, 1.0), strict=True))
    assert ratios["vertex b-8:b"] > 10 * LOOSE_RATIO and ratios["edge b-8:8"] > 10 * LOOSE_RATIO
    assert ratios["vertex b-10:b"] < LOOSE_RATIO / 2 and ratios["edge b-10:10"] < LOOSE_RATIO / 2
    loose = loose_features(layout, plain, 1.0)
    assert [names[f] for f in loose] == ["vertex b-8:b", "edge b-8:8"]
    anchored = coordinates(layout, found)
    assert anchored.frame.anchor_of == (0, 1)
    ratios = profile_ratios(layout, anchored, 1.0)
    assert np.all(ratios < 3.0), ratios
    assert loose_features(layout, anchored, 1.0) == ()


@pytest.mark.slow
def test_an_edges_coordinate_is_its_anchors_offset_and_the_map_keeps_volume(rng):
    """s = −φ_k(q̄_k) for each edge's anchor k (the constraint on it with the most
    samples, q̄_k their mean), the same flat vector as the plain map gives with b in
    place of s, and a Jacobian determinant of 1 (no density term is missing)."""
    problem = three_data(1)
    layout, found = mode_of(problem)
    nv = len(layout.vertices)
    coords = coordinates(layout, found)
    frame = coords.frame
    samples = layout.constraint_samples
    for e, k in enumerate(frame.anchor_of):
        users = [j for j in range(len(layout.constraints)) if layout.edge_of[j] == e]
        assert samples[k] == max(samples[j] for j in users)
        q = np.concatenate([g.q for g in layout.groups if k in g.constraints])
        np.testing.assert_allclose(frame.anchor_q[e], q.mean(axis=0), rtol=1e-12)
    y = jnp.asarray(coords.y0 + 0.05 * rng.normal(size=layout.size))
    flat = flat_from_y(layout, y, frame)
    params = constraint_params(layout, flat)
    for e, k in enumerate(frame.anchor_of):
        phi = layout.models[k].phi(frame.anchor_q[e], params[k])
        np.testing.assert_allclose(phi, -y[2 * nv + 2 * e], rtol=1e-12, atol=1e-15)
    plain = coordinates(layout, found, anchored=False).frame
    y_plain = y.at[2 * nv :: 2].set(flat[2 * nv :: 2])
    np.testing.assert_allclose(flat_from_y(layout, y_plain, plain), flat, rtol=1e-13)
    angles = np.arange(2 * nv + 1, layout.size, 2)
    jac = jax.jacfwd(lambda y: flat_from_y(layout, y, frame).at[angles].set(y[angles]))(y)
    np.testing.assert_allclose(np.linalg.det(np.asarray(jac)), 1.0, rtol=1e-12)


def test_a_constraint_moves_with_the_vertex_that_anchors_its_edge():
    """Edge 10 is anchored at b-10 (150 samples against j-10's 42), so j-10's offset
    moves with vertex b: a block holding vertex b moves j-10 too, and the split must
    count j-10's states among those of the loose block."""
    problem = three_data(1)
    layout, found = mode_of(problem)
    coords = coordinates(layout, found)
    names = list(layout.constraints)
    assert [names[k] for k in coords.frame.anchor_of] == ["b-10", "b-8"]
    vertex_b = feature_names(layout).index("vertex b")
    moved = moving_constraints(layout, coords.frame, (vertex_b,))
    assert sorted(names[k] for k in moved) == ["b-10", "b-8", "j-10"]
    assert split_blocks(layout, coords.frame, (vertex_b,))[2] == moved  # the split uses them
    plain = coordinates(layout, found, anchored=False)
    held = moving_constraints(layout, plain.frame, (vertex_b,))
    assert sorted(names[k] for k in held) == ["b-10", "b-8"]
    y = jnp.asarray(coords.y0)
    params = constraint_params(layout, flat_from_y(layout, y, coords.frame))
    shifted = y.at[2 * vertex_b].add(0.01)
    after = constraint_params(layout, flat_from_y(layout, shifted, coords.frame))
    j10 = names.index("j-10")
    assert abs(float(after[j10, 0] - params[j10, 0])) > 1e-4  # its b moved


@pytest.mark.slow
def test_where_the_laplace_approximation_holds_the_ratios_are_near_one():
    problem = small_data(2)
    layout, found = mode_of(problem)
    coords = coordinates(layout, found)
    ratios = profile_ratios(layout, coords, 1.0)
    assert np.all((ratios > 0.9) & (ratios < 2.0)), ratios  # measured 1.41–1.55
    assert loose_features(layout, coords, 1.0) == ()


@pytest.mark.slow
def test_the_split_density_is_the_whole_density_with_the_whole_gradient(rng):
    """Two blocks (vertex j loose): the density summed over the two layouts is the whole
    density, in value and gradient; the loose kernel's conditional differs from it by a
    term constant in the loose block."""
    problem = three_data(1)
    layout, found = mode_of(problem)
    coords = coordinates(layout, found)
    blocks, layouts, uses = split_blocks(layout, coords.frame, (1,))
    assert [layout.constraints[k] for k in uses] == ["j-10"]
    assert [g.label for g in layouts[1].groups] == ["66"]  # the groups of j-10's states
    white = whitening(coords, blocks, 1.0)
    zs = [jnp.asarray(0.5 * rng.normal(size=len(i))) for i in blocks]
    y = y_from_z(white, zs)
    whole = log_density_y(layout, y, white.frame, 1.0)
    split = blocked_log_density(layouts, white, zs, 1.0)
    np.testing.assert_allclose(split, whole, rtol=1e-12)
    grad_y = jax.grad(log_density_y, argnums=1)(layout, y, white.frame, 1.0)
    grads = jax.grad(blocked_log_density, argnums=2)(layouts, white, zs, 1.0)
    for index, chol, grad in zip(white.blocks, white.chols, grads, strict=True):
        np.testing.assert_allclose(grad, chol.T @ grad_y[index], rtol=1e-9, atol=1e-9)
    # The loose kernel's conditional: the whole density less a term that the loose block
    # does not move (the likelihood of the states without j-10), with its gradient.
    gap = whole - blocked_log_density(layouts, white, zs, 1.0, conditional=True)
    assert abs(gap) > 1.0  # the left-out term is there to leave out
    moved = [zs[0], zs[1] + jnp.asarray(rng.normal(size=len(blocks[1])))]
    moved_whole = blocked_log_density(layouts, white, moved, 1.0)
    moved_gap = moved_whole - blocked_log_density(layouts, white, moved, 1.0, conditional=True)
    assert moved_whole != whole
    np.testing.assert_allclose(moved_gap, gap, rtol=1e-12)
    loose_grad = jax.grad(blocked_log_density, argnums=2)(layouts, white, moved, 1.0, True)[1]
    whole_grad = jax.grad(blocked_log_density, argnums=2)(layouts, white, moved, 1.0)[1]
    np.testing.assert_allclose(loose_grad, whole_grad, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_two_blocks_sample_the_prior_when_there_are_no_data(capsys, monkeypatch):
    """Without data the posterior is the prior: every length N(0, 1) (L = 1 m) and every
    normal uniform on the half-circle around the mode's. Edge 8 in a block of its own: the
    Gibbs pair of NUTS kernels must give that in both blocks (the blocks are independent
    here, so this checks the wiring: sites, priors and the angle map's Jacobian in each
    block; what couples blocks through the data is the test above), with the chains in
    lockstep on one device (that the ``parallel`` chain method gives each chain what
    ``vmap`` gives it is tested below)."""
    # numpyro hides its own bar (the one-block run's in lockstep) when CI is set or under
    # pytest-xdist's workers.
    monkeypatch.delenv("CI", raising=False)
    monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
    problem = small_data(2)
    layout, found = mode_of(problem)
    empty = layout.with_groups(())
    # The sampler's whitening comes from the mode's Hessian, here the prior's.
    prior = jax.hessian(lambda x: -log_posterior(empty, x, 1.0))(jnp.asarray(found.flat))
    found = found._replace(hessian=np.asarray(prior))
    settings = {"seed": 3, "chains": 2, "draws": 300, "warmup": 200, "chain_method": "vectorized"}
    samples = run_nuts(empty, found, 1.0, loose=(2,), progress=True, **settings)
    bar = capsys.readouterr().err
    assert "sampling (warm-up, then draws)" in bar and "500/500" in bar  # every iteration
    assert samples.loose_features == ("edge 8",)
    assert samples.loose_constraints == ("b-8",)
    assert samples.main_constraints == ("b-10", "b-8")  # b-8's vertex b is in the main block
    assert set(samples.stats) == {
        f"{prefix}{name}"
        for prefix in ("", "loose_")
        for name in ("diverging", "energy", "n_steps", "acceptance_rate")
    }
    draws = samples.params.reshape(-1, 2, 5)  # b-10 (vertex b, edge 10), b-8 (vertex b, edge 8)
    lengths = draws[:, :, :3]
    # 600 draws of N(0, 1): the mean's error is about 0.04-0.06, the sd's 3-5 %.
    np.testing.assert_allclose(lengths.mean(axis=0), 0.0, atol=0.2)
    np.testing.assert_allclose(lengths.std(axis=0), 1.0, rtol=0.15)
    _, _, alpha0 = layout.split(found.flat)
    angle = np.arctan2(draws[:, :, 4], draws[:, :, 3]) - np.asarray(alpha0)[[0, 1]]
    angle = (angle + np.pi) % (2 * np.pi) - np.pi
    assert np.all(np.abs(angle) < np.pi / 2)
    np.testing.assert_allclose(angle.std(axis=0), np.pi / math.sqrt(12), rtol=0.15)
    assert samples.stats["diverging"].mean() < 0.01
    assert samples.stats["loose_diverging"].mean() < 0.01
    one = run_nuts(empty, found, 1.0, loose=(), progress=True, **settings)
    assert "500/500" in capsys.readouterr().err  # numpyro's bar, or ours under a chain method
    assert one.loose_features == () and "loose_diverging" not in one.stats
    assert one.main_constraints == ("b-10", "b-8")  # one block: it holds every constraint
    np.testing.assert_allclose(one.params[..., :3].std(axis=(0, 1)), 1.0, rtol=0.15)


@pytest.mark.slow
def test_the_loose_blocks_trees_are_capped_at_their_own_depth(monkeypatch):
    """The loose block's NUTS stops its trees at ``LOOSE_TREE_DEPTH`` (here set to 1: one
    leapfrog step), the main block's at ``max_tree_depth``."""
    import cspace_bayes.sampling.kernels as kernels

    monkeypatch.setattr(kernels, "LOOSE_TREE_DEPTH", 1)
    problem = small_data(2)
    layout, found = mode_of(problem)
    settings = {"seed": 1, "chains": 2, "draws": 40, "warmup": 40}
    samples = run_nuts(layout, found, 1.0, loose=(2,), max_tree_depth=4, **settings)
    assert samples.stats["loose_n_steps"].max() == 1
    assert 1 < samples.stats["n_steps"].max() <= 15


def test_the_loose_block_runs_on_its_conditional_in_numpyros_gibbs(rng):
    """Gibbs builds both blocks on one model and conditions each on the other block's
    site; the loose kernel must then evaluate the conditional density (without the
    likelihood of the states that use no loose feature), not the whole one."""
    problem = three_data(1)
    layout, found = mode_of(problem)
    coords = coordinates(layout, found)
    blocks, layouts, _ = split_blocks(layout, coords.frame, (1,))  # vertex j loose
    white = whitening(coords, blocks, 1.0)
    conditional = functools.partial(whitened_model, conditional=True)
    loose = ConditionalNUTS(whitened_model, conditional, max_tree_depth=3)
    assert loose.model is whitened_model  # what Gibbs requires of its blocks
    gibbs = Gibbs([(NUTS(whitened_model), ["z"]), (loose, ["z_loose"])])
    (main_kernel, _), (loose_kernel, _) = gibbs.blocks
    zs = [jnp.asarray(0.5 * rng.normal(size=len(i))) for i in blocks]
    args = (layouts, white, 1.0)
    given_main = {GIBBS_SITES_KWARG: {"z": zs[0]}}
    value, _ = log_density(loose_kernel.model, args, given_main, {"z_loose": zs[1]})
    expected = blocked_log_density(layouts, white, zs, 1.0, conditional=True)
    np.testing.assert_allclose(value, expected, rtol=1e-12)
    whole = blocked_log_density(layouts, white, zs, 1.0)
    assert abs(value - whole) > 1.0
    given_loose = {GIBBS_SITES_KWARG: {"z_loose": zs[1]}}
    value, _ = log_density(main_kernel.model, args, given_loose, {"z": zs[0]})
    np.testing.assert_allclose(value, whole, rtol=1e-12)  # the main block's: the whole


def test_chains_are_spread_over_as_many_devices_as_share_them_evenly():
    assert jax.local_device_count() == 2  # the conftest's, or the spread goes untested
    assert [chain_devices(chains, 2) for chains in (1, 2, 3, 4, 5, 6)] == [1, 2, 1, 2, 1, 2]
    assert chain_devices(4, 8) == 4 and chain_devices(6, 4) == 3 and chain_devices(4, 1) == 1


@pytest.mark.slow
def test_spread_chains_give_each_chain_what_vmap_gives_it():
    """The chain method keeps each chain's key, start and results in its place: a loop of
    random steps per chain, as numpyro's collection loop is, equal to ``jax.vmap``'s."""

    def chain(args):
        key, start = args

        def step(i, carry):
            x, key = carry
            key, sub = jax.random.split(key)
            return jnp.sin(x) + jax.random.normal(sub, x.shape), key

        x, _ = jax.lax.fori_loop(0, 50, step, (start, key))
        return x, jnp.sum(x)

    args = (jax.random.split(jax.random.PRNGKey(0), 4), jnp.arange(12.0).reshape(4, 3))
    spread = spread_chains(2)(chain)(args)
    for got, want in zip(spread, jax.vmap(chain)(args), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12)
    assert len(spread[0].sharding.device_set) == 2


def fake_result(main_divergent, loose_divergent, main_constraints=None):
    """A stand-in for a nuts FitResult with given divergences per block (2 chains × 50);
    ``main_constraints`` the posterior's attribute (absent, as in older files, if None)."""
    diverging = np.zeros((2, 50), dtype=bool)
    diverging.flat[:main_divergent] = True
    loose = np.zeros((2, 50), dtype=bool)
    loose.flat[:loose_divergent] = True
    energy = np.random.default_rng(0).normal(size=(2, 50))
    tree = az.from_dict(
        {
            "posterior": {"b": np.zeros((2, 50))},
            "sample_stats": {
                "diverging": diverging,
                "energy": energy,
                "loose_diverging": loose,
                "loose_energy": energy,
            },
        },
        attrs={
            "posterior": {
                "loose_features": "edge 8",
                "loose_constraints": "b-8",
                **({} if main_constraints is None else {"main_constraints": main_constraints}),
            }
        },
    )
    return types.SimpleNamespace(method="nuts", posterior=tree, constraints=["b-10", "b-8"])


def test_the_loose_blocks_divergences_count_only_against_its_constraints():
    figures = _run_figures(fake_result(main_divergent=0, loose_divergent=7))
    assert figures["b-10"] == []
    assert figures["b-8"] == ["7 divergent transitions in the block of edge 8"]
    figures = _run_figures(fake_result(main_divergent=2, loose_divergent=0))
    assert figures == {"b-10": ["2 divergent transitions"], "b-8": ["2 divergent transitions"]}


def test_the_main_blocks_divergences_count_only_against_the_constraints_it_holds():
    # b-8 moves with the main block (its vertex b is there): the main block's count
    both = fake_result(main_divergent=2, loose_divergent=0, main_constraints="b-10, b-8")
    assert _run_figures(both) == {
        "b-10": ["2 divergent transitions"],
        "b-8": ["2 divergent transitions"],
    }
    # where b-8 moves with loose features alone, the main block's do not count against it
    figures = _run_figures(
        fake_result(main_divergent=2, loose_divergent=3, main_constraints="b-10")
    )
    assert figures["b-10"] == ["2 divergent transitions"]
    assert figures["b-8"] == ["3 divergent transitions in the block of edge 8"]


def test_the_whitening_survives_a_saddle_and_a_huge_spread_of_curvatures(rng):
    """Seed 12 of the simulated spindle: the search stopped (counted found) at a point
    whose Hessian had a curvature of −3e5 beside ones up to 5e17; the Cholesky factor of
    its inverse failed there. The eigenvector square root takes |curvature|, floored at
    the prior's 1/L²."""
    vectors, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    for largest in (1e12, 5e17):
        curvatures = np.array([-3e5, 1e-3, 8.0, largest])
        hessian = (vectors * curvatures) @ vectors.T
        root = inverse_root(hessian, 1.0)
        assert np.isfinite(root).all()
        cov = root @ root.T
        assert np.linalg.eigvalsh(cov).min() > 0
        coords = Coordinates(y0=np.zeros(4), frame=None, hessian=hessian)
        white = whitening(coords, (np.arange(4),), 1.0)
        np.testing.assert_array_equal(np.asarray(white.chols[0]), root)
    # Where rounding resolves them (at 5e17 it does not resolve 8 beside 5e17; 1e12 · eps
    # is 2e-4, and entries of order 1 carry errors of 4e-6), the curvatures are |λ|
    # floored at 1.
    curvatures = np.array([-3e5, 1e-3, 8.0, 1e12])
    hessian = (vectors * curvatures) @ vectors.T
    expected = (vectors / np.maximum(np.abs(curvatures), 1.0)) @ vectors.T
    root = inverse_root(hessian, 1.0)
    np.testing.assert_allclose(root @ root.T, expected, rtol=1e-4, atol=1e-5)


def test_chains_start_dispersed_reproducibly_and_only_where_the_density_allows():
    import jax.numpy as jnp
    import scipy.stats

    from cspace_bayes.sampling.starts import DISPERSION, DROP_TAIL, dispersed_starts

    def gaussian(zs):
        return -0.5 * sum(jnp.sum(z**2) for z in zs)

    key = jax.random.PRNGKey(3)
    starts = dispersed_starts(key, [3, 2], 400, gaussian)
    again = dispersed_starts(key, [3, 2], 400, gaussian)
    for got, same in zip(starts, again, strict=True):
        np.testing.assert_array_equal(got, same)  # reproducible from the key
    every = np.concatenate(starts, axis=1)
    assert every.shape == (400, 5)
    # Overdispersed: sd DISPERSION in whitened units (400 × 5 draws: within 5 %), and
    # not one chain at the mode (a Gaussian's drop passes the floor in 0.1 % of draws).
    np.testing.assert_allclose(every.std(), DISPERSION, rtol=0.05)
    assert (np.abs(every).sum(axis=1) > 0).mean() > 0.99

    def ball(zs):  # finite within a radius of 1 only
        r2 = sum(jnp.sum(z**2) for z in zs)
        return jnp.where(r2 < 1.0, -0.5 * r2, -jnp.inf)

    inside = np.concatenate(dispersed_starts(key, [3, 2], 50, ball), axis=1)
    assert (np.sum(inside**2, axis=1) < 1.0).all()  # halved until finite
    assert (np.abs(inside).sum(axis=1) > 0).all()

    def steep(zs):  # 100 times the Gaussian's curvature: a start is halved until its drop
        return -50.0 * sum(jnp.sum(z**2) for z in zs)  # is under the floor's

    (far,) = dispersed_starts(key, [5], 50, steep)
    drops = 50.0 * np.sum(far**2, axis=1)
    assert (drops <= 0.5 * DISPERSION**2 * scipy.stats.chi2.ppf(1 - DROP_TAIL, 5)).all()
    assert (drops > 0).all()

    def nowhere(zs):  # finite at the mode alone: every chain starts there
        r2 = sum(jnp.sum(z**2) for z in zs)
        return jnp.where(r2 == 0.0, 0.0, -jnp.inf)

    assert all((s == 0).all() for s in dispersed_starts(key, [2], 3, nowhere))
