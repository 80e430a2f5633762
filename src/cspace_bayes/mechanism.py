r"""Whether any motion within a contact state can determine a constraint held in it.

Two contacts held together can form a mechanism: a block whose rear corner slides on
a floor while its front corner touches a wall (a trammel) moves along one curve,
and a one-parameter family of wall and corner positions fits that curve exactly,
however widely the state is swept. Whether this happens depends on the models and
on which features the contacts share, not on the values of the parameters, so it
is checked at random geometry, with no fit:

1. at a configuration :math:`q_0` of the state, features drawn at random
   (lengths :math:`N(0, (0.3 L)^2)`, normal angles uniform) are moved, least in
   parameter space, until every contact of the state holds at :math:`q_0`;
2. :data:`SAMPLES` configurations near :math:`q_0` are carried onto the state's
   C-surfaces (:func:`~cspace_bayes.projection.project`): a rich motion within it;
3. the first-order information of those samples (that of :mod:`cspace_bayes.kcr`, no
   prior) is restricted to the parameters of the state's features that no other
   state can fix (features of a constraint held in a state without the one checked
   count as fixed), and scaled to a unit diagonal.

The constraint is determinable within the state when, in one of :data:`TRIALS`
such geometries, no direction of that information whose eigenvalue is below
:data:`RANK_TOLERANCE` of the largest moves the constraint's own features. A
mechanism is singular at every generic geometry (the trammel: 1e-16), while a
state with a spare degree of freedom is not (the same block with the front corner
on the head, whose δ moves: 4e-5).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.likelihood import constraint_params
from cspace_bayes.models import get_model
from cspace_bayes.projection import project
from cspace_bayes.task import Task

__all__ = ["RANK_TOLERANCE", "SAMPLES", "TRIALS", "motion_determines", "typical_configuration"]

#: Random geometries tried per state.
TRIALS = 3
#: Configurations of the rich motion carried onto the state's surfaces.
SAMPLES = 120
#: Eigenvalues below this share of the largest count as zero (rounding is ~1e-16).
RANK_TOLERANCE = 1e-10
#: The spread of the starting configurations around q0 (y, z in m, θ in rad, δ in m).
_SPREAD = np.array([0.05, 0.05, 0.2, 0.003])
#: A weight of a null direction on the constraint's own parameters that counts.
_SHARE = 0.01


def typical_configuration(q) -> np.ndarray:
    """The sample nearest the samples' median (the ``q0`` to check a state at).

    >>> typical_configuration([[0.0, 0, 0, 0], [1.0, 1, 1, 0], [5.0, 5, 5, 0]]).tolist()
    [1.0, 1.0, 1.0, 0.0]
    """
    q = np.asarray(q, dtype=np.float64)
    return q[np.argmin(np.abs(q - np.median(q, axis=0)).sum(axis=1))]


def _layout(task: Task, state: str, q: np.ndarray):
    """The problem and layout of ``task`` cut to ``state``'s constraints, for samples ``q``
    (n, 4), all labelled ``state``."""
    from cspace_bayes.problem import build_problem, make_layout

    names = task.states[state]
    task = dataclasses.replace(
        task, constraints={n: task.constraints[n] for n in names}, states={state: names}
    )

    columns = {"y": q[:, 0], "z": q[:, 1], "theta": q[:, 2] / task.angle_factor}
    if task.uses_head(task.states[state]):
        columns["delta"] = np.abs(q[:, 3])
    frame = pd.DataFrame({"demo": "D", "t": np.arange(len(q)) / 120.0, "state": state, **columns})
    problem = build_problem(task, demonstrations_from_frame(frame, task, "<random geometry>"))
    return problem, make_layout(problem, fast=False)  # (no moments: only its structure)


@functools.cache
def _state_residual(held: tuple):
    """``(q, params) -> φ`` of the held ``(model name, constraint index)`` pairs."""
    models = [(get_model(name), k) for name, k in held]

    def residual(q, params):
        return jnp.stack([model.phi(q, params[k]) for model, k in models])

    return residual


@functools.cache
def _placer(held: tuple):
    """A compiled ``(layout, flat, q0) -> (flat, φ)``: the least change of ``flat`` (in
    parameter space) that makes every held contact hold at ``q0``."""
    residual = _state_residual(held)

    def place(layout, flat, q0):
        def at_q0(x):
            return residual(q0, constraint_params(layout, x))

        return project(at_q0, flat, jnp.eye(len(flat)), None, 50)

    return jax.jit(place)


@functools.cache
def _information(held: tuple):
    r"""A compiled ``(layout, flat, q, noise_var) -> I``: the first-order information
    :math:`\sum_i J_i^\top (G_i \Sigma G_i^\top)^{-1} J_i` of samples ``q`` on the held
    contacts (:math:`J_i = \partial\phi/\partial\text{flat}`,
    :math:`G_i = \partial\phi/\partial q`), as :mod:`cspace_bayes.kcr`'s without a prior."""
    residual = _state_residual(held)

    def information(layout, flat, q, noise_var):
        def phi(x, qi):
            return residual(qi, constraint_params(layout, x))

        def one(qi):
            jac, grad = jax.jacfwd(phi, (0, 1))(flat, qi)
            return jac.T @ jnp.linalg.solve(grad @ jnp.diag(noise_var) @ grad.T, jac)

        return jax.vmap(one)(q).sum(axis=0)

    return jax.jit(information)


