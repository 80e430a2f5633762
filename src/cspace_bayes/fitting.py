"""One entry point for every estimator: :func:`fit`.

The pipeline of ``map`` and ``nuts``: a noise-aware algebraic start for each
constraint (:mod:`cspace_bayes.fns`, or TLS-free zeros for a model without a
linear form), the posterior mode (:func:`cspace_bayes.posterior.find_mode`),
then either the Laplace standard deviations (``map``) or NUTS around the mode
(``nuts``). Reported normals point to the approach side
(:mod:`cspace_bayes.orientation`).
"""

from __future__ import annotations

import dataclasses
import warnings
from statistics import NormalDist

import numpy as np
import pandas as pd

from cspace_bayes.dependence import dependent_text
from cspace_bayes.diagnostics import PRIOR_SHARE, check
from cspace_bayes.errors import (
    DependentWarning,
    InputError,
    MisfitWarning,
    ModeNotFoundWarning,
    UndeterminedWarning,
)
from cspace_bayes.fns import fns_params
from cspace_bayes.likelihood import constraint_params
from cspace_bayes.misfit import misfit_text
from cspace_bayes.orientation import flip, orient_all
from cspace_bayes.posterior import (
    initial_flat,
    laplace_cov,
    laplace_draws,
    profile_widening,
)
from cspace_bayes.posterior_tree import datatree, posterior_stats
from cspace_bayes.problem import Problem, make_layout, prior_length_scale
from cspace_bayes.results import FitResult, fit_status
from cspace_bayes.robust import Robust, log_width
from cspace_bayes.sample_results import noise_table, sample_table
from cspace_bayes.sampling import run_nuts
from cspace_bayes.search import robust_mode, search_mode
from cspace_bayes.tls import fit_tls

__all__ = ["METHODS", "SHARING", "fit", "robust_settings", "starting_estimates", "undetermined"]

METHODS = ("tls", "map", "nuts")
SHARING = ("joint", "independent")
"""How constraints share features: ``joint`` (by name, every state's constraints together)
or ``independent`` (each constraint on its own data set, as the paper does)."""


def starting_estimates(problem: Problem) -> np.ndarray:
    """Per-constraint starting values (m, 5): FNS on the linear form, oriented."""
    start = np.zeros((len(problem.constraints), 5))
    start[:, 3] = 1.0  # a model without a linear form starts from a unit normal (1, 0)
    for m, model in enumerate(problem.models):
        if model.linear_form is not None:
            start[m] = fns_params(model, problem.q[problem.data_set(m)], problem.noise_sd)
    flips, _ = orient_all(problem, start)
    start[flips] = flip(start[flips])
    return start


def robust_settings(problem: Problem) -> Robust | None:
    """The robust likelihood's settings that ``problem``'s task asks for (``[likelihood]``
    ``robust`` and ``noise_scales``), or ``None`` for the plain likelihood. Scales are
    inferred for y, z and θ, and for δ where a model uses the head."""
    task = problem.task
    infer = task.noise_scales == "inferred"
    if not (task.robust or infer):
        return None
    head = task.uses_head(problem.constraints)
    used = np.array([0, 1, 2, 3] if head else [0, 1, 2])
    scales = tuple(bool(infer and j in used) for j in range(4))
    return Robust(task.robust, scales, log_width(problem.q, problem.noise_sd, used))


