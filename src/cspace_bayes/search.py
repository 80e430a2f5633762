"""The search for the posterior mode that looks again where the first mode leaves a
state unexplained or two surfaces of a state made one (:func:`search_mode`), and the
robust likelihood's search from there (:func:`robust_mode`)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.dependence import (
    Dependence,
    dependence,
    dependent_text,
    weaker_features,
)
from cspace_bayes.likelihood import Layout
from cspace_bayes.misfit import MISFIT_P, StateFit, private_features, state_fit, unexplained
from cspace_bayes.posterior import Mode, find_mode, length_scales, log_posterior
from cspace_bayes.robust import explained_layout

__all__ = [
    "COLLAPSE_RATIO",
    "RESTART_ANGLES",
    "RESTART_LENGTHS",
    "ROUND_GAIN",
    "SEARCH_ROUNDS",
    "robust_mode",
    "search_mode",
]

#: The grids over which :func:`search_mode` restarts a misfit feature: lengths over
#: ±2 prior scales (the feature's part's) in steps of a tenth, normal angles every 5°.
RESTART_LENGTHS = np.linspace(-2.0, 2.0, 41)
RESTART_ANGLES = np.radians(np.arange(-180, 180, 5))

#: At most this many rounds of restarts (:func:`search_mode`), each from the best mode
#: of the round before while that still leaves a state unexplained: on the catalogue's
#: training scene 17 the second round found the mode that the truth leads to.
SEARCH_ROUNDS = 3

#: A round is followed by another only where it raised the log posterior by more than
#: this: a restart that falls back into the round's own mode differs from it by
#: rounding, and on training scene 17 the first round's gain was 1.4.
ROUND_GAIN = 1.0

#: :func:`robust_mode` holds a dependent pair that the robust search took more than this
#: many times closer to one surface than the plain mode has it, in the pair's singular
#: value s (:mod:`cspace_bayes.dependence`). The first-order distance's curvature in the
#: pair grows about as 1/s², so its Laplace sds can shrink about as s does. On the
#: catalogue's training scenes 0–19 (clean, corrupted and understated data; 15 fits
#: with a dependent pair deeper than at the plain mode), pairs taken 7.5 to 10⁵ times
#: deeper had their sds collapse (to 1/3 to 1/6000 of the plain fit's) in 5 of 6 fits,
#: and holding them mended it; pairs taken 1 to 2.6 times deeper (9 fits) were no
#: collapse, and holding them at the plain mode made their intervals worse in 5, and
#: left them as bad or as good in the rest (docs/lab/2026-12-24-session-31.md).
COLLAPSE_RATIO = 4.0


@functools.partial(jax.jit, static_argnums=2)
def _objectives(candidates, layout: Layout, length_scale):
    """The negative log posterior of each row of ``candidates``, 64 rows at a time."""
    return jax.lax.map(lambda x: -log_posterior(layout, x, length_scale), candidates, batch_size=64)


def _grid_restart(layout: Layout, flat, vertices, edges, length_scale) -> np.ndarray:
    """``flat`` with each listed vertex's (c, d), then each edge's (b, α), moved to the
    best point of a grid (the rest held): see :data:`RESTART_LENGTHS`."""
    x = np.array(flat, dtype=np.float64)
    scale = np.zeros(len(x))  # each length's prior scale, at its flat position
    scale[layout.length_index] = length_scales(layout, length_scale)

    def lengths(j):
        return RESTART_LENGTHS * scale[j]

    grids = [((c, d), lengths(c), lengths(d)) for c, d in map(layout.vertex_slots, vertices)]
    grids += [((b, a), lengths(b), RESTART_ANGLES) for b, a in map(layout.edge_slots, edges)]
    for pair, first, second in grids:
        u, w = np.meshgrid(first, second, indexing="ij")
        candidates = np.tile(x, (u.size, 1))
        candidates[:, pair[0]], candidates[:, pair[1]] = u.ravel(), w.ravel()
        values = np.array(_objectives(jnp.asarray(candidates), layout, length_scale))
        values[~np.isfinite(values)] = np.inf
        x[list(pair)] = candidates[np.argmin(values), list(pair)]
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
    again, with each feature that only such states' constraints use, and each
    feature of a dependent pair's weaker constraint that the other does not use
    (:func:`~cspace_bayes.dependence.weaker_features`), moved (1) to the best point
    of a grid (a vertex's (c, d) over ±2 prior scales, an edge's offset likewise and
    its normal every 5°), the rest held at the mode found, and (2) to the prior's
    centre (lengths 0, normals kept); each of the two from ``start`` with those
    features moved and from the mode with those features moved. The highest mode
    without a dependent pair is kept (the highest of all if every one has one). A
    point with a dependent pair is not a mode of the model, whose first-order
    distance fails there (:mod:`cspace_bayes.dependence`), even where its log
    posterior is higher. Where the mode kept is higher than the round's by more than
    :data:`ROUND_GAIN` and still leaves a state unexplained, the next round starts
    from it, up to :data:`SEARCH_ROUNDS` rounds.

    Why four restarts: the valleys of poorly determined constraints hold local modes
    of their own, so neither the grid's point nor the prior's centre always leads to
    the highest mode. A restart from ``start`` leaves behind the compromise that the
    misfit features have pulled their neighbours into; one from the mode keeps the
    neighbours where the other states' data put them. Each has found modes that the
    other missed, by 140 to 450 in log posterior on the catalogue's training scenes 1
    and 17 (docs/lab/2026-12-18-session-23.md; the spindle's cases are in
    docs/lab/2026-12-model-record.md, "Pipeline", step 2).

    Returns the mode, its :func:`~cspace_bayes.misfit.state_fit` table and its
    :func:`~cspace_bayes.dependence.dependence` table.
    """
    found = find_mode(layout, start, length_scale)
    table = state_fit(layout, found.flat)
    pairs = dependence(layout, found.flat)
    stuck = bool(pairs.dependent.any())
    best, best_table, best_pairs, best_dependent = found, table, pairs, stuck
    said, evaluations = [], found.evaluations  # what each restart found, in words
    for round_ in range(SEARCH_ROUNDS):
        restarts = _restarts(layout, start, best.flat, best_table, best_pairs, length_scale)
        if restarts is None:
            break
        text, points = restarts
        said.append(f"{'searched again' if round_ == 0 else 'and again'} with {text}")
        round_mode = best
        for how, point in points:
            again = find_mode(layout, point, length_scale)
            evaluations += again.evaluations
            again_pairs = dependence(layout, again.flat)
            dependent = bool(again_pairs.dependent.any())
            said.append(
                f"{how}: log posterior {again.log_posterior:.6g}"
                f"{', a dependent pair' * dependent} ({again.message})"
            )
            # without a dependent pair where the best has one, else higher beyond rounding
            if (not dependent, again.log_posterior - 1e-6) > (
                not best_dependent,
                best.log_posterior,
            ):
                best, best_dependent, best_pairs = again, dependent, again_pairs
        if best is round_mode:
            break
        best_table = state_fit(layout, best.flat)
        if not best.log_posterior > round_mode.log_posterior + ROUND_GAIN:
            break
    if not said:
        return found, table, pairs
    first = f"{found.message} (log posterior {found.log_posterior:.6g}"
    first += f"{', a dependent pair' * stuck})"
    kept = "the first" if best is found else f"log posterior {best.log_posterior:.6g}"
    message = "; ".join([first, *said, f"kept: {kept}"])
    return best._replace(message=message, evaluations=evaluations), best_table, best_pairs