@functools.cache
def _carrier(held: tuple):
    """A compiled ``(starts, params, metric) -> (q, φ)``: each start carried onto the
    held contacts' surfaces."""
    residual = _state_residual(held)

    def carry(q, params, metric):
        return project(lambda x: residual(x, params), q, metric, None, 60)

    return jax.jit(jax.vmap(carry, (0, None, None)))


def _features(task, names) -> set:
    """The vertices and edges of the named constraints."""
    return {f for n in names for f in (task.constraints[n].vertex, task.constraints[n].edge)}


def _held(task, state, problem) -> tuple:
    names = list(problem.constraints)
    return tuple((task.constraints[c].model.name, names.index(c)) for c in task.states[state])


def _motion(task, held, params, q0, rng):
    """:data:`SAMPLES` configurations near ``q0`` carried onto the state's surfaces (those
    that do not converge replaced by ones that did), or None when fewer than half do."""
    metric = jnp.diag(jnp.asarray(task.metric_noise_sd**2))
    starts = q0 + rng.normal(size=(SAMPLES, 4)) * _SPREAD
    x, r = _carrier(held)(jnp.asarray(starts), jnp.asarray(params), metric)
    good = np.flatnonzero(np.abs(np.asarray(r)).max(axis=1) < 1e-10)
    if len(good) < SAMPLES // 2:
        return None
    return np.asarray(x)[np.resize(good, SAMPLES)]


def motion_determines(task: Task, constraint: str, state: str, q0, *, seed: int = 0) -> bool:
    """Whether a rich motion within ``state`` determines ``constraint`` (module docstring).

    Parameters
    ----------
    task : Task
    constraint : str
        A constraint that ``state`` holds.
    state : str
    q0 : array_like, shape (4,)
        A configuration of the state (for example, one of its samples; radians).
    seed : int

    Returns
    -------
    bool
        False when, at every random geometry tried, the state's contacts leave a
        direction of the constraint's own features free (a mechanism); True otherwise,
        also where no geometry could be placed in contact or moved (nothing is claimed).
    """
    q0 = np.asarray(q0, dtype=np.float64)
    rng = np.random.default_rng(seed)
    fixed = {
        f
        for names in task.states.values()
        if constraint not in names
        for f in _features(task, names)
    }
    own = _features(task, [constraint])
    free = sorted(f for f in _features(task, task.states[state]) if f not in fixed)
    if not own & set(free):
        return True  # every feature of the constraint is fixed elsewhere
    problem, layout = _layout(task, state, np.tile(q0, (SAMPLES, 1)))
    held = _held(task, state, problem)
    place = _placer(held)
    noise_var = jnp.asarray(task.metric_noise_sd**2)
    slots = {}  # each feature's two positions in the flat vector
    for v, f in enumerate(layout.vertices):
        slots[f.name.split(":")[-1], f.kind] = layout.vertex_slots(v)
    for e, f in enumerate(layout.edges):
        slots[f.name.split(":")[-1], f.kind] = layout.edge_slots(e)
    columns, mine = [], []
    for feature in free:
        columns += slots[feature.name, feature.kind]
        mine += [feature in own] * 2
    tested = 0
    for _ in range(TRIALS):
        # Random features (lengths N(0, (0.3 L)²), angles uniform), then in contact at q0.
        flat = rng.normal(size=layout.size) * 0.3 * task.length_scale
        flat[layout.angle_index] = rng.uniform(-np.pi, np.pi, len(layout.edges))
        flat, miss = place(layout, jnp.asarray(flat), jnp.asarray(q0))
        if not np.abs(np.asarray(miss)).max() <= 1e-10:  # (NaN too: not placed)
            continue
        params = np.asarray(constraint_params(layout, flat))
        q = _motion(task, held, params, q0, rng)
        if q is None:
            continue
        info = np.asarray(_information(held)(layout, flat, jnp.asarray(q), noise_var))
        block = info[np.ix_(columns, columns)]
        scale = np.sqrt(np.diag(block))
        if not np.all(np.isfinite(block)) or np.any(scale == 0):
            continue  # surfaces made one, or a feature the motion does not touch: try again
        values, vectors = np.linalg.eigh(block / np.outer(scale, scale))
        null = vectors[:, values < RANK_TOLERANCE * values.max()]
        if not np.any(np.linalg.norm(null[np.array(mine)], axis=0) > _SHARE):
            return True
        tested += 1
    return tested == 0  # no geometry could be tested: no mechanism is claimed
