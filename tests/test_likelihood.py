"""The first-order likelihood against the exact distance to the C-surfaces, and the KCR bound."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cspace_bayes import build_problem
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.kcr import fisher_information, kcr_bound
from cspace_bayes.likelihood import constraint_params, likelihood_derivatives, log_likelihood
from cspace_bayes.posterior import _gradient_and_hessian, initial_flat
from cspace_bayes.problem import make_layout
from cspace_bayes.projection import project


def true_flat(layout, truth):
    """The flat parameter vector of the true (b, c, d, e, f) of every constraint."""
    return initial_flat(layout, truth, length_scale=1.0)


@pytest.fixture(scope="module")
def problem(spindle):
    return build_problem(
        spindle.task, demonstrations_from_frame(spindle.demonstrations, spindle.task)
    )


@pytest.fixture(scope="module")
def truth(spindle, problem):
    return spindle.truth.set_index("constraint").loc[list(problem.constraints)].to_numpy()


@pytest.fixture(scope="module")
def thin(spindle):
    """Every fourth sample of five of the spindle's states (one to three constraints each)
    and its free space: for the checks of one computation against another, which hold
    exactly on any data, with fewer groups to compile."""
    df = spindle.demonstrations
    keep = df.state.isin(["2", "21", "27", "55", "47", "1"])  # "2": free space
    frame = df[keep].iloc[::4]
    return build_problem(spindle.task, demonstrations_from_frame(frame, spindle.task))


@pytest.fixture(scope="module")
def thin_truth(spindle, thin):
    return spindle.truth.set_index("constraint").loc[list(thin.constraints)].to_numpy()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["joint", "independent"])
def test_layout_reproduces_every_constraint(problem, truth, mode):
    layout = make_layout(problem, mode)
    flat = true_flat(layout, truth)
    np.testing.assert_allclose(constraint_params(layout, flat), truth, atol=1e-15)
    if mode == "joint":  # shared features: edge 3 (h-3, j-3), vertices b and d
        assert len(layout.edges) < len(problem.constraints)
        assert layout.edge_of[0] == layout.edge_of[1]


def test_the_flat_vectors_slots_are_the_ones_split_reads():
    from cspace_bayes.simulate import simulate_floor_wall

    sim = simulate_floor_wall(seed=0, n=20)  # one vertex on two edges
    layout = make_layout(
        build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
    )
    flat = np.arange(layout.size, dtype=np.float64)  # each slot holds its own position
    vertex_cd, edge_b, edge_alpha = (np.asarray(a) for a in layout.split(flat))
    np.testing.assert_array_equal(layout.offset_index, edge_b)
    np.testing.assert_array_equal(layout.angle_index, edge_alpha)
    np.testing.assert_array_equal(np.sort(layout.length_index), np.r_[vertex_cd.ravel(), edge_b])
    for k in range(len(layout.constraints)):
        v, e = layout.vertex_of[k], layout.edge_of[k]
        expected = (*vertex_cd[v], edge_b[e], edge_alpha[e])
        assert layout.constraint_slots(k) == tuple(int(i) for i in expected)


@pytest.mark.slow
def test_noise_free_data_have_zero_misfit_at_the_truth(spindle, problem, truth):
    df = spindle.demonstrations.copy()
    df[["y", "z", "theta", "delta"]] = spindle.true_q
    clean = build_problem(spindle.task, demonstrations_from_frame(df, spindle.task))
    layout = make_layout(clean, "joint")
    flat = jnp.asarray(true_flat(layout, truth))
    value, grad = jax.jit(jax.value_and_grad(lambda x: log_likelihood(layout, x)))(flat)
    assert abs(float(value)) < 1e-12
    assert np.max(np.abs(grad)) < 1e-6


@pytest.mark.slow
def test_first_order_term_is_the_exact_mahalanobis_distance_to_the_intersection(thin, thin_truth):
    """Against the exact nearest point on M_i (projection in the metric of Σ)."""
    layout = make_layout(thin, "joint", fast=False)  # per-group terms, in group order
    flat = jnp.asarray(true_flat(layout, thin_truth))
    terms = jax.jit(lambda x: log_likelihood(layout, x, per_sample=True))(flat)
    params = constraint_params(layout, flat)
    sigma = jnp.diag(jnp.asarray(layout.noise_var))
    # One group of each size (1, 2 and 3 constraints) keeps the test quick.
    chosen = {len(g.constraints): i for i, g in enumerate(layout.groups)}
    for i in chosen.values():
        group, term = layout.groups[i], terms[i]
        q = jnp.asarray(group.q[:40])

        def residual(x, group=group):
            return jnp.stack([layout.models[k].phi(x, params[k]) for k in group.constraints])

        x, r = jax.vmap(lambda qi, residual=residual: project(residual, qi, sigma))(q)
        assert np.max(np.abs(r)) < 1e-12
        d = q - x
        exact = jnp.einsum("ni,i,ni->n", d, 1 / jnp.asarray(layout.noise_var), d)
        # First order in noise/curvature: 0.76 mm against lever arms of 0.5 m.
        np.testing.assert_allclose(-2 * np.asarray(term[:40]), exact, rtol=2e-2, atol=1e-6)


@pytest.mark.slow
def test_misfit_is_chi_square_at_the_truth(problem, truth):
    """Each sample's −2 log p is χ² with k degrees of freedom: its mean is Σk."""
    layout = make_layout(problem, "joint")
    terms = jax.jit(lambda x: log_likelihood(layout, x, per_sample=True))(
        jnp.asarray(true_flat(layout, truth))
    )
    total = -2 * sum(float(jnp.sum(t)) for t in terms)
    dof = sum(len(g.q) * len(g.constraints) for g in layout.groups)
    assert abs(total - dof) < 4 * math.sqrt(2 * dof)


