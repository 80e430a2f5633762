"""The search for the posterior mode that looks again where the first mode leaves a
state unexplained or two surfaces of a state made one (:func:`search_mode`)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.dependence import Dependence, dependence, dependent_text, weaker_features
from cspace_bayes.likelihood import Layout
from cspace_bayes.misfit import MISFIT_P, StateFit, private_features, state_fit, unexplained
from cspace_bayes.posterior import Mode, find_mode, length_scales, log_posterior

__all__ = ["RESTART_ANGLES", "RESTART_LENGTHS", "search_mode"]

#: The grids over which :func:`search_mode` restarts a misfit feature: lengths over
#: ±2 prior scales (the feature's part's) in steps of a tenth, normal angles every 5°.
RESTART_LENGTHS = np.linspace(-2.0, 2.0, 41)
RESTART_ANGLES = np.radians(np.arange(-180, 180, 5))


@functools.partial(jax.jit, static_argnums=2)
def _objectives(candidates, layout: Layout, length_scale):
    """The negative log posterior of each row of ``candidates``, 64 rows at a time."""
    return jax.lax.map(lambda x: -log_posterior(layout, x, length_scale), candidates, batch_size=64)


def _grid_restart(layout: Layout, flat, vertices, edges, length_scale) -> np.ndarray:
    """``flat`` with each listed vertex's (c, d), then each edge's (b, α), moved to the
    best point of a grid (the rest held): see :data:`RESTART_LENGTHS`."""
    x = np.array(flat, dtype=np.float64)
    nv = len(layout.vertices)
    scale = length_scales(layout, length_scale)  # c, d per vertex, then b per edge

    def grid(k):
        return RESTART_LENGTHS * scale[k]

    slots = [(2 * v, np.meshgrid(grid(2 * v), grid(2 * v), indexing="ij")) for v in vertices]
    slots += [
        (2 * nv + 2 * e, np.meshgrid(grid(2 * nv + e), RESTART_ANGLES, indexing="ij"))
        for e in edges
    ]
    for first, (u, w) in slots:
        candidates = np.tile(x, (u.size, 1))
        candidates[:, first], candidates[:, first + 1] = u.ravel(), w.ravel()
        values = np.array(_objectives(jnp.asarray(candidates), layout, length_scale))
        values[~np.isfinite(values)] = np.inf
        x[first : first + 2] = candidates[np.argmin(values), first : first + 2]
    return x


def search_mode(layout: Layout, start, length_scale) -> tuple[Mode, StateFit, Dependence]:
    """The posterior mode from ``start``, searched again where it leaves a state misfit
    or two constraints of a state one surface.

    After :func:`~cspace_bayes.posterior.find_mode`, :func:`~cspace_bayes.misfit.state_fit`
    tests whether the mode explains every state's data, and
    :func:`~cspace_bayes.dependence.dependence` whether the constraints of each state
    are still distinct surfaces at its data. Where some state's distances are beyond
    what the noise explains (:func:`~cspace_bayes.misfit.unexplained`: misfit, or
    only a little off but beyond chance), or some pair dependent, the search runs
    twice more from ``start``, with each feature that only such states'
    constraints use, and each feature of a dependent pair's weaker
    constraint that the other does not use
    (:func:`~cspace_bayes.dependence.weaker_features`), moved (1) to the best point
    of a grid (a vertex's (c, d) over ±2 prior scales, an edge's offset likewise and
    its normal every 5°), the rest held at the mode found, and (2) to the prior's
    centre (lengths 0, normals kept); of the three modes, the highest without a
    dependent pair is kept (the highest of all if every one has one). A point with a
    dependent pair is not a mode of the model, whose first-order distance fails
    there (:mod:`cspace_bayes.dependence`), even where its log posterior is higher.

    Why two restarts, and from ``start`` rather than from the mode found: the valleys
    of poorly determined constraints hold local modes of their own, so neither the
    grid's point nor the prior's centre always leads to the highest mode, and a
    restart from the mode found keeps the compromise that the misfit features have
    already pulled their neighbours into (the cases on the simulated spindle are in
    docs/lab/2026-12-model-record.md, "Pipeline", step 2).

    Returns the mode, its :func:`~cspace_bayes.misfit.state_fit` table and its
    :func:`~cspace_bayes.dependence.dependence` table.
    """
    found = find_mode(layout, start, length_scale)
    table = state_fit(layout, found.flat)
    pairs = dependence(layout, found.flat)
    suspect = unexplained(table)
    misfit_v, misfit_e = private_features(layout, table, suspect)
    weak_v, weak_e = weaker_features(layout, pairs)
    vertices, edges = sorted({*misfit_v, *weak_v}), sorted({*misfit_e, *weak_e})
    if not (vertices or edges):
        return found, table, pairs
    slots = [2 * v for v in vertices] + [2 * len(layout.vertices) + 2 * e for e in edges]
    moved = _grid_restart(layout, found.flat, vertices, edges, length_scale)
    centre = np.array(found.flat)
    for first in slots:
        centre[first] = 0.0  # a vertex at (0, 0), an edge's offset 0 with its normal kept
        if first < 2 * len(layout.vertices):
            centre[first + 1] = 0.0
    names = [f"vertex {layout.vertices[v].name}" for v in vertices]
    names += [f"edge {layout.edges[e].name}" for e in edges]
    why = []
    if misfit_v or misfit_e:
        if table.misfit.any():
            why.append(f"misfit {', '.join(table.state[table.misfit])}")
        beyond = suspect & ~table.misfit
        if beyond.any():
            why.append(f"beyond the noise, p < {MISFIT_P:.0e}: {', '.join(table.state[beyond])}")
    if weak_v or weak_e:
        why.append(f"dependent {'; '.join(dependent_text(pairs, layout.constraints))}")

    stuck = bool(pairs.dependent.any())
    best, best_dependent, best_pairs = found, stuck, pairs
    message = f"; searched again with {', '.join(names)} ({'; '.join(why)})"
    evaluations = found.evaluations
    for how, point in (("moved on a grid", moved), ("at the prior's centre", centre)):
        restart = np.array(start, dtype=np.float64)
        for first in slots:
            restart[first : first + 2] = point[first : first + 2]
        again = find_mode(layout, restart, length_scale)
        evaluations += again.evaluations
        again_pairs = dependence(layout, again.flat)
        dependent = bool(again_pairs.dependent.any())
        message += f"; {how}: log posterior {again.log_posterior:.6g}"
        message += f"{', a dependent pair' * dependent} ({again.message})"
        # without a dependent pair where the best has one, else higher beyond rounding
        if (not dependent, again.log_posterior - 1e-6) > (not best_dependent, best.log_posterior):
            best, best_dependent, best_pairs = again, dependent, again_pairs
    first = f"{found.message} (log posterior {found.log_posterior:.6g}"
    first += f"{', a dependent pair' * stuck})"
    message = f"{first}{message}; kept: " + (
        "the first" if best is found else f"log posterior {best.log_posterior:.6g}"
    )
    best = best._replace(message=message, evaluations=evaluations)
    return best, table if best is found else state_fit(layout, best.flat), best_pairs
