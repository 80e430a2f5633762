"""Each model against the geometry it stands for, its linear form against φ itself."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cspace_bayes.models import MODELS
from cspace_bayes.orientation import flip

MODEL_NAMES = list(MODELS)


def rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def random_params(rng):
    angle = rng.uniform(-np.pi, np.pi)
    return np.array([rng.normal(), *rng.normal(size=2), np.cos(angle), np.sin(angle)])


def random_q(rng, n=None):
    size = (4,) if n is None else (n, 4)
    q = rng.normal(size=size)
    q[..., 2] = rng.uniform(-np.pi, np.pi, size=size[:-1])
    return q


def world_vertex_and_edge(name, q, params):
    """The contact vertex and edge in the world frame F_a, built from rigid-body geometry."""
    b, c, d, e, f = params
    y, z, theta, delta = q
    A, R, n = np.array([y, z]), rot(theta), np.array([e, f])
    if name == "body_vertex_edge":
        return A + R @ [c, d], n, b
    if name == "head_vertex_edge":
        return A + R @ [c - delta, d], n, b
    # edge in the moving part: {p_part : n·p_part = b}; p_body = p_head - (delta, 0)
    shift = delta if name == "head_edge_vertex" else 0.0
    n_world = R @ n
    offset = b - e * shift + n_world @ A  # n·(Rᵀ(p − A)) = b − e δ  ⇔  (R n)·p = b − e δ + (R n)·A
    return np.array([c, d]), n_world, offset


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_phi_is_signed_distance_of_vertex_from_edge(name, rng):
    model = MODELS[name]
    for _ in range(20):
        q, params = random_q(rng), random_params(rng)
        vertex, normal, offset = world_vertex_and_edge(name, q, params)
        expected = normal @ vertex - offset
        assert float(model.phi(jnp.asarray(q), jnp.asarray(params))) == pytest.approx(
            expected, abs=1e-12
        )


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_vertex_placed_on_edge_gives_zero_and_moved_off_by_h_gives_h(name, rng):
    model = MODELS[name]
    for _ in range(20):
        q, params = random_q(rng), random_params(rng)
        h = rng.normal()
        # Choose b so that the vertex lies on the edge, then move the edge back by h.
        vertex, normal, offset = world_vertex_and_edge(name, q, params)
        params_on = params.copy()
        params_on[0] += normal @ vertex - offset
        assert abs(float(model.phi(q, params_on))) < 1e-12
        params_off = params_on.copy()
        params_off[0] -= h  # the edge moves by -h along its normal: the vertex is h outside
        assert float(model.phi(q, params_off)) == pytest.approx(h, abs=1e-12)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_vmap_matches_single_configurations(name, rng):
    model = MODELS[name]
    q, params = random_q(rng, 7), random_params(rng)
    batched = jax.vmap(model.phi, (0, None))(q, params)
    single = [model.phi(qi, params) for qi in q]
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-14)
    assert batched.dtype == jnp.float64


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_sign_symmetry(name, rng):
    model = MODELS[name]
    q, params = random_q(rng), random_params(rng)
    assert float(model.phi(q, flip(params))) == pytest.approx(-float(model.phi(q, params)))


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_linear_form_equals_phi(name, rng):
    form = MODELS[name].linear_form
    for _ in range(20):
        q, params = random_q(rng), random_params(rng)
        beta = form.beta_from_params(params)
        assert float(form.xi(q) @ beta) == pytest.approx(
            float(MODELS[name].phi(q, params)), abs=1e-12
        )
        # Any multiple of beta reads back the same surface, up to the sign of (b, e, f).
        back = form.params_from_beta(-3.7 * np.asarray(beta))
        np.testing.assert_allclose(back, flip(params), atol=1e-12)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_derivatives_match_finite_differences(name, rng):
    model = MODELS[name]
    q, params = random_q(rng), random_params(rng)
    grad_q = jax.grad(model.phi, argnums=0)(q, params)
    grad_p = jax.grad(model.phi, argnums=1)(q, params)
    eps = 1e-6
    for k in range(4):
        dq = np.zeros(4)
        dq[k] = eps
        fd = (model.phi(q + dq, params) - model.phi(q - dq, params)) / (2 * eps)
        assert float(grad_q[k]) == pytest.approx(float(fd), abs=1e-8)
    for k in range(5):
        dp = np.zeros(5)
        dp[k] = eps
        fd = (model.phi(q, params + dp) - model.phi(q, params - dp)) / (2 * eps)
        assert float(grad_p[k]) == pytest.approx(float(fd), abs=1e-8)


def test_body_models_ignore_delta_and_head_models_use_it(rng):
    q, params = random_q(rng), random_params(rng)
    for name, model in MODELS.items():
        dphi = jax.grad(model.phi)(q, params)[3]
        assert (abs(float(dphi)) > 0) == model.uses_head, name


def _pose(theta, y, z):
    """The 3 × 3 homogeneous transform of a rotation by theta, then a shift by (y, z)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, y], [s, c, z], [0.0, 0.0, 1.0]])


def _signed_distance(point, through, along):
    """Signed distance of ``point`` from the line through ``through`` along ``along``,
    positive to the left of ``along`` (the side of the normal (−along[1], along[0]))."""
    normal = np.array([-along[1], along[0]]) / np.linalg.norm(along)
    return normal @ (point - through)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_phi_is_the_distance_built_from_the_frames_as_rigid_transforms(name, rng):
    # Independent of the models' algebra: the head frame is the body frame composed with a
    # shift of −δ along the body's x axis (a transform, not a formula), each feature is
    # carried into the world by its part's transform, and the distance is measured there
    # between a vertex and the line through two carried points of the edge.
    model = MODELS[name]
    for _ in range(20):
        q, params = random_q(rng), random_params(rng)
        b, c, d, e, f = params
        y, z, theta, delta = q
        body = _pose(theta, y, z)
        frames = {"environment": np.eye(3), "body": body, "head": body @ _pose(0.0, -delta, 0.0)}
        vertex = (frames[model.vertex_part] @ [c, d, 1.0])[:2]
        to_world = frames[model.edge_part]
        foot = b * np.array([e, f])  # the edge's point nearest its frame's origin
        ahead = foot + np.array([f, -e])  # one unit along it, so the normal is on its left
        p0, p1 = ((to_world @ [*point, 1.0])[:2] for point in (foot, ahead))
        expected = _signed_distance(vertex, p0, p1 - p0)
        got = float(model.phi(jnp.asarray(q), jnp.asarray(params)))
        assert got == pytest.approx(expected, abs=1e-12), name