@pytest.mark.slow
def test_kcr_bound_shrinks_with_data_and_sharing(problem, truth):
    joint = make_layout(problem, "joint")
    independent = make_layout(problem, "independent")
    kj = kcr_bound(joint, true_flat(joint, truth), 1.0)
    ki = kcr_bound(independent, true_flat(independent, truth), 1.0)
    assert np.all(np.isfinite(kj.sd)) and np.all(np.isfinite(ki.sd))
    # Sharing features never loses information.
    assert np.all(kj.sd[:, :3] <= ki.sd[:, :3] * (1 + 1e-6))
    names = list(problem.constraints)
    # The widely visited floor b-10 is determined to well under 2 mm; the confined wall
    # c-15 and the straight-line ramp c-13 are not.
    assert kj.sd[names.index("b-10"), :3].max() < 0.002
    assert kj.sd[names.index("c-15"), :3].max() > 0.004
    assert kj.sd[names.index("c-13"), :3].max() > 0.004


@pytest.mark.slow
def test_twice_the_data_is_twice_the_information(thin, thin_truth):
    """So the bound falls by √2 (up to the weak prior)."""
    joint = make_layout(thin, "joint")
    doubled = joint.replace(
        groups=tuple(dataclasses.replace(g, q=np.r_[g.q, g.q]) for g in joint.groups),
        batches=None,  # the general path, which reads the groups
    )
    flat = true_flat(joint, thin_truth)
    info1 = fisher_information(joint, flat, 1e6)
    info2 = fisher_information(doubled, flat, 1e6)
    np.testing.assert_allclose(info2, 2 * info1, rtol=1e-9, atol=1e-6)


