"""The result of a fit, and its tables in the form of the results folder's files."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pandas as pd

from cspace_bayes.errors import InputError
from cspace_bayes.models import PARAMETER_NAMES
from cspace_bayes.problem import Problem

__all__ = [
    "FLAG_COLUMNS",
    "STATUS_CODES",
    "SUMMARY_COLUMNS",
    "FitResult",
    "FitStatus",
    "fit_status",
]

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

STATUS_CODES = ("ok", "undetermined", "misfit", "dependent", "mode_not_found")
"""The codes of :class:`FitStatus`, from the least to the most severe: the data leave
some constraint to the prior; some state's data are not explained by the estimate;
two constraints of a state became one surface; the search stopped before the mode."""


class FitStatus(NamedTuple):
    """How a fit ended, as a value (each issue is also warned of when it happens).

    Attributes
    ----------
    code : str
        One of :data:`STATUS_CODES`: ``"ok"``, or the most severe issue found.
    message : str
        What was found, every issue's sentence joined by `` | ``; empty when ``ok``.
    codes : tuple of str
        Every issue's code, in the order found.

    Examples
    --------
    >>> fit_status([])
    FitStatus(code='ok', message='', codes=())
    >>> fit_status([("misfit", None, "state 9 is misfit")]).code
    'misfit'
    """

    code: str
    message: str
    codes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the fit ended with no issue."""
        return self.code == "ok"


OK = FitStatus("ok", "", ())
"""The status of a fit that ended with no issue."""


def fit_status(issues) -> FitStatus:
    """The :class:`FitStatus` of a list of ``(code, warning class, message)`` issues."""
    codes = tuple(code for code, _, _ in issues)
    if not codes:
        return OK
    worst = max(codes, key=STATUS_CODES.index)
    return FitStatus(worst, " | ".join(message for _, _, message in issues), codes)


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
        The diagnostics table (``flags.csv``), computed once by :func:`cspace_bayes.fit`
        (:func:`cspace_bayes.diagnostics.check`).
    status : FitStatus
        How the fit ended: a code and a message.
    mode : object or None
        For ``map`` and ``nuts``, the posterior mode found on the way
        (:class:`cspace_bayes.posterior.Mode`).
    sharing : str
        ``"joint"`` or ``"independent"``: how features were shared in the fit.
    state_fit : StateFit or None
        For ``map`` and ``nuts``, how well the mode explains each state's data
        (:func:`cspace_bayes.misfit.state_fit`).
    dependence : Dependence or None
        For ``map`` and ``nuts``, whether the constraints of each state are distinct
        surfaces at its data, at the mode (:func:`cspace_bayes.dependence.dependence`).
    samples : pandas.DataFrame or None
        For ``map`` and ``nuts``, the per-sample table (``samples.csv``,
        :func:`cspace_bayes.sample_results.sample_table`).
    noise : pandas.DataFrame or None
        Where noise scales were inferred, their posterior (``noise_scales.csv``,
        :func:`cspace_bayes.sample_results.noise_table`).
    widened : dict
        For ``map``, per constraint whose intervals the profile of the log posterior
        widened beyond the Laplace approximation's, what it widened, in words
        (:func:`cspace_bayes.posterior.profile_widening`); the flags repeat it.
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
    sharing: str = "joint"
    state_fit: object | None = None  # cspace_bayes.misfit.StateFit
    dependence: object | None = None  # cspace_bayes.dependence.Dependence
    status: FitStatus = OK
    samples: pd.DataFrame | None = None
    noise: pd.DataFrame | None = None
    widened: dict = field(default_factory=dict)

    @classmethod
    def from_tables(
        cls, problem: Problem, summary: pd.DataFrame, flags: pd.DataFrame, posterior=None
    ) -> FitResult:
        """The result that a results folder's tables describe (:func:`cspace_bayes.load_results`).

        ``params``, ``sd`` and ``stats`` come from ``summary`` (one row per constraint of
        ``problem`` and parameter), ``sharing`` from the posterior's attributes; what the
        folder does not keep (the mode, the per-state tables, the status) is left at
        its default.

        Raises
        ------
        InputError
            When ``summary`` has no row for a constraint that ``problem``'s data hold.
        """
        names = list(problem.constraints)
        present = set(summary["constraint"])
        missing = [n for n in names if n not in present]
        if missing:
            raise InputError(
                f"the results have no estimate of {', '.join(missing)}, which the data hold; "
                "use the data the results were fitted to"
            )
        rows = summary.set_index(["constraint", "parameter"])
        index = pd.MultiIndex.from_product([names, list(PARAMETER_NAMES)])
        rows = rows.reindex(index)

        def column(name):
            return rows[name].to_numpy(dtype=float)

        sd = column("sd").reshape(-1, 5)
        stats = pd.DataFrame({name: column(name) for name in SUMMARY_COLUMNS[5:]})
        attrs = {} if posterior is None else dict(posterior["posterior"].attrs)
        return cls(
            method=str(summary["method"].iloc[0]),
            problem=problem,
            params=column("mean").reshape(-1, 5),
            sd=None if np.isnan(sd).all() else sd,
            stats=None if stats.isna().all().all() else stats,
            posterior=posterior,
            flags=flags,
            sharing=str(attrs.get("sharing", "joint")),
        )

    @property
    def task(self):
        """The task that was fitted (``problem.task``)."""
        return self.problem.task

    @property
    def constraints(self) -> tuple[str, ...]:
        """The constraint names, in the row order of :attr:`params`."""
        return self.problem.constraints

    def summary(self) -> pd.DataFrame:
        """One row per (constraint, parameter), the columns of ``summary.csv``: the
        parameters ``b c d e f`` and then ``angle``, the normal's angle atan2(f, e) in
        radians with its interval taken on the circle
        (:func:`~cspace_bayes.posterior_tree.angle_stats`)."""
        from cspace_bayes.posterior_tree import angle_stats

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
        angle = angle_stats(self.posterior, self.params, self.constraints)
        angle.insert(0, "constraint", list(self.constraints))
        angle.insert(1, "parameter", "angle")
        angle.insert(2, "method", self.method)
        table = pd.concat([table, angle], ignore_index=True)
        order = {name: k for k, name in enumerate(self.constraints)}
        table = table.sort_values(
            "constraint", key=lambda c: c.map(order), kind="stable", ignore_index=True
        )
        return table[list(SUMMARY_COLUMNS)]

    def estimates(self) -> pd.DataFrame:
        """The point estimates as a wide table: one row per constraint, columns ``b c d e f``."""
        return pd.DataFrame(
            self.params,
            index=pd.Index(self.constraints, name="constraint"),
            columns=list(PARAMETER_NAMES),
        )
