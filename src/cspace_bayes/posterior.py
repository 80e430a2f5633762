r"""Priors, the posterior mode with Laplace standard deviations, and NUTS.

Priors (weakly informative, on the task's length scale :math:`L`,
``[prior] length_scale`` in the task file, default 1 m):

.. math::

    c, d \sim N(0, L^2) \text{ per vertex}, \qquad b \sim N(0, L^2) \text{ per edge}, \qquad
    \alpha \text{ uniform on the circle per edge}.

The mode is found by least squares on the whitened residuals from a
noise-aware algebraic start (:mod:`cspace_bayes.fns`); NUTS (numpyro) then
samples in coordinates whitened by the Laplace covariance at the mode, with the
normal's angle mapped onto the half-circle around the mode's (see
:class:`Whitening`), so the sign symmetry :math:`(b, e, f) \to (-b, -e, -f)`
cannot split the chains.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import MCMC, NUTS
from scipy.optimize import least_squares

from cspace_bayes.likelihood import (
    Layout,
    constraint_params,
    constraint_sd,
    log_likelihood,
    whitened_residuals,
)

__all__ = [
    "Mode",
    "Samples",
    "Whitening",
    "find_mode",
    "initial_flat",
    "laplace_cov",
    "log_posterior",
    "run_nuts",
    "whitening",
]


def log_prior(layout: Layout, flat, length_scale: float):
    """Normal(0, L²) on every c, d and b; the angles' prior is uniform (a constant)."""
    return -0.5 * jnp.sum((flat[layout.length_index] / length_scale) ** 2)


def log_posterior(layout: Layout, flat, length_scale: float):
    """Unnormalised log posterior density of the flat parameter vector."""
    return log_prior(layout, flat, length_scale) + log_likelihood(layout, flat)


def initial_flat(layout: Layout, params: np.ndarray, length_scale: float) -> np.ndarray:
    """A starting point from per-constraint estimates (e.g. TLS), ``params`` (m, 5).

    Each feature takes the estimate of the constraint with the largest data set
    among those that use it; lengths beyond three prior scales are pulled back
    to the prior's centre (TLS on narrow data can be metres off).
    """
    sizes = np.zeros(len(layout.constraints))
    for group in layout.groups:
        sizes[list(group.constraints)] += len(group.q)
    order = np.argsort(-sizes, kind="stable")
    vertex_cd = np.zeros((len(layout.vertices), 2))
    edge = np.zeros((len(layout.edges), 2))
    seen_v, seen_e = set(), set()
    for k in order:
        b, c, d, e, f = params[k]
        v, g = layout.vertex_of[k], layout.edge_of[k]
        if v not in seen_v:
            vertex_cd[v] = [c, d]
            seen_v.add(v)
        if g not in seen_e:
            edge[g] = [b, math.atan2(f, e)]
            seen_e.add(g)
    too_far = np.abs(vertex_cd) > 3 * length_scale
    vertex_cd[too_far] = 0.0
    edge[np.abs(edge[:, 0]) > 3 * length_scale, 0] = 0.0
    return np.concatenate([vertex_cd.ravel(), edge.ravel()])


class Mode(NamedTuple):
    """The posterior mode: flat vector, its Hessian, and how the optimiser ended."""

    flat: np.ndarray
    hessian: np.ndarray  # of the negative log posterior
    success: bool
    message: str
    evaluations: int


def _residual_vector(layout: Layout, length_scale: float):
    """Whitened data residuals and prior residuals: the log posterior is −½ their squared norm."""
    length_index = layout.length_index

    def residuals(flat):
        data = [jnp.ravel(e) for e in whitened_residuals(layout, flat)]
        return jnp.concatenate([*data, flat[length_index] / length_scale])

    return residuals


#: Newton steps after least squares, and the Newton decrement gᵀH⁻¹g/2 (in units
#: of log density) below which the mode counts as found: the remaining offset is
#: then about 1e-4 posterior sd. Along the curved valley of a poorly determined
#: constraint Newton can stall above it; the mode is then reported as not converged
#: (still a fine start for NUTS).
NEWTON_STEPS = 50
NEWTON_DECREMENT = 1e-9