@pytest.mark.slow
def test_fisher_information_is_the_sum_over_samples_of_h_s_inverse_h(thin, thin_truth):
    # I = Σ_i H_iᵀ (G_i Σ G_iᵀ)⁻¹ H_i written out per state with JAX's derivatives of φ,
    # against the Gram matrix of the held-covariance whitened residuals (both paths).
    from cspace_bayes.likelihood import noise_covariance, state_residual

    fast, general = make_layout(thin, "joint"), make_layout(thin, "joint", fast=False)
    flat = jnp.asarray(true_flat(fast, thin_truth))

    @jax.jit
    def information(flat):
        total = jnp.zeros((fast.size, fast.size))
        for group in general.groups:
            phis = tuple(general.models[k].phi for k in group.constraints)

            def residual(q, x, phis=phis, group=group):
                params = constraint_params(general, x)
                return state_residual(phis, [params[k] for k in group.constraints])(q)

            q = jnp.asarray(group.q)
            h = jax.vmap(jax.jacfwd(residual, argnums=1), (0, None))(q, flat)  # (n, k, P)
            g = jax.vmap(jax.jacfwd(residual, argnums=0), (0, None))(q, flat)  # (n, k, 4)
            s = jnp.moveaxis(
                noise_covariance(jnp.moveaxis(g, 0, -1), jnp.asarray(general.noise_var)), -1, 0
            )
            total += jnp.einsum("nkp,nkq->pq", h, jnp.linalg.solve(s, h))
        return total

    reference = np.asarray(information(flat))
    assert max(len(g.constraints) for g in general.groups) == 3
    for layout in (fast, general):
        info = fisher_information(layout, flat, 1e100)  # the prior's precision 1e-200
        np.testing.assert_allclose(info, reference, rtol=1e-9, atol=1e-9 * np.abs(reference).max())


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["joint", "independent"])
def test_fast_path_equals_the_general_path(thin, mode, rng):
    fast, general = make_layout(thin, mode), make_layout(thin, mode, fast=False)
    assert fast.batches is not None and general.batches is None
    flat = jnp.asarray(rng.normal(size=fast.size) * 0.3)

    def both(layout):
        return jax.jit(jax.value_and_grad(lambda x: log_likelihood(layout, x)))(flat)

    (va, ga), (vb, gb) = both(fast), both(general)
    assert float(va) == pytest.approx(float(vb), rel=1e-12)
    np.testing.assert_allclose(ga, gb, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(gb))))


@pytest.mark.slow
def test_the_blockwise_hessian_is_jaxs(thin, thin_truth, rng):
    """The gradient and Hessian from each state's 5k × 5k blocks in β and the chain rule
    (``likelihood_derivatives``) against JAX's forward-over-reverse Hessian of the whole,
    at the truth and at a point far from it; the spindle's states hold 1 to 3
    constraints, so each kind of batch is checked. The mode search's derivatives of
    −log posterior add the prior's 1/L² on every length. The general path has no blocks."""
    layout = make_layout(thin)
    assert sorted(b.xi.shape[0] for b in layout.batches) == [1, 2, 3]
    hessian = jax.jit(jax.hessian(lambda x: log_likelihood(layout, x)))
    gradient = jax.jit(jax.grad(lambda x: log_likelihood(layout, x)))
    precision = np.zeros(layout.size)
    precision[layout.length_index] = 1.0 / 0.5**2
    for flat in (true_flat(layout, thin_truth), rng.normal(size=layout.size) * 0.3):
        flat = jnp.asarray(flat)
        expected_h, expected_g = np.asarray(hessian(flat)), np.asarray(gradient(flat))
        h_scale, g_scale = np.abs(expected_h).max(), np.abs(expected_g).max()
        g, h = likelihood_derivatives(layout, flat)
        np.testing.assert_allclose(h, expected_h, rtol=1e-9, atol=1e-12 * h_scale)
        np.testing.assert_allclose(h, h.T, rtol=0, atol=1e-12 * h_scale)
        np.testing.assert_allclose(g, expected_g, rtol=1e-9, atol=1e-12 * g_scale)
        g, h = _gradient_and_hessian(flat, layout, 0.5)
        expected_h = np.diag(precision) - expected_h
        np.testing.assert_allclose(h, expected_h, rtol=1e-9, atol=1e-12 * h_scale)
        expected_g = precision * np.asarray(flat) - expected_g
        np.testing.assert_allclose(g, expected_g, rtol=1e-9, atol=1e-12 * g_scale)
    with pytest.raises(ValueError, match="fast path"):
        likelihood_derivatives(make_layout(thin, fast=False), flat)