def fit(
    problem: Problem,
    method: str = "nuts",
    *,
    sharing: str = "joint",
    seed: int = 0,
    chains: int = 4,
    draws: int = 1000,
    warmup: int = 1000,
    max_tree_depth: int = 10,
    chain_method: str = "parallel",
    progress: bool = False,
    profile: bool = False,
) -> FitResult:
    """Estimate every constraint of ``problem``.

    Parameters
    ----------
    problem : Problem
    method : {"tls", "map", "nuts"}
        ``tls`` is the paper's total least squares (each constraint on its own
        data set, whatever ``sharing`` says); ``map`` the posterior mode with
        Laplace standard deviations; ``nuts`` the full posterior.
    sharing : {"joint", "independent"}
        ``joint`` shares features between constraints and uses every state's
        constraints together; ``independent`` fits each constraint on its own
        data set, as the paper does.
    seed, chains, draws, warmup, max_tree_depth, chain_method
        Settings of ``nuts`` (see :func:`cspace_bayes.sampling.run_nuts`); ``seed``
        makes a run repeatable.
    progress : bool
        Show a progress bar while sampling (numpyro's, or with a block of loose
        features :mod:`cspace_bayes.sampling`'s own).
    profile : bool
        ``map`` only: follow the profile of the log posterior along each coordinate of
        the poorly determined constraints' features, and where it is wider than the
        Laplace interval take the profile's (:func:`cspace_bayes.posterior.profile_widening`;
        ``FitResult.widened`` and the flags say where). It costs a constrained search
        per profile point: on the catalogue's validation scenes it made map fits about
        twice as slow (docs/calibration.md).

    Returns
    -------
    FitResult

    Examples
    --------
    >>> import cspace_bayes as cb
    >>> from cspace_bayes.simulate import example_problem
    >>> result = cb.fit(example_problem(), "map")
    >>> result.status.code
    'ok'
    >>> result.estimates().round(3).loc["b-10", ["b", "e", "f"]].tolist()
    [0.198, -0.021, 1.0]
    >>> result.flags.status.tolist()  # the tolerances ask for more than these data give
    ['needs_more_demonstration', 'needs_more_demonstration']
    """
    if method not in METHODS:
        raise InputError(f"method {method!r} is unknown; use one of {', '.join(METHODS)}")
    if sharing not in SHARING:
        raise InputError(f"sharing {sharing!r} is unknown; use one of {', '.join(SHARING)}")
    if profile and method != "map":
        raise InputError(f"profile is a check of map's Laplace approximation, not of {method}'s")
    if method == "tls":
        return _finish(fit_tls(problem), [])
    layout = make_layout(problem, sharing)
    length_scale = prior_length_scale(problem.task, layout)
    start = initial_flat(layout, starting_estimates(problem), length_scale)
    found, fitness, pairs = search_mode(layout, start, length_scale)
    spec = robust_settings(problem) if sharing == "joint" else None
    if spec is not None and any(m.linear_form is None for m in problem.models):
        raise InputError(
            f"{problem.task.source}: [likelihood]: the robust likelihood and inferred noise "
            "scales need every constraint model's linear form, and a registered model here "
            'has none; set robust = false and noise_scales = "fixed"'
        )
    if spec is not None:
        layout = make_layout(problem, sharing, robust=spec)
        found, fitness, pairs = robust_mode(layout, found, length_scale)
    issues = []  # (status code, warning class, message), in the order they were found
    misfits = misfit_text(fitness, problem.constraints)
    if misfits:
        issues.append(
            (
                "misfit",
                MisfitWarning,
                f"the fit does not explain {'; '.join(misfits)}: a wrong contact label, "
                "noise larger than the task's [noise], or a mode that the search could not "
                "leave; see flags.csv",
            )
        )
    dependent = dependent_text(pairs, problem.constraints)
    if dependent:
        sds = " (the Laplace sds take each such state as one surface)" * (method == "map")
        issues.append(
            (
                "dependent",
                DependentWarning,
                f"at the mode found, {'; '.join(dependent)} are one C-surface at their data, "
                "where the model's distance to a state's intersection fails, and a search "
                "started again could not part them: do not trust those constraints' "
                f"estimates{sds}; check the states' contact labels, or demonstrate them over "
                "more configurations; see flags.csv",
            )
        )
    params = np.array(constraint_params(layout, found.flat))
    flips, rules = orient_all(problem, params)
    params[flips] = flip(params[flips])
    if method == "map":
        if not found.success:
            issues.append(
                (
                    "mode_not_found",
                    ModeNotFoundWarning,
                    f"the posterior mode was not found ({found.message}): the map estimate and "
                    "its Laplace sds are those of the point reached; a constraint along whose "
                    "valley the search crawled is usually one the flags mark, and --method "
                    "nuts does not depend on it",
                )
            )
        cov, sd = laplace_cov(layout, found, pairs, length_scale)
        # The Laplace approximation's 90 % interval: mean ± 1.645 sd (of b, c, d).
        half = (NormalDist().inv_cdf(0.95) * sd).reshape(-1)
        stats = pd.DataFrame(
            {
                "q05": params.reshape(-1) - half,
                "q95": params.reshape(-1) + half,
                "r_hat": np.nan,
                "ess_bulk": np.nan,
                "ess_tail": np.nan,
            }
        )
        widening, widened = None, {}
        if profile:
            widening, widened = _profile_check(problem, layout, found, cov, sd, length_scale)
        draws_ = laplace_draws(layout, found.flat, cov, seed=seed, widening=widening)
        draws_[:, :, flips] = flip(draws_[:, :, flips])
        # e and f are the cosine and sine of an angle: their intervals are the draws',
        # which stay in [-1, 1], not mean ± 1.645 sd. A constraint whose intervals the
        # profile widened takes the widened draws' sds and b, c, d intervals where they
        # are wider than the Laplace ones (1000 draws' own scatter could narrow them).
        for k in (3, 4):
            lo, hi = np.quantile(draws_[0, :, :, k], [0.05, 0.95], axis=0)
            stats.iloc[k::5, 0], stats.iloc[k::5, 1] = lo, hi  # q05, q95
        for m in (problem.constraints.index(name) for name in widened):
            lo, hi = np.quantile(draws_[0, :, m, :3], [0.05, 0.95], axis=0)
            rows = slice(5 * m, 5 * m + 3)
            stats.iloc[rows, 0] = np.minimum(stats.iloc[rows, 0].to_numpy(), lo)
            stats.iloc[rows, 1] = np.maximum(stats.iloc[rows, 1].to_numpy(), hi)
            sd[m] = np.maximum(sd[m], draws_[0, :, m].std(axis=0, ddof=1))
        noise = noise_table(problem, layout, found.flat, cov)
        tree = datatree(
            problem, draws_, None, method="map", sharing=sharing, seed=seed, noise=noise
        )
        if profile:
            tree["posterior"].attrs["profile_widened"] = "; ".join(
                f"{name}: {text}" for name, text in widened.items()
            )
        result = FitResult(
            method="map",
            problem=problem,
            params=params,
            sd=sd,
            orientation=rules,
            stats=stats,
            posterior=tree,
            mode=found,
            sharing=sharing,
            state_fit=fitness,
            dependence=pairs,
            samples=sample_table(problem, layout, found.flat),
            noise=noise,
            widened=widened,
        )
        return _finish(result, issues + _undetermined_issue(result))
    sampled_layout, sampled_mode, given_loose = layout, found, None
    if spec is not None:
        # NUTS samples the features given the nuisance parameters at their mode (the
        # noise scales and weights, which thousands of samples fix), in one block.
        size = layout.size
        sampled_layout = layout.replace(nuisance=np.asarray(found.flat[size:]))
        sampled_mode = found._replace(flat=found.flat[:size], hessian=found.hessian[:size, :size])
        given_loose = ()
    samples = run_nuts(
        sampled_layout,
        sampled_mode,
        length_scale,
        loose=given_loose,
        seed=seed,
        chains=chains,
        draws=draws,
        warmup=warmup,
        max_tree_depth=max_tree_depth,
        chain_method=chain_method,
        progress=progress,
    )
    draws_ = np.array(samples.params)
    draws_[:, :, flips] = flip(draws_[:, :, flips])
    needed = spec is not None or samples.loose_constraints
    # the Laplace approximation's (flat covariance, sds)
    laplace = laplace_cov(layout, found, pairs, length_scale) if needed else None
    noise = None if spec is None else noise_table(problem, layout, found.flat, laplace[0])
    posterior = datatree(
        problem,
        draws_,
        samples.stats,
        method="nuts",
        sharing=sharing,
        seed=seed,
        loose=(samples.loose_features, samples.loose_constraints, samples.main_constraints),
        noise=noise,
    )
    stats = posterior_stats(posterior, problem.constraints)
    result = FitResult(
        method="nuts",
        problem=problem,
        params=draws_.mean(axis=(0, 1)),
        sd=draws_.std(axis=(0, 1), ddof=1),
        orientation=rules,
        stats=stats,
        posterior=posterior,
        mode=found,
        sharing=sharing,
        state_fit=fitness,
        dependence=pairs,
        samples=sample_table(problem, layout, found.flat),
        noise=noise,
    )
    check_sd = result.sd
    if samples.loose_constraints:
        # The loose block's chains do not cover their tube (its R-hats say so), so its
        # NUTS sds understate the width; the check takes the Laplace sds where larger.
        loose = [result.constraints.index(c) for c in samples.loose_constraints]
        check_sd = result.sd.copy()
        check_sd[loose] = np.maximum(check_sd[loose], laplace[1][loose])
    return _finish(
        result, issues + _undetermined_issue(result, check_sd, samples.loose_constraints)
    )


