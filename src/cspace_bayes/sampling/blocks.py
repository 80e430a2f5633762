r"""Which features are loose (the Laplace approximation fails within one sd), and the
split of the coordinates and the data into the main block and the loose one."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from cspace_bayes.likelihood import Layout
from cspace_bayes.sampling.coordinates import (
    Coordinates,
    Frame,
    log_density_jit,
    log_density_rows,
    moving_constraints,
)
from cspace_bayes.sampling.whitening import covariance

__all__ = ["LOOSE_RATIO", "loose_features", "profile_ratios", "split_blocks"]

#: A feature is loose when the log density one Laplace sd from the mode along one of
#: its principal directions, in the plain coordinates (the offset b itself, not the
#: anchored s), falls by more than this many times the Gaussian's ½ (1 where the
#: Laplace approximation holds). The ratios fall in two groups orders of magnitude
#: apart, near-Gaussian features below 10 and tubes above 1e3 on the simulated
#: spindle; 100 lies between (docs/lab/2026-12-model-record.md, "Pipeline", step 4).
#: It was chosen on the spindle alone: the catalogue of random scenes is to check it.
LOOSE_RATIO = 100.0


def profile_ratios(layout: Layout, coords: Coordinates, length_scale) -> np.ndarray:
    r"""How far from Gaussian the posterior is along each feature, (features,).

    For each feature (a vertex's (c, d), an edge's (b, w)) and each principal direction
    :math:`u` of its Laplace marginal covariance :math:`S_{ff}`, the point
    :math:`y_0 + S_{\cdot f} S_{ff}^{-1}\delta` with :math:`\delta = \pm\sqrt{\lambda} u`
    (the feature one marginal sd off, every other coordinate at its Laplace conditional
    mean) has, under the Laplace approximation, a log density ½ below the mode's. The
    ratio is the largest actual fall over the four points divided by ½: 1 where the
    Laplace approximation holds.
    """
    cov = covariance(coords.hessian, length_scale)
    points = []
    for f in range(len(layout.vertices) + len(layout.edges)):
        slots = np.array([2 * f, 2 * f + 1])
        block = cov[np.ix_(slots, slots)]
        values, vectors = np.linalg.eigh(block)
        for j in range(2):
            for sign in (-1.0, 1.0):
                delta = sign * math.sqrt(values[j]) * vectors[:, j]
                points.append(coords.y0 + cov[:, slots] @ np.linalg.solve(block, delta))
    frame = coords.frame
    top = float(log_density_jit(layout, jnp.asarray(coords.y0), frame, length_scale))
    points = jnp.asarray(np.array(points))
    values = np.asarray(log_density_rows(layout, points, frame, length_scale))
    fall = np.where(np.isfinite(values), top - values, np.inf)
    return (fall / 0.5).reshape(-1, 4).max(axis=1)


def loose_features(layout: Layout, coords: Coordinates, length_scale) -> tuple[int, ...]:
    """Features whose :func:`profile_ratios` exceed :data:`LOOSE_RATIO`.

    Indices into ``vertices + edges`` of the layout (vertices first). :func:`run_nuts`
    passes the plain coordinates (``coordinates(..., anchored=False)``): the anchored
    offsets straighten a tube near the mode, where the one-sd profile looks, but not
    along its length, so in them a tube can pass for Gaussian (docs/lab/2026-12-model-record.md).
    """
    ratios = profile_ratios(layout, coords, length_scale)
    return tuple(int(f) for f in np.flatnonzero(ratios > LOOSE_RATIO))


def split_blocks(layout: Layout, frame: Frame, loose: tuple[int, ...]):
    """Coordinate blocks and layouts for the loose features ``loose``.

    Returns ``(blocks, layouts, loose constraint indices)``: the main block and the
    loose one (y indices), the layout of the groups without a constraint that moves
    with a loose feature (:func:`moving_constraints`) and that of the groups with one.
    """
    loose_slots = np.array([2 * f + j for f in loose for j in (0, 1)])
    main_slots = np.setdiff1d(np.arange(layout.size), loose_slots)
    uses = moving_constraints(layout, frame, loose)
    with_loose = tuple(g for g in layout.groups if set(g.constraints) & set(uses))
    without = tuple(g for g in layout.groups if not set(g.constraints) & set(uses))
    layouts = (layout.with_groups(without), layout.with_groups(with_loose))
    return (main_slots, loose_slots), layouts, uses
