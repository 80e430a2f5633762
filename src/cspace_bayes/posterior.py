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
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints
from numpyro.infer import MCMC, NUTS
from scipy.optimize import least_squares, minimize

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
    "whitened_model",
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
    """The posterior mode: flat vector, its Hessian, how the optimiser ended, and the
    log posterior density there (unnormalised, as :func:`log_posterior`)."""

    flat: np.ndarray
    hessian: np.ndarray  # of the negative log posterior
    success: bool
    message: str
    evaluations: int
    log_posterior: float


def _residuals(flat, layout: Layout, length_scale: float):
    """Whitened data residuals and prior residuals: the log posterior is −½ their squared norm."""
    data = [jnp.ravel(e) for e in whitened_residuals(layout, flat)]
    return jnp.concatenate([*data, flat[layout.length_index] / length_scale])


def _objective(flat, layout: Layout, length_scale: float):
    return -log_posterior(layout, flat, length_scale)


# The layout is an argument of every compiled function, never a captured constant
# (see :class:`~cspace_bayes.likelihood.Layout`); the length scale is static.
_residuals_jit = jax.jit(_residuals, static_argnums=2)
_residuals_jac = jax.jit(jax.jacfwd(_residuals), static_argnums=2)
_objective_value = jax.jit(_objective, static_argnums=2)


def _gradient_and_hessian(flat, layout: Layout, length_scale: float):
    """The gradient and the Hessian of the objective from one forward-over-reverse pass
    (one compilation instead of two)."""

    def gradient_twice(x):
        g = jax.grad(_objective)(x, layout, length_scale)
        return g, g

    hessian, gradient = jax.jacfwd(gradient_twice, has_aux=True)(flat)
    return gradient, hessian


_objective_grad_hess = jax.jit(_gradient_and_hessian, static_argnums=2)


#: Newton steps per phase, and the Newton decrement gᵀH⁻¹g/2 (in units of log
#: density) that the search aims for: the remaining offset is then about 1e-6
#: posterior sd, and the point reached, and its Hessian, do not depend on rounding
#: (at 1e-9, on the simulated spindle, g-5's Laplace sds still moved by 2 %: its
#: posterior's curvature changes fast along its valley). Along the long
#: curved valley of a poorly determined constraint Newton crawls; a trust region
#: then takes over, for runs of at most ``TRUST_RUN`` steps, each followed by
#: Newton again, and ``TRUST_STEPS`` in all.
NEWTON_STEPS = 50
TRUST_STEPS = 2000
TRUST_RUN = 500
NEWTON_DECREMENT = 1e-12
#: Where the steps run out first, the mode counts as found when the decrement is
#: below this: the Newton step is then under 0.015 posterior sd.
FOUND_DECREMENT = 1e-4


def _saddle_free(hessian, floor: float):
    """Eigen-decomposition of the Hessian with its curvatures flipped to their
    absolute values and floored at ``floor``: a positive definite metric."""
    values, vectors = np.linalg.eigh(0.5 * (hessian + hessian.T))
    return np.maximum(np.abs(values), floor), vectors


def _newton_step(gradient, hessian, floor: float):
    """The saddle-free Newton step −|H|⁻¹g and its decrement gᵀ|H|⁻¹g/2: where the
    Hessian is not positive definite its curvatures are flipped and floored, so
    that the step goes downhill."""
    values, vectors = _saddle_free(hessian, floor)
    step = -(vectors @ ((vectors.T @ gradient) / values))
    return step, float(-(gradient @ step)) / 2


def _trust_region(value, grad_hess, x, hessian, floor: float, max_steps: int):
    """SciPy's ``trust-exact`` from ``x``, in coordinates scaled by the (saddle-free)
    ``hessian`` there: ``x = x₀ + C u`` with ``C Cᵀ = H⁻¹``, so that the trust
    region is an ellipsoid of the posterior's own shape (about 2.5 times faster
    than in the raw coordinates on the simulated spindle).

    A proposed point where the objective, its gradient or its Hessian is not
    finite (far out, two constraints of a state can become dependent) counts as
    +inf, so the step is refused and the region shrinks. SciPy builds its model at
    every proposal before testing it, so such a point is given a finite stand-in
    gradient and Hessian, which are never used.

    Returns the point reached, its objective and the number of steps.
    """
    values, vectors = _saddle_free(hessian, floor)
    scale = vectors / np.sqrt(values)
    x0 = np.asarray(x)
    memory = {}

    def evaluate(u):
        key = u.tobytes()
        if key not in memory:
            point = jnp.asarray(x0 + scale @ u)
            f = float(value(point))
            g, h = grad_hess(point)
            g, h = scale.T @ g, scale.T @ h @ scale
            if not (np.isfinite(f) and np.isfinite(g).all() and np.isfinite(h).all()):
                f, g, h = np.inf, np.zeros_like(u), np.eye(len(u))
            memory.clear()
            memory[key] = f, g, h
        return memory[key]

    result = minimize(
        lambda u: evaluate(u)[0],
        np.zeros_like(x0),
        jac=lambda u: evaluate(u)[1],
        hess=lambda u: evaluate(u)[2],
        method="trust-exact",
        options={"gtol": 1e-10, "maxiter": max_steps},
    )
    return jnp.asarray(x0 + scale @ result.x), float(result.fun), int(result.nit)


