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

import numpy as np
import pandas as pd
from scipy.stats import chi2

from cspace_bayes.likelihood import Layout, squared_distances

__all__ = [
    "MISFIT_P",
    "MISFIT_RATIO",
    "misfit_constraints",
    "misfit_text",
    "private_features",
    "state_fit",
    "unexplained",
]

MISFIT_RATIO = 2.0
MISFIT_P = 1e-4

STATE_FIT_COLUMNS = ("state", "constraints", "samples", "mean_d2", "p_value", "misfit")


def state_fit(layout: Layout, flat) -> pd.DataFrame:
    r"""How well the estimate ``flat`` explains every group's data.

    Returns
    -------
    pandas.DataFrame
        One row per group of ``layout.groups`` (a state in ``joint`` mode, a
        constraint's data set in ``independent`` mode): ``state`` (its label),
        ``constraints`` (their indices, a tuple), ``samples``, ``mean_d2``
        (:math:`\overline{D^2}`), ``p_value`` (the chi-squared upper tail of
        :math:`\sum_i D_i^2` with :math:`nk` degrees of freedom) and ``misfit``.
    """
    rows = []
    for group, d2 in zip(layout.groups, squared_distances(layout, flat), strict=True):
        dof = d2.size * len(group.constraints)
        total = float(np.sum(d2))
        mean = total / dof if dof else np.nan
        p = float(chi2.sf(total, dof)) if dof else np.nan
        rows.append(
            {
                "state": group.label,
                "constraints": tuple(group.constraints),
                "samples": d2.size,
                "mean_d2": mean,
                "p_value": p,
                "misfit": bool(dof and mean > MISFIT_RATIO and p < MISFIT_P),
            }
        )
    return pd.DataFrame(rows, columns=list(STATE_FIT_COLUMNS))


def misfit_constraints(table: pd.DataFrame, states=None) -> list[int]:
    """Indices of the constraints of every misfit state in ``table`` (from :func:`state_fit`),
    or of the states that the boolean mask ``states`` (one per row) marks."""
    states = table.misfit if states is None else states
    return sorted({k for row in table[np.asarray(states, dtype=bool)].constraints for k in row})


def unexplained(table: pd.DataFrame) -> np.ndarray:
    """The states (a boolean mask over the rows of ``table``, from :func:`state_fit`) whose
    distances chance alone would rarely give, :math:`p <` :data:`MISFIT_P`, however
    small the excess.

    The mode search looks again at these, not only at the misfit ones: a local mode
    can explain a state only a little worse than the noise does. On seed 15 of the
    simulated spindle the first search left g-5 at a point 0.3 m and 60° from the
    truth, with Laplace sds of 2.5 mm and state 29 (b-10, g-5) at a mean squared
    distance of 1.30 over 240 samples (p = 7e-6): not misfit, yet 98 below the log
    posterior of the mode that the truth leads to, which the grid's restart then
    reached. Only states beyond :data:`MISFIT_RATIO` as well are called misfit.
    """
    return np.asarray(table.p_value < MISFIT_P, dtype=bool)


def private_features(
    layout: Layout, table: pd.DataFrame, states=None
) -> tuple[list[int], list[int]]:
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


def misfit_text(table: pd.DataFrame, constraints) -> list[str]:
    """One phrase per misfit state, e.g. ``"state 66 (j-3): mean squared Mahalanobis
    distance 288 over 42 samples, where the task's noise gives 1"``; in ``independent``
    mode, whose groups are the constraints' data sets, ``"the data set of j-3: ..."``."""
    out = []
    for row in table[table.misfit].itertuples():
        names = " ".join(constraints[k] for k in row.constraints)
        where = f"the data set of {names}" if row.state == names else f"state {row.state} ({names})"
        out.append(
            f"{where}: mean squared Mahalanobis distance {row.mean_d2:.3g} "
            f"over {row.samples} samples, where the task's noise gives 1"
        )
    return out