def find_mode(layout: Layout, start: np.ndarray, length_scale: float) -> Mode:
    """Maximise the log posterior.

    First SciPy's trust-region least squares on the whitened residuals (robust
    far from the mode: its Gauss–Newton model is positive semi-definite), then
    damped Newton steps with JAX's exact Hessian, which converge quadratically
    along the soft, curved directions where least squares crawls.
    """
    residuals = _residual_vector(layout, length_scale)
    fun = jax.jit(residuals)
    jac = jax.jit(jax.jacfwd(residuals))
    result = least_squares(
        lambda x: np.asarray(fun(jnp.asarray(x))),
        np.asarray(start, dtype=np.float64),
        jac=lambda x: np.asarray(jac(jnp.asarray(x))),
        method="trf",
        x_scale="jac",
        xtol=1e-10,
        ftol=1e-10,
        max_nfev=100,
    )

    def objective(x):
        return -log_posterior(layout, x, length_scale)

    value = jax.jit(objective)
    grad = jax.jit(jax.grad(objective))
    hess = jax.jit(jax.hessian(objective))
    x = jnp.asarray(result.x)
    f, decrement, steps = float(value(x)), np.inf, 0
    while steps < NEWTON_STEPS:
        steps += 1
        g, h = np.asarray(grad(x)), np.asarray(hess(x))
        values, vectors = np.linalg.eigh(0.5 * (h + h.T))
        # Where the Hessian is not positive definite, flip and floor its curvature
        # (a saddle-free Newton step), so that every step goes downhill.
        values = np.maximum(np.abs(values), 1.0 / length_scale**2)
        step = -(vectors @ ((vectors.T @ g) / values))
        decrement = float(-(g @ step)) / 2
        if decrement < NEWTON_DECREMENT:
            break
        t = 1.0
        while t > 1e-6:
            candidate = x + t * jnp.asarray(step)
            f_new = float(value(candidate))
            if f_new <= f - 0.25 * t * 2 * decrement:  # Armijo on the decrement
                x, f = candidate, f_new
                break
            t /= 2
        else:
            break
    flat = np.asarray(x)
    converged = decrement < NEWTON_DECREMENT
    return Mode(
        flat=flat,
        hessian=np.asarray(hess(x)),
        success=converged,
        message=(
            f"Newton decrement {decrement:.2e} after {steps} Newton steps"
            + ("" if converged else f" (not below {NEWTON_DECREMENT:.0e})")
        ),
        evaluations=int(result.nfev) + steps,
    )