def find_mode(layout: Layout, start: np.ndarray, length_scale: float) -> Mode:
    """Maximise the log posterior.

    First SciPy's trust-region least squares on the whitened residuals (robust
    far from the mode: its Gauss–Newton model is positive semi-definite), then
    damped saddle-free Newton steps with JAX's exact Hessian, which converge
    quadratically where the posterior is close to Gaussian. Where Newton has
    not converged after ``NEWTON_STEPS`` (it crawls along the long curved valley
    of a constraint the data barely determine), SciPy's ``trust-exact`` follows
    the valley, in runs of up to ``TRUST_RUN`` steps, each followed by Newton
    again; without it the point reached depends on rounding.

    The search aims for a Newton decrement below :data:`NEWTON_DECREMENT`;
    :attr:`Mode.success` says whether it ended below :data:`FOUND_DECREMENT`.
    """
    result = least_squares(
        lambda x: np.asarray(_residuals_jit(jnp.asarray(x), layout, length_scale)),
        np.asarray(start, dtype=np.float64),
        jac=lambda x: np.asarray(_residuals_jac(jnp.asarray(x), layout, length_scale)),
        method="trf",
        x_scale="jac",
        xtol=1e-10,
        ftol=1e-10,
        max_nfev=100,
    )
    floor = 1.0 / length_scale**2  # the prior's precision bounds every curvature used

    def value(x):
        return _objective_value(x, layout, length_scale)

    memory = {}

    def grad_hess(x):
        # One entry of memory: the trust region asks for the gradient and the
        # Hessian of the same point one after the other.
        key = np.asarray(x).tobytes()
        if key not in memory:
            g, h = _objective_grad_hess(x, layout, length_scale)
            memory.clear()
            memory[key] = np.asarray(g), np.asarray(h)
        return memory[key]

    x = jnp.asarray(result.x)
    f = float(value(x))
    newton = trust = runs = 0
    while True:
        x, f, decrement, steps = _newton(value, grad_hess, x, f, floor, NEWTON_STEPS)
        newton += steps
        if decrement < NEWTON_DECREMENT or trust >= TRUST_STEPS:
            break
        # Each run is scaled by the Hessian where it starts. SciPy stops a run whose
        # scaling has gone stale far from its start ("a bad approximation"); a run
        # that goes on crawling is stopped after TRUST_RUN steps. Newton, from where
        # either stopped, often converges at once.
        candidate, f_new, steps = _trust_region(
            value, grad_hess, x, grad_hess(x)[1], floor, min(TRUST_RUN, TRUST_STEPS - trust)
        )
        trust, runs = trust + max(steps, 1), runs + 1
        if not f_new < f:
            break
        x, f = candidate, f_new
    message = f"Newton decrement {decrement:.2e} after {newton} Newton steps"
    if runs:
        message += f" and {trust} trust-region steps in {runs} run{'s' * (runs > 1)}"
    converged = decrement < FOUND_DECREMENT
    if decrement >= NEWTON_DECREMENT:
        verdict = "the mode counts as found" if converged else "not found"
        message += (
            f" (not the {NEWTON_DECREMENT:.0e} aimed for; "
            f"{'' if converged else 'not '}below {FOUND_DECREMENT:.0e}: {verdict})"
        )
    return Mode(
        flat=np.asarray(x),
        hessian=grad_hess(x)[1],
        success=converged,
        message=message,
        evaluations=int(result.nfev) + newton + trust,
        log_posterior=-f,
    )


def _newton(value, grad_hess, x, f, floor: float, max_steps: int):
    """Damped saddle-free Newton steps from ``x`` (objective ``f``) until the decrement
    is below :data:`NEWTON_DECREMENT`, the line search fails or ``max_steps`` are
    taken. Returns the point, its objective and decrement, and the steps taken."""
    decrement, steps = np.inf, 0
    while steps < max_steps:
        steps += 1
        step, decrement = _newton_step(*grad_hess(x), floor)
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
    if steps == max_steps or not np.isfinite(decrement):
        _, decrement = _newton_step(*grad_hess(x), floor)
    return x, f, decrement, steps