def _restarts(layout: Layout, start, flat, table: StateFit, pairs: Dependence, length_scale):
    """What :func:`search_mode` moves at the mode ``flat`` (its state fit ``table`` and
    dependence ``pairs``), and from where it searches again: ``None`` where every state
    is explained and no pair dependent, else the features and why in words, and the
    (how, restart point) pairs."""
    suspect = unexplained(table)
    misfit_v, misfit_e = private_features(layout, table, suspect)
    weak_v, weak_e = weaker_features(layout, pairs)
    vertices, edges = sorted({*misfit_v, *weak_v}), sorted({*misfit_e, *weak_e})
    if not (vertices or edges):
        return None
    slots = [list(layout.vertex_slots(v)) for v in vertices]
    slots += [list(layout.edge_slots(e)) for e in edges]
    moved = _grid_restart(layout, flat, vertices, edges, length_scale)
    centre = np.array(flat, dtype=np.float64)
    for v in vertices:
        centre[list(layout.vertex_slots(v))] = 0.0  # a vertex at (0, 0)
    for e in edges:
        centre[layout.edge_slots(e)[0]] = 0.0  # an edge's offset 0, its normal kept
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
    points = []
    for how, point in (("moved on a grid", moved), ("at the prior's centre", centre)):
        restart = np.array(start, dtype=np.float64)
        for pair in slots:  # each moved feature's two coordinates
            restart[pair] = point[pair]
        points += [(f"{how} from the start", restart), (f"{how} from the mode", point)]
    return f"{', '.join(names)} ({'; '.join(why)})", points