#: The profile check of ``map`` looks at the constraints with a Laplace sd over this
#: many times the task's tolerance: the catalogue's "poor" constraints (a KCR sd over
#: twice the tolerance), where the Laplace approximation was found confidently wrong
#: (docs/calibration.md).
PROFILED_SHARE = 2.0


def _profile_check(problem: Problem, layout, mode, cov, sd, length_scale):
    """The profile of the log posterior (:func:`cspace_bayes.posterior.profile_widening`)
    along each coordinate of the features of every constraint that its Laplace sds
    leave poorly determined (an sd over :data:`PROFILED_SHARE` × the task's tolerance),
    and, per constraint whose interval it widened, what it widened, in words. The
    others are left alone: near the mode their posterior is close to the Laplace
    approximation."""
    task = problem.task
    loose = (sd[:, :3] > PROFILED_SHARE * task.tolerance_length).any(axis=1)
    loose |= np.hypot(sd[:, 3], sd[:, 4]) > PROFILED_SHARE * task.tolerance_angle
    profiled = sorted({j for k in np.flatnonzero(loose) for j in layout.constraint_slots(k)})
    widening = profile_widening(layout, mode, cov, profiled, length_scale)
    changed = set(widening.widened.tolist())
    widened = {}
    for k, name in enumerate(problem.constraints):
        parts = [
            f"{what} {widening.factor(j):.2g}×"
            for what, j in zip(("c", "d", "b", "normal"), layout.constraint_slots(k), strict=True)
            if j in changed
        ]
        if parts:
            widened[name] = (
                "the log posterior's profile is wider than the Laplace approximation, so the "
                f"intervals are the profile's: {', '.join(parts)} the Laplace width"
            )
    return widening, widened


