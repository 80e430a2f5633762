r"""Priors, and the posterior mode with Laplace standard deviations.

Priors (weakly informative, on the length scale :math:`L_p` of the feature's part
:math:`p`: ``[prior] length_scale`` in the task file, default 1 m, or the part's own
``[prior] <part>_length_scale``):

.. math::

    c, d \sim N(0, L_p^2) \text{ per vertex}, \qquad b \sim N(0, L_p^2) \text{ per edge},
    \qquad \alpha \text{ uniform on the circle per edge}.

Every function here that takes ``length_scale`` takes either one :math:`L` for every
feature or a tuple with one per length parameter (:func:`prior_scales`).

The mode is found by least squares on the whitened residuals from a
noise-aware algebraic start (:mod:`cspace_bayes.fns`), then Newton and
trust-region steps (:func:`find_mode`); NUTS starts there
(:mod:`cspace_bayes.sampling`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares

from cspace_bayes.anchors import Anchors, from_anchored, make_anchors, to_anchored
from cspace_bayes.dependence import one_surface
from cspace_bayes.likelihood import (
    Layout,
    constraint_params,
    constraint_sd,
    likelihood_derivatives,
    whitened_residuals,
)
from cspace_bayes.profile import laplace_widening
from cspace_bayes.robust import (
    initial_nuisance,
    likelihood_and_responsibilities,
    model_log_likelihood,
    nuisance_log_prior,
    robust_derivatives,
)
from cspace_bayes.trust import minimize_finite

__all__ = [
    "LAPLACE_DRAWS",
    "Mode",
    "covariance",
    "find_mode",
    "finite_start",
    "held_positions",
    "initial_flat",
    "laplace_cov",
    "laplace_draws",
    "length_scales",
    "log_posterior",
    "log_prior",
    "prior_bounded_covariance",
    "prior_floor",
    "prior_scales",
    "profile_widening",
    "saddle_free",
]


def prior_scales(layout: Layout, scale_of_part) -> tuple[float, ...]:
    """The prior length scale of every length parameter (each vertex's c and d, then each
    edge's b, in :attr:`~cspace_bayes.likelihood.Layout.length_index` order), from
    ``scale_of_part(part)`` (for example :meth:`cspace_bayes.task.Task.prior_scale`).

    A tuple, so that compiled functions can take it as a static argument, as a float.
    """
    vertices = [scale_of_part(f.part) for f in layout.vertices for _ in range(2)]
    return tuple(float(v) for v in vertices + [scale_of_part(f.part) for f in layout.edges])


def length_scales(layout: Layout, length_scale) -> np.ndarray:
    """``length_scale`` (one float, or one per length parameter) as an array with one
    scale per length parameter, shape ``(len(layout.length_index),)``.

    >>> from cspace_bayes.likelihood import Layout
    >>> length_scales(Layout((), (), (), (), (), ()), 1.0).shape
    (0,)
    """
    n = len(layout.length_index)
    return np.broadcast_to(np.asarray(length_scale, dtype=np.float64), (n,)).copy()


def prior_floor(layout: Layout, length_scale) -> float:
    r"""The prior's least precision, :math:`1 / \max_p L_p^2`: no direction of the
    posterior is less curved than this (a floor for saddle-free steps and covariances)."""
    scale = length_scales(layout, length_scale)
    return 1.0 / float(scale.max() if scale.size else np.max(length_scale)) ** 2


def log_prior(layout: Layout, flat, length_scale):
    """Normal(0, L²) on every c, d and b (L per length parameter, :func:`length_scales`);
    the angles' prior is uniform (a constant); with the robust likelihood, its nuisance
    parameters' prior (:func:`~cspace_bayes.robust.nuisance_log_prior`)."""
    scale = jnp.asarray(length_scales(layout, length_scale))
    value = -0.5 * jnp.sum((flat[layout.length_index] / scale) ** 2)
    if layout.robust is not None:
        value = value + nuisance_log_prior(layout, flat)
    return value


def log_posterior(layout: Layout, flat, length_scale):
    """Unnormalised log posterior density of the flat parameter vector (the features,
    then any free nuisance parameters of the robust likelihood)."""
    return log_prior(layout, flat, length_scale) + model_log_likelihood(layout, flat)


def initial_flat(layout: Layout, params: np.ndarray, length_scale) -> np.ndarray:
    """A starting point from per-constraint estimates (e.g. TLS), ``params`` (m, 5).

    Each feature takes the estimate of the constraint with the largest data set
    among those that use it; lengths beyond three prior scales are pulled back
    to the prior's centre (TLS on narrow data can be metres off).
    """
    order = np.argsort(-layout.constraint_samples, kind="stable")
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
    scale = length_scales(layout, length_scale)
    nv = len(layout.vertices)
    too_far = np.abs(vertex_cd) > 3 * scale[: 2 * nv].reshape(nv, 2)
    vertex_cd[too_far] = 0.0
    edge[np.abs(edge[:, 0]) > 3 * scale[2 * nv :], 0] = 0.0
    return np.concatenate([vertex_cd.ravel(), edge.ravel()])


class Mode(NamedTuple):
    """The posterior mode: flat vector, its Hessian, how the optimiser ended, and the
    log posterior density there (unnormalised, as :func:`log_posterior`); ``held``, the
    indices of the constraints whose features the search held where it started
    (:func:`find_mode`'s ``held``), none for a mode in every feature."""

    flat: np.ndarray
    hessian: np.ndarray  # of the negative log posterior
    success: bool
    message: str
    evaluations: int
    log_posterior: float
    held: tuple[int, ...] = ()


def _residuals(flat, layout: Layout, length_scale):
    """Whitened data residuals and prior residuals of the features, every sample explained
    by its label at the stated noise: the plain log posterior is −½ their squared norm."""
    data = [jnp.ravel(e) for e in whitened_residuals(layout, flat)]
    scale = jnp.asarray(length_scales(layout, length_scale))
    return jnp.concatenate([*data, flat[layout.length_index] / scale])


def _objective(flat, layout: Layout, length_scale):
    return -log_posterior(layout, flat, length_scale)


# The layout is an argument of every compiled function, never a captured constant
# (see :class:`~cspace_bayes.likelihood.Layout`); the length scale is static.
_residuals_jit = jax.jit(_residuals, static_argnums=2)
_residuals_jac = jax.jit(jax.jacfwd(_residuals), static_argnums=2)
_objective_jit = jax.jit(_objective, static_argnums=2)
_log_prior_jit = jax.jit(log_prior, static_argnums=2)


def _objective_value(flat, layout: Layout, length_scale):
    """The negative log posterior, compiled. With the robust likelihood, its data part
    is the program that also gives each sample's responsibilities
    (:func:`~cspace_bayes.robust.likelihood_and_responsibilities`): one compilation
    fewer per fit."""
    if layout.robust is None:
        return _objective_jit(flat, layout, length_scale)
    data = likelihood_and_responsibilities(layout, flat)[0]
    return -(_log_prior_jit(layout, flat, length_scale) + data)


def _gradient_and_hessian(flat, layout: Layout, length_scale):
    """The gradient and the Hessian of the objective: on the fast path from the
    likelihood's per-state blocks (:func:`~cspace_bayes.likelihood.likelihood_derivatives`,
    about 3 times faster on the simulated spindle; for the robust likelihood
    :func:`~cspace_bayes.robust.robust_derivatives`, 14 times faster on a seven-constraint
    catalogue scene), otherwise from one forward-over-reverse pass (one compilation
    instead of two)."""
    robust = layout.robust is not None
    if (robust and layout.nuisance is None) or (not robust and layout.batches is not None):
        if robust:
            gradient, hessian = robust_derivatives(layout, flat)
        else:
            gradient, hessian = likelihood_derivatives(layout, flat)
        prior_gradient = jax.grad(log_prior, argnums=1)(layout, flat, length_scale)
        prior_hessian = jax.hessian(log_prior, argnums=1)(layout, flat, length_scale)
        return -(prior_gradient + gradient), -(prior_hessian + hessian)

    def gradient_twice(x):
        g = jax.grad(_objective)(x, layout, length_scale)
        return g, g

    hessian, gradient = jax.jacfwd(gradient_twice, has_aux=True)(flat)
    return gradient, hessian


_objective_grad_hess = jax.jit(_gradient_and_hessian, static_argnums=2)

_from_anchored_jit = jax.jit(from_anchored)


def _plain(layout: Layout) -> Layout:
    """The plain likelihood's layout of the same samples. The anchored maps touch the
    features alone (the robust likelihood's nuisance parameters pass through them), so
    they are compiled for this layout, and the robust stage uses the plain search's."""
    return layout.replace(robust=None, robust_samples=None, nuisance=None)


def _to_flat(layout: Layout, anchors: Anchors, y) -> np.ndarray:
    """The flat vector from the anchored one (:func:`~cspace_bayes.anchors.from_anchored`),
    compiled for the features of :func:`_plain`."""
    size, y = layout.size, np.asarray(y)
    features = _from_anchored_jit(_plain(layout), anchors, y[:size])
    return np.concatenate([np.asarray(features), np.asarray(y[size:])])


@jax.jit
def _anchor_chain(layout: Layout, anchors: Anchors, y, gradient):
    r"""What carries the flat vector's gradient g and Hessian H to the anchored
    coordinates y (:mod:`cspace_bayes.anchors`): :math:`J = \partial x/\partial y` and
    :math:`\sum_i g_i \nabla^2_y x_i`, so that :math:`\nabla_y = J^\top g` and
    :math:`\nabla^2_y = J^\top H J + \sum_i g_i \nabla^2_y x_i`. Small: the map alone,
    not the likelihood, is differentiated."""
    jac = jax.jacfwd(from_anchored, argnums=2)(layout, anchors, y)
    curvature = jax.hessian(lambda v: jnp.dot(gradient, from_anchored(layout, anchors, v)))(y)
    return jac, curvature


def _anchored_grad_hess(layout: Layout, anchors: Anchors, y, length_scale):
    """The gradient and Hessian of the negative log posterior in the anchored
    coordinates ``y``, NumPy arrays: the flat vector's, carried by
    :func:`_anchor_chain` (the features'; the nuisance parameters are the same in
    both). What :func:`find_mode` steps with."""
    size, y = layout.size, np.asarray(y)
    g, h = (
        np.asarray(a)
        for a in _objective_grad_hess(_to_flat(layout, anchors, y), layout, length_scale)
    )
    jac_x, curvature_x = (
        np.asarray(a) for a in _anchor_chain(_plain(layout), anchors, y[:size], g[:size])
    )
    jac, curvature = np.eye(len(g)), np.zeros((len(g), len(g)))
    jac[:size, :size], curvature[:size, :size] = jac_x, curvature_x
    return jac.T @ g, jac.T @ h @ jac + curvature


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


def saddle_free(hessian, floor: float | None = None):
    """Eigen-decomposition of the Hessian with its curvatures flipped to their
    absolute values and floored at ``floor``: a positive definite metric.

    ``floor`` defaults to the largest curvature times the float64 epsilon, the
    smallest that keeps the inverse finite. This is the one way from a Hessian to a
    metric or a covariance in cspace_bayes (:func:`covariance`; the sampler's
    whitening takes its square root).
    """
    values, vectors = np.linalg.eigh(0.5 * (hessian + hessian.T))
    values = np.abs(values)
    if floor is None:
        floor = values.max() * np.finfo(np.float64).eps
    return np.maximum(values, floor), vectors


def covariance(hessian, floor: float | None = None) -> np.ndarray:
    r"""The covariance :math:`|H|^{-1}` of a Hessian treated by :func:`saddle_free`.

    Examples
    --------
    >>> covariance(np.array([[4.0, 0.0], [0.0, -0.25]]))  # the negative curvature flipped
    array([[0.25, 0.  ],
           [0.  , 4.  ]])
    """
    values, vectors = saddle_free(hessian, floor)
    cov = (vectors / values) @ vectors.T
    return 0.5 * (cov + cov.T)


def _newton_step(gradient, hessian, floor: float):
    """The saddle-free Newton step −|H|⁻¹g and its decrement gᵀ|H|⁻¹g/2: where the
    Hessian is not positive definite its curvatures are flipped and floored, so
    that the step goes downhill."""
    values, vectors = saddle_free(hessian, floor)
    step = -(vectors @ ((vectors.T @ gradient) / values))
    return step, float(-(gradient @ step)) / 2


def _trust_region(value, grad_hess, x, hessian, floor: float, max_steps: int):
    """SciPy's ``trust-exact`` from ``x``, in coordinates scaled by the (saddle-free)
    ``hessian`` there: ``x = x₀ + C u`` with ``C Cᵀ = H⁻¹``, so that the trust
    region is an ellipsoid of the posterior's own shape (about 2.5 times faster
    than in the raw coordinates on the simulated spindle).

    A proposed point where the objective, its gradient or its Hessian is not
    finite (far out, two constraints of a state can become dependent) is refused
    (:func:`cspace_bayes.trust.minimize_finite`).

    Returns the point reached, its objective and the number of steps.
    """
    values, vectors = saddle_free(hessian, floor)
    scale = vectors / np.sqrt(values)
    x0 = np.asarray(x)

    def evaluate(u):
        point = jnp.asarray(x0 + scale @ u)
        g, h = (np.asarray(a) for a in grad_hess(point))
        return float(value(point)), scale.T @ g, scale.T @ h @ scale

    u, f, steps = minimize_finite(evaluate, np.zeros_like(x0), max_steps=max_steps, gtol=1e-10)
    return jnp.asarray(x0 + scale @ u), f, steps


#: The Cauchy loss's scale, in noise sds, of the robust likelihood's least-squares start:
#: residuals up to a few sds count nearly fully, glitches of tens of sds barely.
ROBUST_START_SCALE = 3.0


#: Turns of the edges' normals (radians) tried, in order, where the residuals are not
#: finite at a start: two surfaces of a state that coincide there have a singular
#: noise covariance.
START_TURNS = (0.02, 0.05, 0.1, 0.2, 0.5)


def finite_start(layout: Layout, start, length_scale) -> np.ndarray:
    """``start``, or where the whitened residuals are not finite there, the start with
    every edge's normal turned by the first of :data:`START_TURNS` that makes them
    finite (times a fixed standard normal draw per edge), and failing that with every
    vertex moved too, by a tenth of the turn times the prior's length scale.

    Raises
    ------
    ValueError
        When no turn makes them finite.
    """
    start = np.asarray(start, dtype=np.float64)

    def finite(x):
        return bool(np.all(np.isfinite(_residuals_jit(jnp.asarray(x), layout, length_scale))))

    if finite(start):
        return start
    nv = len(layout.vertices)
    alphas = layout.angle_index
    # Fixed pseudo-random directions (seed 0), so that no two features move alike.
    turns = np.random.default_rng(0).standard_normal(len(start))
    for move_vertices in (False, True):
        for turn in START_TURNS:
            moved = start.copy()
            moved[alphas] += turn * turns[alphas]
            if move_vertices:  # two vertices at one point: move them apart as well
                scale = length_scales(layout, length_scale)[: 2 * nv]
                moved[: 2 * nv] += 0.1 * turn * scale * turns[: 2 * nv]
            if finite(moved):
                return moved
    raise ValueError(
        "the whitened residuals are not finite at the start of the mode search, however the "
        "features are moved: check the task's noise and the data"
    )


def held_positions(layout: Layout, anchors: Anchors, held) -> np.ndarray:
    """Positions in the flat (and the anchored) vector of the features of the
    constraints ``held``: each one's vertex and edge, and the vertex of each held
    edge's anchor constraint (:mod:`cspace_bayes.anchors`), so that holding them in
    the anchored coordinates holds them in the flat vector too.

    Examples
    --------
    >>> from cspace_bayes.anchors import make_anchors
    >>> from cspace_bayes.problem import make_layout
    >>> from cspace_bayes.simulate import example_problem
    >>> layout = make_layout(example_problem())
    >>> held_positions(layout, make_anchors(layout), [1]).tolist()
    [0, 1, 4, 5]
    """
    vertices = {layout.vertex_of[k] for k in held}
    edges = {layout.edge_of[k] for k in held}
    vertices |= {layout.vertex_of[k] for k in (anchors.anchor_of[e] for e in edges) if k >= 0}
    slots = [s for v in vertices for s in layout.vertex_slots(v)]
    slots += [s for e in edges for s in layout.edge_slots(e)]
    return np.array(sorted(slots), dtype=int)


def find_mode(layout: Layout, start: np.ndarray, length_scale, held=()) -> Mode:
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

    With the robust likelihood (``layout.robust``), ``start`` may hold the features
    alone; its free nuisance parameters then start from
    :func:`~cspace_bayes.robust.initial_nuisance`. The least squares, on the features
    at the stated noise, use SciPy's Cauchy loss (scale :data:`ROBUST_START_SCALE`
    noise sds) so that glitches do not drag the start, and the Newton and trust-region
    steps then work on the robust posterior itself.

    The Newton and trust-region steps are taken in the anchored coordinates of
    :mod:`cspace_bayes.anchors` (each edge's offset at its data), in which a loosely
    determined vertex's valley is nearly straight: on the simulated spindle 37
    trust-region steps instead of 500 in the flat vector, and with the robust likelihood
    19 instead of 688.

    ``held`` lists constraints whose features stay where ``start`` has them
    (:func:`held_positions`): the mode is then that of the other coordinates.
    """
    start = np.asarray(start, dtype=np.float64)
    tail = start[layout.size :]
    if layout.full_size > layout.size and tail.size == 0:
        tail = initial_nuisance(layout.robust)
    # The least squares see the plain likelihood's residuals: the plain layout of the same
    # samples, whose compiled functions the plain mode search before has already made.
    plain = _plain(layout)
    start = finite_start(plain, start[: layout.size], length_scale)
    anchors = make_anchors(layout)
    fixed = held_positions(layout, anchors, held)
    # The coordinates that move (u below), features then nuisance parameters, and the
    # features among them.
    free = np.setdiff1d(np.arange(layout.size + len(tail)), fixed)
    moved = free[free < layout.size]
    # The Jacobian's columns of those; all of them uncopied where none is held (a copy
    # changes SciPy's rounding).
    cols = slice(None) if fixed.size == 0 else moved

    def features(u):
        x = start.copy()
        x[moved] = u
        return jnp.asarray(x)

    robust = {"loss": "cauchy", "f_scale": ROBUST_START_SCALE} if layout.robust else {}
    result = least_squares(
        lambda u: np.asarray(_residuals_jit(features(u), plain, length_scale)),
        start[moved],
        jac=lambda u: np.asarray(_residuals_jac(features(u), plain, length_scale))[:, cols],
        method="trf",
        x_scale="jac",
        xtol=1e-10,
        ftol=1e-10,
        max_nfev=100,
        **robust,
    )
    # The prior's least precision bounds every curvature used.
    floor = prior_floor(layout, length_scale)
    # The steps move the anchored coordinates other than the held ones: u = y[free].
    y_start = to_anchored(layout, anchors, np.concatenate([np.asarray(features(result.x)), tail]))

    def anchored(u):
        y = y_start.copy()
        y[free] = np.asarray(u)
        return y

    def value(u):
        return _objective_value(_to_flat(layout, anchors, anchored(u)), layout, length_scale)

    memory = {}

    def grad_hess(u):
        # One entry of memory: the trust region asks for the gradient and the
        # Hessian of the same point one after the other.
        key = np.asarray(u).tobytes()
        if key not in memory:
            memory.clear()
            g, h = _anchored_grad_hess(layout, anchors, anchored(u), length_scale)
            memory[key] = g[free], h[np.ix_(free, free)]
        return memory[key]

    y = jnp.asarray(y_start[free])
    f = float(value(y))
    newton = trust = runs = 0
    while True:
        y, f, decrement, steps = _newton(value, grad_hess, y, f, floor, NEWTON_STEPS)
        newton += steps
        if decrement < NEWTON_DECREMENT or trust >= TRUST_STEPS:
            break
        # Each run is scaled by the Hessian where it starts. SciPy stops a run whose
        # scaling has gone stale far from its start ("a bad approximation"); a run
        # that goes on crawling is stopped after TRUST_RUN steps. Newton, from where
        # either stopped, often converges at once.
        candidate, f_new, steps = _trust_region(
            value, grad_hess, y, grad_hess(y)[1], floor, min(TRUST_RUN, TRUST_STEPS - trust)
        )
        trust, runs = trust + max(steps, 1), runs + 1
        if not f_new < f:
            break
        y, f = candidate, f_new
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
    flat = _to_flat(layout, anchors, anchored(y))
    flat[fixed] = start[fixed]  # as they were, not as the anchored round trip rounds them
    return Mode(
        flat=np.asarray(flat),
        hessian=np.asarray(_objective_grad_hess(flat, layout, length_scale)[1]),
        success=converged,
        message=message,
        evaluations=int(result.nfev) + newton + trust,
        log_posterior=-f,
        held=tuple(int(k) for k in held),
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


def laplace_cov(
    layout: Layout, mode: Mode, pairs=None, length_scale=None
) -> tuple[np.ndarray, np.ndarray]:
    """Laplace covariance of the flat vector and sds of every constraint's (b, c, d, e, f).

    The flat covariance is the inverse Hessian of the negative log posterior; the
    constraint parameters' sds follow by the delta method. Where the Hessian is not
    positive definite (a mode search that stalled on the side of a curved valley,
    reported in :attr:`Mode.message`), each negative curvature is flipped to its
    absolute value, as in the saddle-free Newton step, so that the covariance is a
    valid one: an approximation, of a point that is only nearly a mode.

    Where ``pairs`` (a :class:`~cspace_bayes.dependence.Dependence` at ``mode``) has
    a dependent pair, the Hessian is taken at the same point with each state that
    holds one as one C-surface (:func:`~cspace_bayes.dependence.one_surface`;
    ``length_scale`` is then needed for the prior's part): the first-order
    likelihood's curvature there is that of a residual it takes as noise-free, which
    pins the features far beyond what the data say (docs/model.md, pipeline step 4).
    The point is not a mode of that posterior, so no direction is left wider than
    the prior (:func:`prior_bounded_covariance`).
    """
    if pairs is None or not pairs.dependent.any():
        cov = covariance(mode.hessian)
    elif length_scale is None:
        raise ValueError("laplace_cov needs the prior's length_scale at a dependent pair")
    else:
        hessian = _objective_grad_hess(mode.flat, one_surface(layout, pairs), length_scale)[1]
        cov = prior_bounded_covariance(layout, np.asarray(hessian), length_scale)
    return cov, constraint_sd(layout, mode.flat, cov)


def prior_bounded_covariance(layout: Layout, hessian, length_scale) -> np.ndarray:
    r"""The covariance :math:`|H|^{-1}` with no direction wider than the prior makes it.

    In coordinates scaled by the prior's widths :math:`w` (each length's :math:`L_p`,
    each angle's :math:`\pi/\sqrt 3`, the sd of the uniform distribution on the circle,
    and 1 for any nuisance parameter), every curvature of the Hessian is flipped to its
    absolute value and floored at 1 (:func:`covariance`): for a point that is not a
    mode of the posterior whose Hessian this is, where curvatures may be negative or
    cancel to almost nothing.

    Examples
    --------
    >>> from cspace_bayes.simulate import example_problem
    >>> from cspace_bayes.problem import make_layout
    >>> layout = make_layout(example_problem())  # a vertex and two edges
    >>> cov = prior_bounded_covariance(layout, np.diag([4e6, 4e6, 1e-9, 1e6, -1e-9, 1e-9]), 1.0)
    >>> np.sqrt(np.diag(cov)).round(4).tolist()  # edge 10's b, edge 8's b and angle: the prior's
    [0.0005, 0.0005, 1.0, 0.001, 1.0, 1.8138]
    """
    width = np.ones(len(hessian))
    width[layout.length_index] = length_scales(layout, length_scale)
    width[layout.angle_index] = math.pi / math.sqrt(3.0)
    scale = np.outer(width, width)
    return covariance(hessian * scale, 1.0) * scale


#: Draws of the Laplace approximation that ``map`` stores as its posterior.
LAPLACE_DRAWS = 1000

#: How far from the mode :func:`profile_widening` follows a length's profile, in prior
#: scales of its part (an angle's: up to π either way).
PROFILE_REACH = 4.0


def profile_widening(layout: Layout, mode: Mode, cov, coordinates, length_scale):
    """Where the profile of the log posterior is wider than the Laplace interval, for the
    flat ``coordinates`` of features (:func:`cspace_bayes.profile.laplace_widening`,
    with the nuisance parameters of a robust layout among the coordinates maximised
    over). Returns a :class:`~cspace_bayes.profile.Widening` of the flat vector."""
    limits = np.full(len(mode.flat), math.pi)
    limits[layout.length_index] = PROFILE_REACH * length_scales(layout, length_scale)

    def objective(x):
        return _objective_value(x, layout, length_scale)

    def grad_hess(x):
        return _objective_grad_hess(x, layout, length_scale)

    return laplace_widening(objective, grad_hess, mode.flat, cov, coordinates, limits)


def laplace_draws(
    layout: Layout, flat, cov, *, seed: int, n: int = LAPLACE_DRAWS, widening=None
) -> np.ndarray:
    """Draws (1, n, m, 5) of every constraint's parameters from N(mode, Laplace covariance).

    With a :class:`~cspace_bayes.profile.Widening`, each flat coordinate's deviation from
    the mode is stretched by its factor on its side (``low`` below the mode, ``high``
    above), so that the draws' 90 % interval is the profile's where it is wider.
    """
    rng = np.random.default_rng(seed)
    flats = rng.multivariate_normal(flat, cov, size=n, method="eigh")
    if widening is not None:
        deviation = flats - flat
        flats = flat + deviation * np.where(deviation < 0, widening.low, widening.high)
    params = jax.vmap(lambda x: constraint_params(layout, x))(jnp.asarray(flats))
    return np.array(params)[None]
