r"""What to demonstrate next: the smallest new motion that determines a flagged constraint.

For a constraint ρ whose sds exceed the tolerances, candidate new segments are
placed on its fitted surface: starting from a configuration of its data set,
one configuration variable ``v`` (theta, y, z or delta) is swept at constant
speed over a range wider than the data's, and the other variables follow the
surface (each desired configuration is projected onto φ_ρ = 0 with ``v`` held).
A segment of ``n`` samples adds to the Fisher information of the fit

.. math::

    M_{\text{seg}} = \sum_i \frac{h_i h_i^\top}{g_i \Sigma g_i^\top},
    \qquad h_i = \partial\phi_\rho/\partial\text{params}, \; g_i = \partial\phi_\rho/\partial q,

(the KCR information of :mod:`cspace_bayes.kcr` for samples where ρ alone
holds), and the predicted covariance is :math:`(M + M_{\text{seg}})^{-1}` with
:math:`M` the information of the data at hand, at the fitted parameters. A
segment swept at constant speed for ``T`` seconds at the data's rate has
``T × rate`` samples spread like the candidate's, so its information is that of
the candidate path scaled by the sample count. The advice is the candidate of
the narrowest range, then the shortest duration, whose predicted sds of b, c, d and of the
normal direction are all under the tolerances. The prediction is for ρ alone, so where
no demonstrated state holds ρ alone, the advice is a new contact state: ρ with the
other contacts of its smallest state broken. Held together, as in a trammel, contacts
can form a mechanism that leaves ρ undetermined whatever the motion within the state;
:func:`cspace_bayes.validation.validate` says where they do
(:func:`cspace_bayes.mechanism.motion_determines`, at random geometry), and where they
do not, a motion within the state is not proposed (the advice runs in every fit, the
check takes seconds).
When none is, the advice says so and names the constraints that share a feature with
ρ, whose demonstration would pin what motion on ρ alone cannot.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.kcr import fisher_information
from cspace_bayes.likelihood import Layout, constraint_params, noise_covariance
from cspace_bayes.posterior import covariance
from cspace_bayes.projection import project

__all__ = ["DURATIONS", "WIDENINGS", "Advice", "advise", "data_rate", "segment_information"]

#: The variables a candidate may sweep, in order of preference, and their column in q.
VARIABLES = ("theta", "y", "z", "delta")
COLUMN = {"y": 0, "z": 1, "theta": 2, "delta": 3}
#: Candidate durations (s) and range widenings (× the data's range, centred on it).
DURATIONS = (1.0, 2.0, 3.0, 5.0, 8.0, 13.0, 20.0)
WIDENINGS = (2.0, 3.0, 5.0, 8.0)
#: The narrowest range a candidate sweeps, per variable (radians or metres).
MIN_SPAN = {"theta": math.radians(10.0), "y": 0.02, "z": 0.02, "delta": 0.005}
#: |theta| a candidate may reach (radians), and samples of a candidate path.
THETA_LIMIT = math.radians(80.0)
PATH_SAMPLES = 121


class Advice(NamedTuple):
    """What to demonstrate for one constraint: the sentence and, if a motion suffices, it.

    ``variable`` is swept from ``lo`` to ``hi`` (radians or metres) for ``seconds``;
    all three are ``None`` when no single motion on the surface reaches the tolerance.
    ``predicted_sd`` holds the predicted sds of (b, c, d) of the advised (or best) motion.
    """

    text: str
    variable: str | None = None
    lo: float | None = None
    hi: float | None = None
    seconds: float | None = None
    predicted_sd: tuple = ()


def data_rate(problem) -> float:
    """The demonstrations' sample rate (Hz): the median over demos of 1 / Δt."""
    t, demo = problem.demos.t, problem.demos.demo
    steps = np.diff(t)[demo[1:] == demo[:-1]]
    steps = steps[steps > 0]
    return float(1.0 / np.median(steps)) if steps.size else 1.0


@functools.partial(jax.jit, static_argnums=(0,))
def _path_on_surface(phi, params, q_desired, metric):
    """Project desired configurations onto φ(q; params) = 0 in the metric ``metric``."""

    def one(q):
        x, r = project(lambda x: jnp.atleast_1d(phi(x, params)), q, metric)
        return x, r[0]

    return jax.vmap(one)(q_desired)


