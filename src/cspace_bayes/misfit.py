r"""Whether a fit explains each state's data: a chi-squared test of the noise.

At the truth, to first order, each sample of a state with ``k`` constraints is at
a squared Mahalanobis distance :math:`D_i^2 = r_i^\top (G_i \Sigma G_i^\top)^{-1} r_i`
from the intersection of its C-surfaces that is :math:`\chi^2_k`, so a state with
``n`` samples has :math:`\sum_i D_i^2 \sim \chi^2_{nk}` and mean
:math:`\overline{D^2} = \sum_i D_i^2 / (nk)` near 1 (within :math:`\sqrt{2/(nk)}`).
A state is **misfit** when both

* :math:`\overline{D^2}` exceeds :data:`MISFIT_RATIO` (the samples sit, on
  average, more than :math:`\sqrt 2` times as far from the modelled surfaces as
  the task's noise explains), and
* the chi-squared upper tail probability of :math:`\sum_i D_i^2` is below
  :data:`MISFIT_P` (chance alone would rarely do it: a state of a few samples is
  not called misfit for a ratio of 2).

A misfit means the estimate does not describe that state's data: the optimiser
stopped in a local mode (a feature started far off), the state's contact label is
wrong, or the noise is larger than the task's ``[noise]`` says. The effect size
keeps the test from firing on data whose noise is merely a little larger or
correlated, as a real tracker's is.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.stats import chi2

from cspace_bayes.likelihood import Layout, squared_distances

__all__ = [
    "MISFIT_P",
    "MISFIT_RATIO",
    "StateFit",
    "misfit_constraints",
    "misfit_text",
    "private_features",
    "state_fit",
    "unexplained",
]

MISFIT_RATIO = 2.0
MISFIT_P = 1e-4


class StateFit(NamedTuple):
    r"""How well an estimate explains each group's data: one array entry per group of
    ``layout.groups`` (a state in ``joint`` mode, a constraint's data set in
    ``independent`` mode).

    Attributes
    ----------
    state : numpy.ndarray of str
        The group's label.
    constraints : numpy.ndarray of tuple
        The indices of its constraints.
    samples : numpy.ndarray of int
    mean_d2 : numpy.ndarray of float
        :math:`\overline{D^2}`, the mean squared Mahalanobis distance per constraint.
    p_value : numpy.ndarray of float
        The chi-squared upper tail of :math:`\sum_i D_i^2` with :math:`nk` degrees of
        freedom.
    misfit : numpy.ndarray of bool
    """

    state: np.ndarray
    constraints: np.ndarray
    samples: np.ndarray
    mean_d2: np.ndarray
    p_value: np.ndarray
    misfit: np.ndarray

    def take(self, rows) -> StateFit:
        """The rows that the boolean mask (or index array) ``rows`` selects."""
        return take_rows(self, rows)


def take_rows(table, rows):
    """The rows ``rows`` (a boolean mask or indices) of a NamedTuple of equal-length arrays."""
    rows = np.asarray(rows)
    return type(table)(*(np.asarray(column)[rows] for column in table))


def tuples(values) -> np.ndarray:
    """A 1-d object array of the tuples ``values`` (numpy would make a 2-d array of them)."""
    out = np.empty(len(values), dtype=object)
    out[:] = [tuple(v) for v in values]
    return out


def state_fit(layout: Layout, flat) -> StateFit:
    r"""How well the estimate ``flat`` explains every group's data (:class:`StateFit`).

    A group of :math:`n` samples of :math:`k` constraints is misfit when its mean
    squared distance exceeds :data:`MISFIT_RATIO` and the chi-squared tail is below
    :data:`MISFIT_P`.
    """
    columns = [[] for _ in StateFit._fields]
    for group, d2 in zip(layout.groups, squared_distances(layout, flat), strict=True):
        dof = d2.size * len(group.constraints)
        total = float(np.sum(d2))
        mean = total / dof if dof else np.nan
        p = float(chi2.sf(total, dof)) if dof else np.nan
        misfit = bool(dof and mean > MISFIT_RATIO and p < MISFIT_P)
        row = (group.label, tuple(group.constraints), d2.size, mean, p, misfit)
        for column, value in zip(columns, row, strict=True):
            column.append(value)
    state, constraints, samples, mean, p, misfit = columns
    return StateFit(
        np.array(state, dtype=object),
        tuples(constraints),
        np.array(samples, dtype=int),
        np.array(mean, dtype=float),
        np.array(p, dtype=float),
        np.array(misfit, dtype=bool),
    )


def misfit_constraints(table: StateFit, states=None) -> list[int]:
    """Indices of the constraints of every misfit state in ``table`` (from :func:`state_fit`),
    or of the states that the boolean mask ``states`` (one per row) marks."""
    states = table.misfit if states is None else states
    return sorted(
        {k for row in table.take(np.asarray(states, dtype=bool)).constraints for k in row}
    )


def unexplained(table: StateFit) -> np.ndarray:
    """The states (a boolean mask over the rows of ``table``, from :func:`state_fit`) whose
    distances chance alone would rarely give, :math:`p <` :data:`MISFIT_P`, however
    small the excess.

    The mode search looks again at these, not only at the misfit ones: a local mode
    can explain a state only a little worse than the noise does, yet lie far below
    the highest mode (seed 15 of the simulated spindle:
    docs/lab/2026-12-model-record.md, "Pipeline", step 2). Only states beyond
    :data:`MISFIT_RATIO` as well are called misfit.
    """
    return np.asarray(table.p_value < MISFIT_P, dtype=bool)


def private_features(layout: Layout, table: StateFit, states=None) -> tuple[list[int], list[int]]:
    """Vertices and edges (indices into ``layout.vertices`` / ``layout.edges``) that only
    constraints of misfit states use (or of the states that the boolean mask
    ``states`` marks): the ones that a restart may move without undoing what the
    other constraints determine.
    """
    bad = set(misfit_constraints(table, states))
    good = set(range(len(layout.constraints))) - bad
    vertices = {layout.vertex_of[k] for k in bad} - {layout.vertex_of[k] for k in good}
    edges = {layout.edge_of[k] for k in bad} - {layout.edge_of[k] for k in good}
    return sorted(vertices), sorted(edges)


def misfit_text(table: StateFit, constraints) -> list[str]:
    """One phrase per misfit state, e.g. ``"state 66 (j-3): mean squared Mahalanobis
    distance 288 over 42 samples, where the task's noise gives 1"``; in ``independent``
    mode, whose groups are the constraints' data sets, ``"the data set of j-3: ..."``."""
    out = []
    for row in zip(*table.take(table.misfit), strict=True):
        row = StateFit(*row)
        names = " ".join(constraints[k] for k in row.constraints)
        where = f"the data set of {names}" if row.state == names else f"state {row.state} ({names})"
        out.append(
            f"{where}: mean squared Mahalanobis distance {row.mean_d2:.3g} "
            f"over {row.samples} samples, where the task's noise gives 1"
        )
    return out