def laplace_cov(layout: Layout, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
    """Laplace covariance of the flat vector and sds of every constraint's (b, c, d, e, f).

    The flat covariance is the inverse Hessian of the negative log posterior; the
    constraint parameters' sds follow by the delta method. Where the Hessian is not
    positive definite (a mode search that stalled on the side of a curved valley,
    reported in :attr:`Mode.message`), each negative curvature is flipped to its
    absolute value, as in the saddle-free Newton step, so that the covariance is a
    valid one: an approximation, of a point that is only nearly a mode.
    """
    values, vectors = np.linalg.eigh(0.5 * (mode.hessian + mode.hessian.T))
    values = np.abs(values)
    values = np.maximum(values, values.max() * np.finfo(np.float64).eps)
    cov = (vectors / values) @ vectors.T
    cov = 0.5 * (cov + cov.T)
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


# Jitted, so that NUTS traces and batches the density once rather than at every use.
_log_density_y_jit = jax.jit(_log_density_y, static_argnums=3)

_density_hess = jax.jit(
    jax.hessian(lambda y, layout, alpha0, scale: -_log_density_y(layout, y, alpha0, scale)),
    static_argnums=3,
)


def whitened_model(layout: Layout, white: Whitening, length_scale: float):
    r"""The posterior as a numpyro model in whitened coordinates ``z`` (see :class:`Whitening`).

    ``z`` has an improper flat base measure and the whole log density enters as
    one ``numpyro.factor``; the data travel in ``layout``, a model argument.
    """
    z = numpyro.sample(
        "z", dist.ImproperUniform(constraints.real_vector, (), event_shape=(layout.size,))
    )
    y = white.y0 + white.chol @ z
    numpyro.factor("log_density", _log_density_y_jit(layout, y, white.alpha0, length_scale))


def whitening(layout: Layout, mode: Mode, length_scale: float) -> Whitening:
    """The whitening of the posterior at its mode (see :class:`Whitening`)."""
    nv = len(layout.vertices)
    _, _, alpha0 = layout.split(jnp.asarray(mode.flat))
    alpha0 = np.asarray(alpha0)
    y0 = np.asarray(mode.flat).copy()
    y0[2 * nv + 1 :: 2] = 0.0
    hessian = _density_hess(jnp.asarray(y0), layout, jnp.asarray(alpha0), length_scale)
    hessian = np.asarray(hessian)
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


@jax.jit
def _draw_params(z, layout: Layout, white: Whitening):
    """Every constraint's (b, c, d, e, f) (chain, draw, m, 5) from whitened draws z."""

    def one(z):
        flat = _flat_from_y(layout, white.y0 + white.chol @ z, white.alpha0)
        return constraint_params(layout, flat)

    return jax.vmap(jax.vmap(one))(z)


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
    chain_method: str = "vectorized",
    progress: bool = False,
) -> Samples:
    """Sample the posterior with numpyro's NUTS in whitened coordinates, from the mode.

    Every chain starts at the mode; the dense mass matrix is adapted from the
    identity, which the whitening makes a good first guess. ``max_tree_depth``
    bounds a trajectory at 2**depth leapfrog steps (numpyro's default, 10).

    ``chain_method`` is numpyro's: ``"vectorized"`` (the default) runs the chains
    in lockstep on one device; ``"parallel"`` runs one chain per host device,
    which needs ``jax.local_device_count() >= chains`` (set the XLA host device
    count before JAX starts; otherwise this falls back to ``"vectorized"``).
    Measured here (jax 0.12.1, numpyro 0.22, CPU): with chains on several host
    devices the process's memory grew by about 250 kB per leapfrog step and
    chain, so the default run of the simulated spindle (4 × 2000 iterations)
    was killed at 24 GB; vectorized chains stay near 1 GB.
    """
    white = whitening(layout, mode, length_scale)
    white = Whitening(*(jnp.asarray(a) for a in white))
    kernel = NUTS(whitened_model, dense_mass=True, max_tree_depth=max_tree_depth)
    method = chain_method
    if method == "parallel" and jax.local_device_count() < chains:
        method = "vectorized"
    mcmc = MCMC(
        kernel,
        num_warmup=warmup,
        num_samples=draws,
        num_chains=chains,
        chain_method=method,
        progress_bar=progress,
    )
    shape = (chains, layout.size) if chains > 1 else (layout.size,)
    with warnings.catch_warnings():
        # numpyro warns when chains outnumber devices; "vectorized" is then chosen on purpose.
        warnings.filterwarnings("ignore", message="There are not enough devices")
        mcmc.run(
            jax.random.PRNGKey(seed),
            layout,
            white,
            length_scale,
            init_params={"z": jnp.zeros(shape)},
            extra_fields=("diverging", "energy", "num_steps", "accept_prob"),
        )
    params = _draw_params(mcmc.get_samples(group_by_chain=True)["z"], layout, white)
    extra = mcmc.get_extra_fields(group_by_chain=True)
    stats = {
        "diverging": np.asarray(extra["diverging"]),
        "energy": np.asarray(extra["energy"]),
        "n_steps": np.asarray(extra["num_steps"]),
        "acceptance_rate": np.asarray(extra["accept_prob"]),
    }
    return Samples(params=np.asarray(params), stats=stats)