#: A posterior sd of the normal direction above this many radians (a spread of about
#: ±30°, where a normal known to a tolerance would be a few degrees) means the data
#: leave the constraint's normal to the prior; lengths are judged by
#: :data:`~cspace_bayes.diagnostics.PRIOR_SHARE`.
UNDETERMINED_ANGLE = 0.5


def undetermined(result: FitResult, sd: np.ndarray | None = None) -> list[str]:
    """Constraints whose posterior the data barely narrowed: a posterior sd of b, c or d
    above :data:`~cspace_bayes.diagnostics.PRIOR_SHARE` of the prior's, or of the normal
    above :data:`UNDETERMINED_ANGLE` radians.

    ``sd`` (m, 5) replaces ``result.sd`` when given.
    """
    sd = result.sd if sd is None else sd
    if sd is None:
        return []
    scales = result.problem.task.prior_scales(result.constraints)
    lengths = (sd[:, :3] > PRIOR_SHARE * scales).any(axis=1)
    angles = np.hypot(sd[:, 3], sd[:, 4]) > UNDETERMINED_ANGLE
    return [c for c, bad in zip(result.constraints, lengths | angles, strict=True) if bad]


def _undetermined_issue(
    result: FitResult, sd: np.ndarray | None = None, loose: tuple[str, ...] = ()
) -> list[tuple]:
    """The issue of the constraints that :func:`undetermined` finds, judged by ``sd`` if
    given (for nuts, the Laplace sds where larger for the ``loose`` constraints)."""
    sd = result.sd if sd is None else sd
    names = undetermined(result, sd)
    if not names:
        return []
    rows = [result.constraints.index(n) for n in names]
    widest = 1e3 * sd[rows, :3].max()
    prior = 1e3 * result.problem.task.prior_scales(names).max()
    apart = [n for n in names if n in loose]
    note = (
        f"; for {', '.join(apart)}, sampled apart by chains that do not cover the "
        "posterior, the larger of the NUTS and Laplace sds"
        if apart
        else ""
    )
    message = (
        f"the data do not determine {', '.join(names)}: the posterior is wide (sd of b, c, d "
        f"up to {widest:.0f} mm against the prior's {prior:.0f} mm, or the normal's above "
        f"{UNDETERMINED_ANGLE:g} rad{note}); see flags.csv and demonstrate more"
    )
    return [("undetermined", UndeterminedWarning, message)]


def _finish(result: FitResult, issues: list[tuple]) -> FitResult:
    """``result`` with its flags (:func:`~cspace_bayes.diagnostics.check`, run once, here)
    and its :class:`~cspace_bayes.results.FitStatus`; each issue is also warned of."""
    for _, category, message in issues:
        warnings.warn(message, category, stacklevel=3)
    return dataclasses.replace(result, flags=check(result), status=fit_status(issues))
