r"""Carry a configuration onto the intersection of C-surfaces.

The point nearest to a measurement :math:`q` on :math:`\{x : r(x) = 0\}` in the
metric :math:`M^{-1}` is found by iterated linearised constrained least squares:

.. math::

    x_{k+1} = q - M G_k^\top (G_k M G_k^\top)^{-1}\,\bigl(r(x_k) + G_k (q - x_k)\bigr),
    \qquad G_k = \partial r / \partial x \,(x_k),

whose fixed points are exactly the Karush–Kuhn–Tucker points of
:math:`\min (x-q)^\top M^{-1} (x-q)` subject to :math:`r(x) = 0`. Derivatives come
from JAX; :func:`project` is pure and can be ``jax.vmap``-ed over samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["project"]

#: Iterations of the linearised solve; convergence is quadratic near the surface,
#: and 25 steps leave |r| at rounding level for the contact models here.
PROJECTION_ITERATIONS = 25


def project(residual_fn, q, metric, mask=None, iterations: int = PROJECTION_ITERATIONS):
    """Nearest point to ``q`` where ``residual_fn`` vanishes, in the metric ``metric⁻¹``.

    Parameters
    ----------
    residual_fn : callable
        ``residual_fn(x) -> array (k,)`` for ``x`` of shape (4,).
    q : jax.Array, shape (4,)
        The measured configuration.
    metric : jax.Array, shape (4, 4)
        :math:`M`, for example the noise covariance Σ.
    mask : jax.Array, shape (k,), optional
        1 for residuals in use, 0 for empty (padded) ones, whose residual and
        derivative must be 0; they get a unit diagonal so the solve stays regular.
    iterations : int

    Returns
    -------
    x : jax.Array, shape (4,)
        The projected configuration.
    residual : jax.Array, shape (k,)
        ``residual_fn(x)``, to check convergence.
    """
    jac = jax.jacfwd(residual_fn)

    def step(_, x):
        r = residual_fn(x)
        g = jac(x)
        s = g @ metric @ g.T
        if mask is not None:
            s = s + jnp.diag(1.0 - mask)
        lam = jnp.linalg.solve(s, r + g @ (q - x))
        return q - metric @ g.T @ lam

    x = jax.lax.fori_loop(0, iterations, step, q)
    return x, residual_fn(x)
