r"""Whether two constraints of a state have become one C-surface at its data.

The likelihood (:mod:`cspace_bayes.likelihood`) takes each sample's squared
Mahalanobis distance to the intersection :math:`M_i` of its state's C-surfaces, to
first order: :math:`r_i^\top (G_i \Sigma G_i^\top)^{-1} r_i`. Where two surfaces of
a state nearly coincide, their gradients in q are nearly parallel at the data, the
intersection runs off along the direction in which they differ, and the first-order
distance is no longer a distance to anything: its limit as the two surfaces meet
depends on the direction they come from, and the Hessian grows without bound. A
mode search can stop at such a point, which is not a mode of the model;
:func:`cspace_bayes.search.search_mode` searches again from there (examples on
the simulated spindle: docs/lab/2026-12-model-record.md, "Pipeline", step 2).

For each pair of constraints j, k of a state and each sample, let
:math:`u_j = \Sigma^{1/2}\nabla_q\varphi_j / \lVert\Sigma^{1/2}\nabla_q\varphi_j\rVert`;
the smaller singular value of :math:`[u_j; u_k]` is :math:`s = \sqrt{1 - |u_j^\top u_k|}`
(about the angle between the surfaces over √2). The pair is **dependent** when the
median of s over the state's samples is below :data:`DEPENDENT_SINGULAR` (0.8° between
the surfaces): far below what distinct contacts of one state give at a mode, and far
above what two surfaces made one give (three and more orders of magnitude apart on
the simulated spindle: docs/lab/2026-12-model-record.md).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from cspace_bayes.likelihood import Layout, state_gradients
from cspace_bayes.misfit import take_rows, tuples
from cspace_bayes.robust import robust_samples

__all__ = [
    "DEPENDENT_SINGULAR",
    "Dependence",
    "dependence",
    "dependent_pairs",
    "dependent_text",
    "one_surface",
    "weaker_features",
]

#: Median smaller singular value of a pair's unit gradients below which the pair
#: counts as one surface: about 0.8° between them.
DEPENDENT_SINGULAR = 1e-2


class Dependence(NamedTuple):
    r"""How far apart the surfaces of each pair of constraints of a state are: one array
    entry per pair of constraints of each group with two or more (none in
    ``independent`` mode).

    Attributes
    ----------
    state : numpy.ndarray of str
    constraints : numpy.ndarray of tuple
        The pair's indices.
    samples : numpy.ndarray of int
    singular : numpy.ndarray of float
        The median over the samples of :math:`\sqrt{1 - |u_j^\top u_k|}`.
    dependent : numpy.ndarray of bool
        ``singular`` below :data:`DEPENDENT_SINGULAR`.
    """

    state: np.ndarray
    constraints: np.ndarray
    samples: np.ndarray
    singular: np.ndarray
    dependent: np.ndarray

    def take(self, rows) -> Dependence:
        """The rows that the boolean mask (or index array) ``rows`` selects."""
        return take_rows(self, rows)


def dependence(layout: Layout, flat) -> Dependence:
    r"""How far apart the C-surfaces of every pair of constraints of a state are at
    its data (:class:`Dependence`).
    """
    scale = np.sqrt(np.asarray(layout.noise_var))
    rows = []
    for group, g in zip(layout.groups, state_gradients(layout, jnp.asarray(flat)), strict=True):
        if len(group.constraints) < 2:
            continue
        g = np.asarray(g) * scale  # (n, k, 4), whitened
        unit = g / np.linalg.norm(g, axis=2, keepdims=True)
        units = dict(zip(group.constraints, np.moveaxis(unit, 1, 0), strict=True))
        for j, k in itertools.combinations(group.constraints, 2):
            cos = np.abs(np.sum(units[j] * units[k], axis=1))
            singular = float(np.median(np.sqrt(np.maximum(1.0 - cos, 0.0))))
            rows.append(
                (group.label, (j, k), len(group.q), singular, singular < DEPENDENT_SINGULAR)
            )
    columns = list(zip(*rows, strict=True)) if rows else [()] * len(Dependence._fields)
    return Dependence(
        np.array(columns[0], dtype=object),
        tuples(columns[1]),
        np.array(columns[2], dtype=int),
        np.array(columns[3], dtype=float),
        np.array(columns[4], dtype=bool),
    )


def dependent_pairs(table: Dependence) -> list[tuple[int, int]]:
    """The dependent pairs of ``table`` (from :func:`dependence`), each once, in order."""
    return sorted(set(table.constraints[table.dependent]))


def dependent_text(table: Dependence, constraints) -> list[str]:
    """One phrase per dependent pair, e.g. ``"c-15 and d-16 (states 47, 1)"``."""
    out = []
    for pair in dependent_pairs(table):
        states = [
            state
            for state, pair_, dependent in zip(
                table.state, table.constraints, table.dependent, strict=True
            )
            if dependent and pair_ == pair
        ]
        names = " and ".join(constraints[k] for k in pair)
        out.append(f"{names} (state{'s' * (len(states) > 1)} {', '.join(states)})")
    return out


def weaker_features(layout: Layout, table: Dependence) -> tuple[list[int], list[int]]:
    """Vertices and edges (indices into ``layout.vertices`` / ``layout.edges``) that a
    restart moves to part each dependent pair of ``table``: those of the pair's
    constraint with fewer samples (the later one on a tie) that the other does not use.
    """
    vertices, edges = set(), set()
    for j, k in dependent_pairs(table):
        weak, strong = _weaker(layout, j, k)
        if layout.vertex_of[weak] != layout.vertex_of[strong]:
            vertices.add(layout.vertex_of[weak])
        if layout.edge_of[weak] != layout.edge_of[strong]:
            edges.add(layout.edge_of[weak])
    return sorted(vertices), sorted(edges)


def _weaker(layout: Layout, j: int, k: int) -> tuple[int, int]:
    """The pair ``(weak, strong)`` of constraints ``j`` and ``k``: the weak one has fewer
    samples in its states (the later one on a tie)."""
    samples = layout.constraint_samples
    return (j, k) if samples[j] < samples[k] else (k, j)


def one_surface(layout: Layout, table: Dependence) -> Layout:
    r"""``layout`` with each state that holds a dependent pair of ``table`` taken as one
    C-surface: the pair's weaker constraint (fewer samples, the later on a tie, as
    :func:`weaker_features` has it) left out of that state, whose samples then
    lie on the other's surface. The same features and flat vector; ``layout`` itself
    where no pair is dependent.

    Where two surfaces of a state nearly coincide, one combination of the two
    residuals has almost no noise (:math:`G_i\Sigma G_i^\top` is nearly singular),
    so the first-order likelihood takes it as measured almost exactly, and its
    curvature pins every feature that moves the pair apart, and those of every
    constraint sharing one with them, far beyond what the data say. With the state
    as one surface, those samples say what one surface's samples say. With the robust
    likelihood, a sample whose alternative state is such a state gets the same
    alternative with one constraint fewer.

    Examples
    --------
    >>> import numpy as np
    >>> from cspace_bayes.likelihood import Group, arrange
    >>> from cspace_bayes.models import Feature, get_model
    >>> vertex = Feature("body", "vertex", "1")
    >>> edges = (Feature("environment", "edge", "a"), Feature("environment", "edge", "b"))
    >>> q = np.zeros((3, 4))
    >>> layout = arrange(("1-a", "1-b"), (get_model("body_vertex_edge"),) * 2, (vertex,), edges,
    ...                  (0, 0), (0, 1), (Group(q, (0,), "1"), Group(q[:2], (0, 1), "2")),
    ...                  np.full(4, 1e-3))
    >>> pair = Dependence(np.array(["2"], dtype=object), tuples([(0, 1)]), np.array([2]),
    ...                   np.array([1e-6]), np.array([True]))
    >>> [g.constraints for g in one_surface(layout, pair).groups]  # 1-b has fewer samples
    [(0,), (0,)]
    """
    drop: dict[str, set[int]] = {}
    for state, (j, k), dependent in zip(
        table.state, table.constraints, table.dependent, strict=True
    ):
        if dependent:
            drop.setdefault(state, set()).add(_weaker(layout, j, k)[0])
    if not drop:
        return layout
    groups = tuple(
        dataclasses.replace(
            g, constraints=tuple(c for c in g.constraints if c not in drop[g.label])
        )
        if g.label in drop
        else g
        for g in layout.groups
    )
    # the same states as alternatives, which name them by their constraints
    reduced = {
        g.constraints: new.constraints
        for g, new in zip(layout.groups, groups, strict=True)
        if g.label in drop
    }
    reduced_layout = layout.with_groups(groups)
    if layout.robust_samples is None:
        return reduced_layout
    # Each sample's alternative state, in the order of the groups, with the same states
    # taken as one surface.
    keys = [
        key for block in layout.robust_samples.blocks for key, n in block.runs for _ in range(n)
    ]
    others = [keys[i][1] for i in layout.robust_samples.order]
    others = [None if o is None else reduced.get(o, o) for o in others]
    start = np.cumsum([0] + [len(g.q) for g in groups])
    alternatives = [others[a:b] for a, b in itertools.pairwise(start)]
    samples = robust_samples(reduced_layout, alternatives, mixture=layout.robust.mixture)
    return reduced_layout.replace(robust_samples=samples)
