"""One entry point for every estimator: :func:`fit`.

The pipeline of ``map`` and ``nuts``: a noise-aware algebraic start for each
constraint (:mod:`cspace_bayes.fns`, or TLS-free zeros for a model without a
linear form), the posterior mode (:func:`cspace_bayes.posterior.find_mode`),
then either the Laplace standard deviations (``map``) or NUTS from the mode
(``nuts``). Reported normals point to the approach side
(:mod:`cspace_bayes.orientation`).
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from statistics import NormalDist

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from cspace_bayes.dependence import Dependence, dependence, dependent_text, weaker_features
from cspace_bayes.diagnostics import PRIOR_SHARE, check
from cspace_bayes.errors import (
    DependentWarning,
    InputError,
    MisfitWarning,
    ModeNotFoundWarning,
    UndeterminedWarning,
)
from cspace_bayes.fns import fns_params
from cspace_bayes.likelihood import Layout, constraint_params
from cspace_bayes.misfit import (
    MISFIT_P,
    StateFit,
    misfit_text,
    private_features,
    state_fit,
    unexplained,
)
from cspace_bayes.models import PARAMETER_NAMES
from cspace_bayes.orientation import flip, orient_all
from cspace_bayes.posterior import (
    Mode,
    find_mode,
    initial_flat,
    laplace_cov,
    log_posterior,
)
from cspace_bayes.problem import Problem, make_layout
from cspace_bayes.results import FitResult, fit_status
from cspace_bayes.sampling import run_nuts
from cspace_bayes.tls import fit_tls

__all__ = ["METHODS", "MODES", "fit", "search_mode", "starting_estimates", "undetermined"]

METHODS = ("tls", "map", "nuts")
MODES = ("joint", "independent")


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


#: The grids over which :func:`search_mode` restarts a misfit feature: lengths over
#: ±2 prior scales in steps of a tenth, normal angles every 5°.
RESTART_LENGTHS = np.linspace(-2.0, 2.0, 41)
RESTART_ANGLES = np.radians(np.arange(-180, 180, 5))


@functools.partial(jax.jit, static_argnums=2)
def _objectives(candidates, layout: Layout, length_scale: float):
    """The negative log posterior of each row of ``candidates``, 64 rows at a time."""
    return jax.lax.map(lambda x: -log_posterior(layout, x, length_scale), candidates, batch_size=64)


def _grid_restart(layout: Layout, flat, vertices, edges, length_scale: float) -> np.ndarray:
    """``flat`` with each listed vertex's (c, d), then each edge's (b, α), moved to the
    best point of a grid (the rest held): see :data:`RESTART_LENGTHS`."""
    x = np.array(flat, dtype=np.float64)
    nv = len(layout.vertices)
    lengths = RESTART_LENGTHS * length_scale
    slots = [(2 * v, np.meshgrid(lengths, lengths, indexing="ij")) for v in vertices]
    slots += [(2 * nv + 2 * e, np.meshgrid(lengths, RESTART_ANGLES, indexing="ij")) for e in edges]
    for first, (u, w) in slots:
        candidates = np.tile(x, (u.size, 1))
        candidates[:, first], candidates[:, first + 1] = u.ravel(), w.ravel()
        values = np.array(_objectives(jnp.asarray(candidates), layout, length_scale))
        values[~np.isfinite(values)] = np.inf
        x[first : first + 2] = candidates[np.argmin(values), first : first + 2]
    return x


def search_mode(layout: Layout, start, length_scale: float) -> tuple[Mode, StateFit, Dependence]:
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

    This catches a local mode left by a start far off: on seed 23 of the simulated
    spindle FNS put j-3's vertex 3 m away and the mode found had it 12 m away, states
    66 and 61 misfit (log posterior −6 671); the grid put it at (0.4, 0.0) m and the
    search from there reached the mode that a start at the truth leads to (−4 605),
    where the one from the prior's centre reached another local mode (−10 887). On
    seed 88 it was the other way round (the grid's −4 802 against the centre's −4 799,
    the truth's), since the poorly determined constraints' valleys hold local modes of
    their own. (A restart from the mode found, with only the misfit features moved,
    keeps the compromise that they have pulled their neighbours into.) On seeds 12
    and 16 the first search stopped with c-15 and d-16 one surface; the grid's
    restart of vertex c and edge 15 reached the mode that the truth leads to (−4 710.3
    and −4 557.6), the centre's worse ones (−9 814, −39 406).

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


def fit(
    problem: Problem,
    method: str = "nuts",
    *,
    mode: str = "joint",
    seed: int = 0,
    chains: int = 4,
    draws: int = 1000,
    warmup: int = 1000,
    max_tree_depth: int = 10,
    chain_method: str = "parallel",
    progress: bool = False,
) -> FitResult:
    """Estimate every constraint of ``problem``.

    Parameters
    ----------
    problem : Problem
    method : {"tls", "map", "nuts"}
        ``tls`` is the paper's total least squares (each constraint on its own
        data set, whatever ``mode`` says); ``map`` the posterior mode with
        Laplace standard deviations; ``nuts`` the full posterior.
    mode : {"joint", "independent"}
        ``joint`` shares features between constraints and uses every state's
        constraints together; ``independent`` fits each constraint on its own
        data set, as the paper does.
    seed, chains, draws, warmup, max_tree_depth, chain_method
        Settings of ``nuts`` (see :func:`cspace_bayes.sampling.run_nuts`); ``seed``
        makes a run repeatable.
    progress : bool
        Show a progress bar while sampling (numpyro's, or with a block of loose
        features :mod:`cspace_bayes.sampling`'s own).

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
    if mode not in MODES:
        raise InputError(f"mode {mode!r} is unknown; use one of {', '.join(MODES)}")
    if method == "tls":
        return _finish(fit_tls(problem), [])
    length_scale = problem.task.length_scale
    layout = make_layout(problem, mode)
    start = initial_flat(layout, starting_estimates(problem), length_scale)
    found, fitness, pairs = search_mode(layout, start, length_scale)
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
        issues.append(
            (
                "dependent",
                DependentWarning,
                f"at the mode found, {'; '.join(dependent)} are one C-surface at their data, "
                "where the model's distance to a state's intersection fails, and a search "
                "started again could not part them: do not trust those constraints' "
                "estimates; check the states' contact labels, or demonstrate them over more "
                "configurations; see flags.csv",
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
        cov, sd = laplace_cov(layout, found)
        # The Laplace approximation's 90 % interval: mean ± 1.645 sd.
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
        draws_ = laplace_draws(layout, found.flat, cov, seed=seed)
        draws_[:, :, flips] = flip(draws_[:, :, flips])
        result = FitResult(
            method="map",
            problem=problem,
            params=params,
            sd=sd,
            orientation=rules,
            stats=stats,
            posterior=_datatree(problem, draws_, None, method="map", mode=mode, seed=seed),
            mode=found,
            layout_mode=mode,
            state_fit=fitness,
            dependence=pairs,
        )
        return _finish(result, issues + _undetermined_issue(result))
    samples = run_nuts(
        layout,
        found,
        length_scale,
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
    posterior = _datatree(
        problem,
        draws_,
        samples.stats,
        method="nuts",
        mode=mode,
        seed=seed,
        loose=(samples.loose_features, samples.loose_constraints),
    )
    stats = _posterior_stats(posterior, problem.constraints)
    result = FitResult(
        method="nuts",
        problem=problem,
        params=draws_.mean(axis=(0, 1)),
        sd=draws_.std(axis=(0, 1), ddof=1),
        orientation=rules,
        stats=stats,
        posterior=posterior,
        mode=found,
        layout_mode=mode,
        state_fit=fitness,
        dependence=pairs,
    )
    check_sd = result.sd
    if samples.loose_constraints:
        # The loose block's chains do not cover their tube (its R-hats say so), so its
        # NUTS sds understate the width; the check takes the Laplace sds where larger.
        loose = [result.constraints.index(c) for c in samples.loose_constraints]
        check_sd = result.sd.copy()
        check_sd[loose] = np.maximum(check_sd[loose], laplace_cov(layout, found)[1][loose])
    return _finish(
        result, issues + _undetermined_issue(result, check_sd, samples.loose_constraints)
    )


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
    length = result.problem.task.length_scale
    lengths = sd[:, :3].max(axis=1) > PRIOR_SHARE * length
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
    widest = 1e3 * sd[[result.constraints.index(n) for n in names], :3].max()
    prior = 1e3 * result.problem.task.length_scale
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


#: Draws of the Laplace approximation that ``map`` stores as its posterior.
LAPLACE_DRAWS = 1000


def laplace_draws(layout, flat, cov, *, seed: int, n: int = LAPLACE_DRAWS) -> np.ndarray:
    """Draws (1, n, m, 5) of every constraint's parameters from N(mode, Laplace covariance)."""
    rng = np.random.default_rng(seed)
    flats = rng.multivariate_normal(flat, cov, size=n, method="eigh")
    params = jax.vmap(lambda x: constraint_params(layout, x))(jnp.asarray(flats))
    return np.array(params)[None]


def _datatree(problem: Problem, draws, stats, *, method: str, mode: str, seed: int, loose=((), ())):
    """The ArviZ DataTree of ``posterior.nc``: ``b c d e f``, dims (chain, draw, constraint).

    For ``map`` the "posterior" holds draws of the Laplace approximation (one
    chain, no sampler statistics), so that every fit with an uncertainty leaves
    draws for :mod:`cspace_bayes.denoise`. For ``nuts`` the posterior's attributes
    ``loose_features`` and ``loose_constraints`` name, comma-separated, the features
    sampled in a block of their own and the constraints that use them (empty when
    none; :mod:`cspace_bayes.sampling`), whose sampler statistics are the
    ``loose_*`` variables of ``sample_stats``.
    """
    import arviz as az

    names = list(problem.constraints)
    specs = [problem.task.constraints[n] for n in names]
    groups = {"posterior": {p: draws[..., k] for k, p in enumerate(PARAMETER_NAMES)}}
    if stats is not None:
        groups["sample_stats"] = stats
    return az.from_dict(
        {
            **groups,
            "constant_data": {
                "model": np.array([c.model.name for c in specs]),
                "vertex": np.array([c.vertex.name for c in specs]),
                "edge": np.array([c.edge.name for c in specs]),
                "vertex_part": np.array([c.vertex.part for c in specs]),
                "edge_part": np.array([c.edge.part for c in specs]),
            },
        },
        dims={
            **{p: ["constraint"] for p in PARAMETER_NAMES},
            **{k: ["constraint"] for k in ("model", "vertex", "edge", "vertex_part", "edge_part")},
        },
        coords={"constraint": names},
        attrs={
            "posterior": {
                "method": method,
                "approximation": "laplace" if method == "map" else "none",
                "mode": mode,
                "seed": seed,
                "task": problem.task.name,
                **(
                    {
                        "loose_features": ", ".join(loose[0]),
                        "loose_constraints": ", ".join(loose[1]),
                    }
                    if method == "nuts"
                    else {}
                ),
            }
        },
    )


def _posterior_stats(posterior, constraints) -> pd.DataFrame:
    """q05, q95, r_hat, ess_bulk, ess_tail per (constraint, parameter), from ArviZ."""
    import arviz as az

    table = az.summary(posterior, ci_prob=0.9, ci_kind="eti", round_to="none")
    rows = [f"{p}[{c}]" for c in constraints for p in PARAMETER_NAMES]
    table = table.loc[rows]
    return pd.DataFrame(
        {
            "q05": table["eti90_lb"].to_numpy(dtype=float),
            "q95": table["eti90_ub"].to_numpy(dtype=float),
            "r_hat": table["r_hat"].to_numpy(dtype=float),
            "ess_bulk": table["ess_bulk"].to_numpy(dtype=float),
            "ess_tail": table["ess_tail"].to_numpy(dtype=float),
        }
    )