def laplace_cov(layout: Layout, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
    """Laplace covariance of the flat vector and sds of every constraint's (b, c, d, e, f).

    The flat covariance is the inverse Hessian of the negative log posterior; the
    constraint parameters' sds follow by the delta method.
    """
    cov = np.linalg.pinv(mode.hessian, hermitian=True)
    return cov, constraint_sd(layout, mode.flat, cov)


class Whitening(NamedTuple):
    r"""Coordinates in which the posterior is close to N(0, I): :math:`y = y_0 + L z`.

    :math:`y = (c, d \text{ per vertex}; b, w \text{ per edge})` with the normal angle
    :math:`\alpha = \alpha_0 + \tfrac{\pi}{2}\tanh w`, so each line has exactly one
    normal within a quarter-turn of the mode's :math:`\alpha_0` (the sign symmetry
    cannot split chains) and the uniform prior on lines becomes the density
    :math:`\propto 1 - \tanh^2 w`. :math:`L` is the Cholesky factor of the inverse
    Hessian of :math:`-\log p(y)` at the mode (the Laplace covariance).
    """

    y0: np.ndarray
    chol: np.ndarray
    alpha0: np.ndarray


def _flat_from_y(layout: Layout, y, alpha0):
    nv = len(layout.vertices)
    edge = y[2 * nv :].reshape(-1, 2)
    alpha = alpha0 + 0.5 * math.pi * jnp.tanh(edge[:, 1])
    return layout.join(y[: 2 * nv].reshape(nv, 2), edge[:, 0], alpha)


def _log_density_y(layout: Layout, y, alpha0, length_scale):
    nv = len(layout.vertices)
    w = y[2 * nv :].reshape(-1, 2)[:, 1]
    jacobian = jnp.sum(jnp.log1p(-(jnp.tanh(w) ** 2)))
    return log_posterior(layout, _flat_from_y(layout, y, alpha0), length_scale) + jacobian


def whitening(layout: Layout, mode: Mode, length_scale: float) -> Whitening:
    """The whitening of the posterior at its mode (see :class:`Whitening`)."""
    nv = len(layout.vertices)
    _, _, alpha0 = layout.split(jnp.asarray(mode.flat))
    alpha0 = np.asarray(alpha0)
    y0 = np.asarray(mode.flat).copy()
    y0[2 * nv + 1 :: 2] = 0.0
    hessian = np.asarray(
        jax.jit(jax.hessian(lambda y: -_log_density_y(layout, y, alpha0, length_scale)))(
            jnp.asarray(y0)
        )
    )
    values, vectors = np.linalg.eigh(0.5 * (hessian + hessian.T))
    # A mode not fully converged can leave a direction of negative curvature; the
    # prior bounds every length, so its precision 1/L² is the floor used there.
    values = np.maximum(values, 1.0 / length_scale**2)
    cov = (vectors / values) @ vectors.T
    return Whitening(y0=y0, chol=np.linalg.cholesky(cov), alpha0=alpha0)


class Samples(NamedTuple):
    """Draws of every constraint's parameters and NUTS's per-draw statistics."""

    params: np.ndarray  # (chain, draw, m, 5)
    stats: dict  # name -> (chain, draw)


def run_nuts(
    layout: Layout,
    mode: Mode,
    length_scale: float,
    *,
    seed: int,
    chains: int,
    draws: int,
    warmup: int,
    max_tree_depth: int = 10,
    progress: bool = False,
) -> Samples:
    """Sample the posterior with numpyro's NUTS in whitened coordinates, from the mode.

    Every chain starts at the mode; the dense mass matrix is adapted from the
    identity, which the whitening makes a good first guess. ``max_tree_depth``
    bounds a trajectory at 2**depth leapfrog steps (numpyro's default, 10).
    """
    white = whitening(layout, mode, length_scale)
    y0, chol, alpha0 = (jnp.asarray(a) for a in white)

    def potential(z):
        return -_log_density_y(layout, y0 + chol @ z, alpha0, length_scale)

    kernel = NUTS(potential_fn=potential, dense_mass=True, max_tree_depth=max_tree_depth)
    method = "parallel" if jax.local_device_count() >= chains else "vectorized"
    mcmc = MCMC(
        kernel,
        num_warmup=warmup,
        num_samples=draws,
        num_chains=chains,
        chain_method=method,
        progress_bar=progress,
    )
    init = jnp.zeros((chains, layout.size)) if chains > 1 else jnp.zeros(layout.size)
    with warnings.catch_warnings():
        # numpyro warns when chains outnumber devices; "vectorized" is then chosen on purpose.
        warnings.filterwarnings("ignore", message="There are not enough devices")
        mcmc.run(
            jax.random.PRNGKey(seed),
            init_params=init,
            extra_fields=("diverging", "energy", "num_steps", "accept_prob"),
        )
    z = mcmc.get_samples(group_by_chain=True)  # (chain, draw, P)
    y = y0 + jnp.einsum("pq,cdq->cdp", chol, z)
    flat = jax.vmap(jax.vmap(lambda v: _flat_from_y(layout, v, alpha0)))(y)
    params = jax.vmap(jax.vmap(lambda x: constraint_params(layout, x)))(flat)
    extra = mcmc.get_extra_fields(group_by_chain=True)
    stats = {
        "diverging": np.asarray(extra["diverging"]),
        "energy": np.asarray(extra["energy"]),
        "n_steps": np.asarray(extra["num_steps"]),
        "acceptance_rate": np.asarray(extra["accept_prob"]),
    }
    return Samples(params=np.asarray(params), stats=stats)
