"""map_rows: an eager vmap's values (to rounding), with one compilation per function."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cspace_bayes.models import get_model
from cspace_bayes.rows import (
    BLOCK_ROWS,
    _mapped,
    gradient_in_q,
    jacobian_in_q,
    map_rows,
    padded_size,
)


@pytest.mark.slow
@pytest.mark.parametrize("n", [0, 1, 300, 1024, 1025, 2100])
def test_map_rows_equals_vmap(n, rng):
    model = get_model("head_edge_vertex")
    q = rng.normal(size=(n, 4))
    params = np.array([0.1, 0.5, 0.2, 0.6, 0.8])
    phi = map_rows(model.phi, q, params)
    grad = map_rows(gradient_in_q(model.phi), q, params)
    xi = map_rows(model.linear_form.xi, q)
    jac = map_rows(jacobian_in_q(model.linear_form.xi), q)
    assert phi.shape == (n,) and grad.shape == (n, 4) and xi.shape == (n, 5)
    assert jac.shape == (n, 5, 4) and isinstance(jac, np.ndarray)
    if n:
        rows, p = jnp.asarray(q), jnp.asarray(params)
        close = {"rtol": 1e-14, "atol": 1e-15}  # one compiled fusion against op-by-op rounding
        np.testing.assert_allclose(phi, jax.vmap(model.phi, (0, None))(rows, p), **close)
        np.testing.assert_allclose(grad, jax.vmap(jax.grad(model.phi), (0, None))(rows, p), **close)
        np.testing.assert_allclose(xi, jax.vmap(model.linear_form.xi)(rows), **close)
        np.testing.assert_allclose(jac, jax.vmap(jax.jacfwd(model.linear_form.xi))(rows), **close)


def test_every_size_shares_one_compilation(rng):
    def fn(q):
        return jnp.sin(q[0]) * q[1]

    assert BLOCK_ROWS == 1024  # the docs' figure of padding
    for n in (0, 70, BLOCK_ROWS, BLOCK_ROWS + 1, 3 * BLOCK_ROWS + 5):
        q = rng.normal(size=(n, 2))
        np.testing.assert_allclose(map_rows(fn, q), np.sin(q[:, 0]) * q[:, 1], rtol=1e-14)
    assert _mapped(fn, 0)._cache_size() == 1
    assert padded_size(70) == padded_size(128) == 128 and padded_size(5) == 64