def robust_mode(layout: Layout, plain: Mode, length_scale) -> tuple[Mode, StateFit, Dependence]:
    """The robust likelihood's mode (``layout.robust``), searched from the plain
    likelihood's mode ``plain``, where it does not take two surfaces of a state
    further into one.

    Started from the mode that explains every state's data as well as it can (from
    far, the mixture would call whole states glitches), the robust search moves
    each feature on to where the samples that their labels explain put it. Where it
    ends with a dependent pair (:func:`~cspace_bayes.dependence.dependence`, judged
    on those samples at the inferred noise:
    :func:`~cspace_bayes.robust.explained_layout`) whose surfaces are more than
    :data:`COLLAPSE_RATIO` times closer to one than at ``plain`` (judged on the same
    samples), it has gone further where the model's first-order distance fails: the
    pair's curvatures grow without bound there, and the Laplace sds collapse (to
    10⁻⁴ of the plain fit's on the catalogue's training scene 4). Then the features
    of the pair's constraints are held at ``plain``'s values
    (:func:`~cspace_bayes.posterior.held_positions`) and the search runs again from
    ``plain``, the other features and the nuisance parameters free; again while
    another pair is so. A pair that the robust search took a little closer (a
    different noise scale, or samples set aside, move it) is left where it ended:
    ``plain`` is no better a point for it, and on corrupted data it is the point
    the corrupted samples pulled it to. Holding does not make the held features'
    Laplace sds trustworthy: they are the curvature at a point that is not a mode in
    them. Where the held pair is still dependent at the end, map's Laplace
    covariance takes its state as one surface
    (:func:`~cspace_bayes.posterior.laplace_cov`), and on the training fits that
    held a pair this left no constraint more than 4 sds off (docs/robustness.md,
    "Holding a pair made one").

    Returns the mode, with what was held in its message, and its state fit and
    dependence, both judged on the samples that their labels explain.
    """
    size = layout.size
    found, held = find_mode(layout, plain.flat, length_scale), set()
    while True:
        explained = explained_layout(layout, found.flat)
        pairs = dependence(explained, found.flat[:size])
        if not pairs.dependent.any():
            break
        before = dependence(explained, plain.flat[:size]).singular
        unheld = np.array([not set(pair) <= held for pair in pairs.constraints], dtype=bool)
        deeper = pairs.dependent & (COLLAPSE_RATIO * pairs.singular < before) & unheld
        if not deeper.any():
            break
        fresh = pairs.take(deeper)
        said = " and ".join(dependent_text(fresh, layout.constraints))
        held |= {k for pair in fresh.constraints for k in pair}
        again = find_mode(layout, plain.flat, length_scale, held=sorted(held))
        names = ", ".join(layout.constraints[k] for k in sorted(held))
        found = again._replace(
            message=f"{found.message}; at that point {said} were over {COLLAPSE_RATIO:g} times "
            "closer to one surface than at the plain likelihood's mode, so the features of "
            f"{names} were held there: "
            f"{again.message}",
            evaluations=found.evaluations + again.evaluations,
        )
    return found, state_fit(explained, found.flat[:size]), pairs
