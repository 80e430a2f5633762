"""Which constraints are determined well enough, and which fits did not converge.

Three kinds of check give each constraint a status (``flags.csv``):

* **convergence** (``nuts`` only), with ArviZ's figures: R-hat above
  :data:`RHAT_MAX`, bulk or tail ESS below :data:`ESS_MIN`, any divergent
  transition, E-BFMI below :data:`BFMI_MIN` in any chain; divergences and E-BFMI
  belong to a block of the sampler, so they count against the constraints that
  move with its features: those of the main block against every constraint but
  the ones that move with loose features alone, those of the block of loose
  features (:mod:`cspace_bayes.sampling`) against the constraints that use them;
* **determination** (``map`` and ``nuts``): the sd of b, c or d above the task's
  ``tolerance.length``, the sd of the normal direction atan2(f, e) above
  ``tolerance.angle`` (its sd is √(sd(e)² + sd(f)²) to first order), or a posterior
  sd of b, c or d above half the prior's (the data barely moved the prior);
* **fit** (``map`` and ``nuts``): a state holding the constraint whose data the
  mode does not explain (:mod:`cspace_bayes.misfit`): the fit did not reach a
  model of those data (a local mode), or the label or the noise is wrong; or a
  state where the constraint and another are one C-surface at the mode
  (:mod:`cspace_bayes.dependence`), which the search could not part.

* **samples** (``map`` and ``nuts`` with the robust likelihood's mixture,
  :mod:`cspace_bayes.robust`): the constraint's data set holds samples that the
  model calls mislabelled (explained best by the state across their nearest
  transition) or glitches (a ``p_outlier`` of at least
  :data:`~cspace_bayes.sample_results.SET_ASIDE_P` in ``samples.csv``); their counts
  and time ranges go in ``reasons``.

A constraint failing a determination check is ``needs_more_demonstration`` (more
data is the fix; convergence, fit and sample figures are listed in its reasons
too), else one failing a convergence or a fit check is ``not_converged``, else one
whose data set holds such samples is ``check_samples``, else ``ok``. The order
puts first what makes the estimate itself unusable: the robust fit has already set
those samples aside, so ``check_samples`` says the estimate passed every other
check and asks the user to look at the labels or the tracker at those times. A
``tls`` fit gives no uncertainty, so no check runs: its constraints are
``unchecked`` (never ``ok``, which would claim what no check showed).
``reasons`` also gives the range of every configuration variable over the
constraint's data set, and ``advice`` what to demonstrate next
(:mod:`cspace_bayes.advice`).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from cspace_bayes.advice import advise
from cspace_bayes.dependence import dependent_text
from cspace_bayes.misfit import misfit_text
from cspace_bayes.results import FLAG_COLUMNS, FitResult
from cspace_bayes.sample_results import SET_ASIDE_P

__all__ = ["BFMI_MIN", "ESS_MIN", "RHAT_MAX", "SIGN_RULES", "check"]

RHAT_MAX = 1.01
ESS_MIN = 400
BFMI_MIN = 0.3
#: A posterior sd of b, c or d above this share of the prior's means the data barely
#: moved the prior: where data determine a length, its sd is far below the prior's L.
#: The flags and the fit's undetermined warning both use it.
PRIOR_SHARE = 0.5


def _ranges(result: FitResult, m: int) -> str:
    task = result.problem.task
    q = result.problem.q[result.problem.data_set(m)]
    unit = task.angle_unit
    factor = task.angle_factor
    parts = [
        f"y {q[:, 0].min():.3f}…{q[:, 0].max():.3f} m",
        f"z {q[:, 1].min():.3f}…{q[:, 1].max():.3f} m",
    ]
    theta = q[:, 2] / factor
    parts.append(f"theta {theta.min():.3g}…{theta.max():.3g} {unit}")
    if result.problem.models[m].uses_head:
        parts.append(f"delta {1e3 * q[:, 3].min():.1f}…{1e3 * q[:, 3].max():.1f} mm")
    return "range of data: " + ", ".join(parts)


def _block_figures(posterior, prefix: str, where: str) -> list[str]:
    """Divergences and E-BFMI of one NUTS block (``prefix`` of its statistics)."""
    import arviz as az

    out = []
    divergent = int(posterior.sample_stats[f"{prefix}diverging"].sum())
    if divergent:
        out.append(f"{divergent} divergent transitions{where}")
    bfmi = np.asarray(az.bfmi(posterior, var_names=f"{prefix}energy")[f"{prefix}energy"]).ravel()
    low = bfmi[bfmi < BFMI_MIN]
    if low.size:
        values = ", ".join(f"{v:.2f}" for v in low)
        out.append(f"E-BFMI {values} < {BFMI_MIN} in {low.size} chain(s){where}")
    return out


def _names(text: str) -> list[str]:
    """The names of a comma-separated posterior attribute (none for an empty one)."""
    return [name for name in text.split(", ") if name]


def _run_figures(result: FitResult) -> dict[str, list[str]]:
    """Divergences and E-BFMI per constraint, per block of the sampler: those of the
    main block count against the constraints that move with its features (the
    posterior's ``main_constraints``; every constraint in a file without it), those
    of the block of loose features (:mod:`cspace_bayes.sampling`) against the
    constraints that use them."""
    if result.method != "nuts":
        return {}
    posterior = result.posterior
    run = _block_figures(posterior, "", "")
    attrs = posterior.posterior.attrs
    loose = _names(attrs.get("loose_constraints", ""))
    main = attrs.get("main_constraints")
    main = set(result.constraints) if main is None else set(_names(main))
    figures = {name: list(run) if name in main else [] for name in result.constraints}
    if loose:
        where = f" in the block of {attrs['loose_features']}"
        for name in loose:
            figures[name] += _block_figures(posterior, "loose_", where)
    return figures


def _time_ranges(frame: pd.DataFrame, most: int = 3) -> str:
    """Where ``frame``'s samples are: per demonstration, the span of their times, at most
    ``most`` demonstrations and then how many more."""
    parts = [
        f"{demo} t = {g.t.min():.3f}–{g.t.max():.3f} s"
        if len(g) > 1
        else f"{demo} t = {g.t.min():.3f} s"
        for demo, g in frame.groupby("demo", sort=False)
    ]
    more = f" and {len(parts) - most} more demonstrations" if len(parts) > most else ""
    return ", ".join(parts[:most]) + more


def _suspects(result: FitResult, m: int) -> list[str]:
    """The reason naming the samples of constraint ``m``'s data set that the robust model
    calls mislabelled or glitches, or none."""
    table = result.samples
    if table is None or table.p_outlier.isna().all():
        return []
    labels = result.problem.states_of(m)
    mine = table[table.state.isin(labels) & (table.p_outlier >= SET_ASIDE_P)]
    if mine.empty:
        return []
    relabel = mine[mine.suggested_state != ""]
    glitch = mine[mine.suggested_state == ""]
    parts = []
    if len(relabel):
        parts.append(
            f"{len(relabel)} sample(s) explained better by the state across their nearest "
            f"transition ({_time_ranges(relabel)})"
        )
    if len(glitch):
        parts.append(f"{len(glitch)} sample(s) that no state explains ({_time_ranges(glitch)})")
    return [
        f"{' and '.join(parts)}: set aside by the robust fit (p_outlier ≥ {SET_ASIDE_P:g}); "
        "check their labels or the tracker there (samples.csv)"
    ]


def _holding(table, m: int):
    """The rows of a per-state table (:class:`~cspace_bayes.misfit.StateFit` or
    :class:`~cspace_bayes.dependence.Dependence`) that hold constraint ``m``; ``None``
    if there is no table."""
    if table is None:
        return None
    return table.take(np.array([m in c for c in table.constraints], dtype=bool))


def _misfits(result: FitResult, m: int) -> list[str]:
    """The misfit states that hold constraint ``m``, one reason each."""
    own = _holding(result.state_fit, m)
    return [
        f"the fit does not explain {text} (a local mode, a wrong contact label, or noise "
        "above the task's [noise])"
        for text in ([] if own is None else misfit_text(own, result.constraints))
    ]


def _dependents(result: FitResult, m: int) -> list[str]:
    """The pairs of one surface that hold constraint ``m``, one reason each."""
    own = _holding(result.dependence, m)
    sds = "; the Laplace sds take that state as one surface" if result.method == "map" else ""
    return [
        f"at the mode, {text} are one C-surface at their data, which the search could not "
        f"part (a wrong contact label, or states seen over too few configurations){sds}"
        for text in ([] if own is None else dependent_text(own, result.constraints))
    ]


#: How each normal's sign was decided (:mod:`cspace_bayes.orientation`), as ``reasons``
#: say it.
SIGN_RULES = {
    "approach": "normal's sign: φ > 0 on the side the contact was approached from",
    "angle": "normal's sign: by the angle rule, atan2(f, e) in (−90°, 90°], because the "
    "samples before the contact cannot tell the approach side (record free-space motion "
    "before it; the sign may be the other one)",
}


def check(result: FitResult, advise_flagged: bool = True) -> pd.DataFrame:
    """The flags table of ``result`` (columns ``constraint, status, reasons, advice``).

    ``advice`` is filled for every ``needs_more_demonstration`` constraint by
    :func:`cspace_bayes.advice.advise` (what to demonstrate next), unless
    ``advise_flagged`` is false.

    Examples
    --------
    >>> import cspace_bayes as cb
    >>> from cspace_bayes.simulate import example_problem
    >>> flags = cb.check(cb.fit(example_problem(), "tls"))
    >>> flags[["constraint", "status"]].values.tolist()
    [['b-10', 'unchecked'], ['b-8', 'unchecked']]
    >>> flags.reasons[0].split(";")[0]
    "no check ran: method 'tls' gives no uncertainty"
    """
    task = result.problem.task
    prior_scales = task.prior_scales(result.constraints)
    run = _run_figures(result)
    summary = result.summary()
    rows = []
    for m, name in enumerate(result.constraints):
        undetermined, unconverged = [], list(run.get(name, []))
        if result.sd is not None:
            sd = result.sd[m]
            for j, p in enumerate("bcd"):
                if sd[j] > task.tolerance_length:
                    tolerance_mm = 1e3 * task.tolerance_length
                    undetermined.append(
                        f"sd({p}) = {1e3 * sd[j]:.3g} mm > tolerance {tolerance_mm:.3g} mm"
                    )
            angle_sd = math.hypot(sd[3], sd[4])
            if angle_sd > task.tolerance_angle:
                unit = task.angle_unit
                f = task.angle_factor
                undetermined.append(
                    f"sd(normal direction) = {angle_sd / f:.3g} {unit} > tolerance "
                    f"{task.tolerance_angle / f:.3g} {unit}"
                )
            wide = sd[:3] > PRIOR_SHARE * prior_scales[m]
            if np.any(wide):
                undetermined.append(
                    f"the data barely moved the prior (posterior sd above {PRIOR_SHARE:g} × the "
                    f"prior's {prior_scales[m][wide].max():g} m)"
                )
        if result.method == "nuts":
            own = summary[summary.constraint == name].set_index("parameter")
            for p, row in own.iterrows():
                if row.r_hat > RHAT_MAX:
                    unconverged.append(f"r_hat({p}) = {row.r_hat:.3f} > {RHAT_MAX}")
                ess = min(row.ess_bulk, row.ess_tail)
                if ess < ESS_MIN:
                    unconverged.append(f"ess({p}) = {ess:.0f} < {ESS_MIN}")
        unconverged += _misfits(result, m) + _dependents(result, m)
        if name in result.widened:
            undetermined.append(result.widened[name])
        suspect = _suspects(result, m)
        if result.sd is None:
            status, reasons = "unchecked", ["no check ran: method 'tls' gives no uncertainty"]
        elif undetermined:
            status, reasons = "needs_more_demonstration", undetermined + unconverged + suspect
        elif unconverged:
            status, reasons = "not_converged", unconverged + suspect
        elif suspect:
            status, reasons = "check_samples", suspect
        else:
            status, reasons = "ok", ["every check passed"]
        reasons.append(_ranges(result, m))
        if len(result.orientation) == len(result.constraints):
            reasons.append(SIGN_RULES[result.orientation[m]])
        rows.append(
            {"constraint": name, "status": status, "reasons": "; ".join(reasons), "advice": ""}
        )
    table = pd.DataFrame(rows, columns=list(FLAG_COLUMNS))
    flagged = table.constraint[table.status == "needs_more_demonstration"]
    if advise_flagged and len(flagged):
        advice = advise(result, flagged)
        table["advice"] = [advice[c].text if c in advice else "" for c in table.constraint]
    return table
