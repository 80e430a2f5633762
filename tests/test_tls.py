"""The paper's TLS: exact on noise-free data, faithful where it is poor."""

import jax
import numpy as np
import pytest

from cspace_bayes import build_problem
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.models import MODELS
from cspace_bayes.tls import fit_tls, tls_params


def noise_free(spindle):
    df = spindle.demonstrations.copy()
    df[["y", "z", "theta", "delta"]] = spindle.true_q
    return build_problem(spindle.task, demonstrations_from_frame(df, spindle.task))


def on_surface(model, params, rng, n=200):
    """Configurations on the surface: θ, δ, y drawn widely, z solved (φ is affine in z)."""
    q = np.column_stack(
        [rng.uniform(-0.3, 0.3, n), np.zeros(n), rng.uniform(-0.6, 0.6, n), rng.uniform(0, 0.02, n)]
    )
    phi = jax.vmap(model.phi, (0, None))(q, params)
    dphi_dz = jax.vmap(jax.grad(model.phi), (0, None))(q, params)[:, 1]
    q[:, 1] -= np.asarray(phi / dphi_dz)
    return q


@pytest.mark.parametrize("name", list(MODELS))
def test_exact_recovery_on_a_wide_surface(name, rng):
    model = MODELS[name]
    params = np.array([0.2, 0.4, -0.05, np.cos(0.7), np.sin(0.7)])
    q = on_surface(model, params, rng)
    estimate = tls_params(model, q)
    if estimate[3] * params[3] < 0:
        estimate[[0, 3, 4]] *= -1
    np.testing.assert_allclose(estimate, params, atol=1e-9)


@pytest.mark.slow
def test_noise_free_spindle_recovers_every_identified_constraint(spindle):
    problem = noise_free(spindle)
    result = fit_tls(problem)
    truth = spindle.truth.set_index("constraint").loc[list(problem.constraints)].to_numpy()
    error = np.abs(result.params - truth).max(axis=1)
    # b-8 holds only in state 24 and c-15 only in 47 and 1, where h-3 and d-16, constraints
    # of the same linear form, hold on every sample too: the data matrix X then has a
    # two-dimensional null space and TLS cannot tell the two surfaces apart.
    # c-13 is crossed at an almost constant θ, so cos θ, sin θ and 1 are nearly collinear:
    # X is ill-conditioned (second singular value ~1e-11 of the first) and the rounding
    # error of the SVD is amplified to ~1e-7.
    unidentified, ill_conditioned = {"b-8", "c-15"}, {"c-13"}
    for m, name in enumerate(problem.constraints):
        rows = problem.q[problem.data_set(m)]
        X = np.asarray(jax.vmap(problem.models[m].linear_form.xi)(rows))
        singular = np.linalg.svd(X, compute_uv=False)
        relative = singular[-2] / singular[0]
        if name in unidentified:
            assert relative < 1e-13, name
        elif name in ill_conditioned:
            assert relative < 1e-8 and error[m] < 1e-5, (name, relative, error[m])
        else:
            assert relative > 1e-8, name
            assert error[m] < 1e-9, (name, error[m])
    # The normal's sign comes from the approach side, as the sign convention asks.
    assert set(result.orientation) == {"approach"}


@pytest.mark.slow
def test_tls_is_poor_but_finite_on_noisy_data(spindle):
    problem = build_problem(
        spindle.task, demonstrations_from_frame(spindle.demonstrations, spindle.task)
    )
    result = fit_tls(problem)
    assert np.all(np.isfinite(result.params))
    np.testing.assert_allclose(np.hypot(result.params[:, 3], result.params[:, 4]), 1.0)
    truth = spindle.truth.set_index("constraint")
    # The widely visited floor b-10 is found to within 2 mm even by the baseline.
    b10 = result.params[problem.constraints.index("b-10")]
    np.testing.assert_allclose(b10[:3], truth.loc["b-10", ["b", "c", "d"]], atol=2e-3)
    # The others that the paper's TLS can determine (docs/tls-baseline.md: RMSE over 20
    # seeds of 2.5 mm for h-3, 18 mm for e-1, 142 mm for d-16), within about four of those;
    # the rest are off by metres or more, as that page shows.
    for name, bound in {"h-3": 0.01, "e-1": 0.08, "d-16": 0.6}.items():
        params = result.params[problem.constraints.index(name), :3]
        error = np.abs(params - truth.loc[name, ["b", "c", "d"]].to_numpy())
        assert np.all(error < bound), (name, error)
    summary = result.summary()
    assert summary["sd"].isna().all() and summary["mean"].notna().all()