@functools.partial(jax.jit, static_argnums=(0,))
def _segment_information(phi, params, jac, noise_var, q, weight):
    """Σ_i w_i h_i h_iᵀ / (g_i Σ g_iᵀ) over the samples ``q`` of one constraint, with
    h_i = (∂φ/∂params) ``jac``: ``jac`` (5, P) is the Jacobian of its (b, c, d, e, f) in
    the flat vector, the same for every sample (so one compilation serves every
    constraint of a model and every path)."""
    h = jax.vmap(jax.grad(phi, argnums=1), (0, None))(q, params) @ jac  # (n, P)
    g = jax.vmap(jax.grad(phi, argnums=0), (0, None))(q, params)  # (n, 4)
    s = noise_covariance(g.T[None], noise_var)[0, 0]  # (n,)
    return jnp.einsum("np,nq,n->pq", h, h, weight / s)


def segment_information(layout: Layout, flat, m: int, q, weight=None) -> np.ndarray:
    """Fisher information (P, P) that samples ``q`` (n, 4) holding constraint ``m`` alone
    add, each counted ``weight`` (n,) times (default once)."""
    q = jnp.asarray(q)
    weight = jnp.ones(len(q)) if weight is None else jnp.asarray(weight, dtype=jnp.float64)
    params, jac = _params_and_jacobian(layout, jnp.asarray(flat))
    phi, noise_var = layout.models[m].phi, jnp.asarray(layout.noise_var)
    return np.asarray(_segment_information(phi, params[m], jac[m], noise_var, q, weight))


@jax.jit
def _params_and_jacobian(layout: Layout, flat):
    """Every constraint's (b, c, d, e, f) (m, 5) and their Jacobian (m, 5, P)."""
    return constraint_params(layout, flat), jax.jacfwd(constraint_params, argnums=1)(layout, flat)


def _predicted(jac, cov, layout, m):
    """Predicted sds of (b, c, d) and of the normal angle of constraint ``m`` from the
    covariance ``cov`` of the flat vector, by the delta method through ``jac``, the
    Jacobian (m, 5, P) of every constraint's (b, c, d, e, f)."""
    sd = np.sqrt(np.maximum(np.einsum("ip,pq,iq->i", jac[m, :3], cov, jac[m, :3]), 0.0))
    alpha = layout.edge_slots(layout.edge_of[m])[1]
    return sd, math.sqrt(max(cov[alpha, alpha], 0.0))


def _fmt(task, j, value):
    if j == 2:
        return f"{value / task.angle_factor:.3g}{'°' if task.angle_unit == 'deg' else ' rad'}"
    if j == 3:
        return f"{1e3 * value:.3g} mm"
    return f"{1e3 * value:.4g} mm"


def _where(problem, m):
    """Where to demonstrate: the state where constraint m alone holds; where no state
    does, a new one: m with the other contacts of its smallest state broken (the
    prediction is for m alone, and held together with them, as in a trammel, the
    contacts can leave m undetermined whatever the motion)."""
    name = problem.constraints[m]
    alone = [s for s in problem.states if s.constraints == (m,)]
    if alone:
        return f"with only {name} in contact (state {alone[0].label})"
    states = [s for s in problem.states if m in s.constraints]
    fewest = min(states, key=lambda s: (len(s.constraints), -len(s.samples)))
    others = ", ".join(problem.constraints[k] for k in fewest.constraints if k != m)
    return (
        f"with only {name} in contact, a new contact state: {name} with {others} broken (no "
        f"state so far holds {name} alone, and held with {others}, as in state "
        f"{fewest.label}, the contacts together can leave it undetermined whatever the motion)"
    )


def _sharing(problem, m):
    """Constraints that share the vertex or the edge of constraint m, with the feature."""
    out = []
    for k, name in enumerate(problem.constraints):
        if k == m:
            continue
        if problem.vertex_index[k] == problem.vertex_index[m]:
            out.append(f"{name} (same vertex {problem.features[problem.vertex_index[m]].name})")
        elif problem.edge_index[k] == problem.edge_index[m]:
            out.append(f"{name} (same edge {problem.features[problem.edge_index[m]].name})")
    return out


