"""The result of a fit, and its tables in the form of the results folder's files."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from cspace_bayes.models import PARAMETER_NAMES
from cspace_bayes.problem import Problem

__all__ = ["FLAG_COLUMNS", "SUMMARY_COLUMNS", "FitResult"]

SUMMARY_COLUMNS = (
    "constraint",
    "parameter",
    "method",
    "mean",
    "sd",
    "q05",
    "q95",
    "r_hat",
    "ess_bulk",
    "ess_tail",
)
FLAG_COLUMNS = ("constraint", "status", "reasons", "advice")


@dataclass(frozen=True)
class FitResult:
    """Estimates of every constraint's ``(b, c, d, e, f)``.

    Attributes
    ----------
    method : str
        ``"tls"``, ``"map"`` or ``"nuts"``.
    problem : Problem
        What was fitted.
    params : numpy.ndarray, shape (m, 5)
        The point estimate (the posterior mean for ``nuts``), one row per
        constraint of ``problem.constraints``.
    sd : numpy.ndarray or None, shape (m, 5)
        Standard deviations, where the method gives them.
    orientation : tuple of str
        Per constraint, the rule that chose the normal's sign ("approach" or "angle").
    stats : pandas.DataFrame or None
        Extra per-(constraint, parameter) columns of the summary (q05, q95,
        r_hat, ess_bulk, ess_tail), where the method gives them.
    posterior : object or None
        The ArviZ DataTree of a sampled posterior.
    flags : pandas.DataFrame or None
        The diagnostics table (``flags.csv``); ``None`` until checked.
    mode : object or None
        For ``map`` and ``nuts``, the posterior mode found on the way
        (:class:`cspace_bayes.posterior.Mode`).
    layout_mode : str
        ``"joint"`` or ``"independent"``: how features were shared in the fit.
    state_fit : pandas.DataFrame or None
        For ``map`` and ``nuts``, how well the mode explains each state's data
        (:func:`cspace_bayes.misfit.state_fit`).
    dependence : pandas.DataFrame or None
        For ``map`` and ``nuts``, whether the constraints of each state are distinct
        surfaces at its data, at the mode (:func:`cspace_bayes.dependence.dependence`).
    """

    method: str
    problem: Problem
    params: np.ndarray
    sd: np.ndarray | None = None
    orientation: tuple[str, ...] = ()
    stats: pd.DataFrame | None = None
    posterior: object | None = None
    flags: pd.DataFrame | None = field(default=None)
    mode: object | None = None
    layout_mode: str = "joint"
    state_fit: pd.DataFrame | None = None
    dependence: pd.DataFrame | None = None

    @property
    def constraints(self) -> tuple[str, ...]:
        """The constraint names, in the row order of :attr:`params`."""
        return self.problem.constraints

    def summary(self) -> pd.DataFrame:
        """One row per (constraint, parameter), the columns of ``summary.csv``."""
        m = len(self.constraints)
        table = pd.DataFrame(
            {
                "constraint": np.repeat(self.constraints, 5),
                "parameter": np.tile(PARAMETER_NAMES, m),
                "method": self.method,
                "mean": self.params.reshape(-1),
                "sd": np.nan if self.sd is None else self.sd.reshape(-1),
            }
        )
        for column in SUMMARY_COLUMNS[5:]:
            table[column] = np.nan if self.stats is None else self.stats[column].to_numpy()
        return table[list(SUMMARY_COLUMNS)]

    def estimates(self) -> pd.DataFrame:
        """The point estimates as a wide table: one row per constraint, columns ``b c d e f``."""
        return pd.DataFrame(
            self.params,
            index=pd.Index(self.constraints, name="constraint"),
            columns=list(PARAMETER_NAMES),
        )

    def flag_table(self) -> pd.DataFrame:
        """The diagnostics table (:func:`cspace_bayes.diagnostics.check`)."""
        if self.flags is not None:
            return self.flags
        from cspace_bayes.diagnostics import check

        return check(self)