def advise(result, constraints) -> dict[str, Advice]:
    """Advice for each named constraint of a ``map`` or ``nuts`` fit (see the module text).

    Parameters
    ----------
    result : FitResult
        A fit with a posterior mode (``map`` or ``nuts``).
    constraints : iterable of str
        The constraints to advise on (the flagged ones).

    Returns
    -------
    dict
        Constraint name to its :class:`Advice` (``.text`` is the plain sentence).

    Examples
    --------
    >>> import cspace_bayes as cb
    >>> from cspace_bayes.simulate import example_problem
    >>> advice = cb.advise(cb.fit(example_problem(), "map"), ["b-10"])
    >>> advice["b-10"].text.split(" (")[0]
    'vary theta from -0.834 rad to 1.11 rad'
    """
    from cspace_bayes.problem import make_layout, prior_length_scale

    constraints = list(constraints)
    if not constraints or result.mode is None:
        return {}
    problem, task = result.problem, result.problem.task
    layout = make_layout(problem, result.sharing)
    flat = np.asarray(result.mode.flat)[: layout.size]  # the features (robust: no nuisance)
    info = fisher_information(layout, flat, prior_length_scale(task, layout))
    rate = data_rate(problem)
    params, jac = (np.asarray(a) for a in _params_and_jacobian(layout, jnp.asarray(flat)))
    noise_var = np.asarray(layout.noise_var)
    out = {}
    for name in constraints:
        m = problem.constraints.index(name)
        model = problem.models[m]
        q = problem.q[problem.data_set(m)]
        anchor = q[np.argsort(q[:, 2])[len(q) // 2]]  # the sample of median theta
        names = VARIABLES if model.uses_head else VARIABLES[:3]
        # Per widening: (variable, lo, hi, data lo, data hi, information per sample).
        segments = {widen: [] for widen in WIDENINGS}
        for widen in WIDENINGS:
            for variable in names:
                j = COLUMN[variable]
                lo0, hi0 = q[:, j].min(), q[:, j].max()
                centre, width = 0.5 * (lo0 + hi0), hi0 - lo0
                span = max(widen * width, MIN_SPAN[variable])
                lo, hi = centre - span / 2, centre + span / 2
                if variable == "theta":
                    lo, hi = max(lo, -THETA_LIMIT), min(hi, THETA_LIMIT)
                if variable == "delta":
                    lo, hi = max(lo, 0.0), max(hi, span)
                desired = np.tile(anchor, (PATH_SAMPLES, 1))
                desired[:, j] = np.linspace(lo, hi, PATH_SAMPLES)
                metric = np.diag(noise_var)
                metric[j, j] = 1e-12 * noise_var[j]  # hold the swept variable
                path, residual = _path_on_surface(
                    model.phi, jnp.asarray(params[m]), jnp.asarray(desired), jnp.asarray(metric)
                )
                path, residual = np.array(path), np.asarray(residual)
                good = np.isfinite(path).all(axis=1) & (np.abs(residual) < 1e-9)
                if good.sum() < PATH_SAMPLES // 2:
                    continue
                # Samples off the surface count zero times (a finite stand-in keeps the
                # shape, hence the compilation, the same for every path).
                path[~good] = path[good][0]
                info_path = np.asarray(
                    _segment_information(
                        model.phi, params[m], jac[m], noise_var, path, good.astype(float)
                    )
                )
                per_sample = info_path / good.sum()
                segments[widen].append((variable, lo, hi, lo0, hi0, per_sample))
        best = None  # the candidate with the smallest worst ratio sd / tolerance
        advice = None
        # The narrowest widening that can reach the tolerance, then the shortest duration.
        for widen in WIDENINGS:
            for seconds in DURATIONS:
                for variable, lo, hi, lo0, hi0, per_sample in segments[widen]:
                    total = info + seconds * rate * per_sample
                    sd, angle_sd = _predicted(jac, covariance(total), layout, m)
                    worst = max(sd.max() / task.tolerance_length, angle_sd / task.tolerance_angle)
                    if best is None or worst < best[0]:
                        best = (worst, variable, lo, hi, seconds, sd, angle_sd)
                    if worst <= 1.0:
                        j = COLUMN[variable]
                        text = (
                            f"vary {variable} from {_fmt(task, j, lo)} to {_fmt(task, j, hi)} "
                            f"(now {_fmt(task, j, lo0)} to {_fmt(task, j, hi0)}) for about "
                            f"{seconds:g} s {_where(problem, m)}, the other variables following "
                            "the surface; predicted sd(b, c, d) "
                            f"{', '.join(f'{1e3 * v:.2g}' for v in sd)} mm"
                        )
                        advice = Advice(text, variable, lo, hi, seconds, tuple(sd))
                        break
                if advice:
                    break
            if advice:
                break
        if advice is None:
            shared = _sharing(problem, m)
            text = f"no single motion on {name} of up to {DURATIONS[-1]:g} s reaches the tolerance"
            if best is not None:
                _, variable, lo, hi, seconds, sd, angle_sd = best
                j = COLUMN[variable]
                text += (
                    f" (the best, varying {variable} from {_fmt(task, j, lo)} to "
                    f"{_fmt(task, j, hi)} for {seconds:g} s, leaves sd(b, c, d) "
                    f"{', '.join(f'{1e3 * v:.2g}' for v in sd)} mm)"
                )
            if shared:
                text += (
                    "; what it leaves free is shared with "
                    + ", ".join(shared)
                    + ": demonstrate those over a wider range too"
                )
            else:
                text += "; demonstrate another state that holds it together with other contacts"
            advice = Advice(text, predicted_sd=() if best is None else tuple(best[5]))
        out[name] = advice
    return out
