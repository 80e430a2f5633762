"""Per-sample results (``samples.csv``) and the noise scales' posterior (``noise_scales.csv``).

``samples.csv`` has one row per input row, in the file's order: ``demo, t, state``,
``distance`` (the Mahalanobis distance from the sample to its labelled state's
surfaces at the estimate, at the estimated noise; 0 in free space), ``p_outlier``
(the posterior probability that the labelled state's constraints do not explain the
sample, at the mode; a state across the sample's nearest transition that holds them
all and more counts as explaining it; empty without the robust likelihood's
mixture) and ``suggested_state``
(the state across the sample's nearest transition where that explains it best;
otherwise empty).
"""

from __future__ import annotations

from functools import partial
from statistics import NormalDist

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from cspace_bayes.likelihood import (
    Layout,
    constraint_params,
    noise_covariance,
    squared_distances,
    state_residual,
    whiten_logdet,
)
from cspace_bayes.models import COORDINATE_NAMES
from cspace_bayes.problem import Problem
from cspace_bayes.robust import (
    alternative_labels,
    label_explained,
    nuisance_values,
    responsibilities,
)

__all__ = [
    "NOISE_COLUMNS",
    "SAMPLE_COLUMNS",
    "SET_ASIDE_P",
    "noise_table",
    "sample_table",
    "set_aside_samples",
]

#: A sample whose ``p_outlier`` is at least this is one the model does not explain by its
#: label (more likely than not): the flags name it, the report marks it and denoise
#: passes it through as ``suspect``.
SET_ASIDE_P = 0.5
SAMPLE_COLUMNS = ("demo", "t", "state", "distance", "p_outlier", "suggested_state")
NOISE_COLUMNS = ("coordinate", "stated_sd", "inferred", "scale", "sd", "q05", "q95")


def sample_table(problem: Problem, layout: Layout, x) -> pd.DataFrame:
    """The ``samples.csv`` table of the fit at ``x`` (``layout`` the fit's own)."""
    demos = problem.demos
    n = len(demos)
    order = np.concatenate([s.samples for s in problem.states]) if problem.states else []
    order = np.asarray(order, dtype=np.int64)
    distance = np.zeros(n)
    p_outlier = np.full(n, np.nan)
    suggested = np.full(n, "", dtype=object)
    noise_var = np.asarray(layout.noise_var)
    if layout.robust is not None:
        log_scale, _ = nuisance_values(layout, jnp.asarray(x))
        noise_var = noise_var * np.exp(2 * np.asarray(log_scale))
    if layout.robust is not None and layout.robust.mixture:
        p, d2 = responsibilities(layout, x)
        p_outlier[:] = 0.0  # free space explains any sample
        p_outlier[order] = 1.0 - label_explained(layout, p)
        across = alternative_labels(demos.demo, demos.state)[order]
        best = (p[:, 1] > p[:, 0]) & (p[:, 1] >= p[:, 2])
        suggested[order[best]] = across[best]
    elif [(g.label, g.constraints) for g in layout.groups] == [
        (s.label, s.constraints) for s in problem.states
    ]:  # one group per state, in order: the likelihood's own (compiled) pass
        d2 = np.concatenate(squared_distances(layout, x)) if order.size else np.zeros(0)
    else:  # independent sharing: its groups are the constraints' data sets
        params = np.asarray(constraint_params(layout, jnp.asarray(x)))
        d2 = _squared_distances(problem, params, noise_var)
    distance[order] = np.sqrt(np.maximum(d2, 0.0))
    frame = pd.DataFrame(
        {
            "demo": demos.demo,
            "t": demos.t,
            "state": demos.state,
            "distance": distance,
            "p_outlier": p_outlier,
            "suggested_state": suggested,
        },
        index=demos.frame.index,
    )
    return frame.sort_index().reset_index(drop=True)  # the file's row order


def _squared_distances(problem: Problem, params: np.ndarray, noise_var) -> np.ndarray:
    """Each contact sample's squared Mahalanobis distance to its state's surfaces with the
    constraints' ``params`` (m, 5), in the order of ``problem.states``' samples (whatever
    the features' sharing made of the parameters)."""
    out = []
    for state in problem.states:
        phis = tuple(problem.models[c].phi for c in state.constraints)
        d2 = _state_squared_distances(
            phis,
            jnp.asarray(params[list(state.constraints)]),
            jnp.asarray(problem.q[state.samples]),
            jnp.asarray(noise_var),
        )
        out.append(np.asarray(d2))
    return np.concatenate(out) if out else np.zeros(0)


@partial(jax.jit, static_argnums=0)
def _state_squared_distances(phis, params, q, noise_var):
    """One state's samples' squared distances (one compiled function per kind of state)."""
    residual = state_residual(phis, list(params))
    r = jax.vmap(residual)(q).T
    g = jnp.moveaxis(jax.vmap(jax.jacfwd(residual))(q), 0, -1)
    e, _ = whiten_logdet(r, noise_covariance(g, noise_var))
    return jnp.sum(e**2, axis=1)


def noise_table(problem: Problem, layout: Layout, flat, cov) -> pd.DataFrame | None:
    """The ``noise_scales.csv`` table: each coordinate's stated sd and its scale's mode
    and Laplace sd and 90 % interval (of the log scale, mapped back), or ``None``
    without inferred scales."""
    spec = layout.robust
    if spec is None or not any(spec.scales):
        return None
    log_scale = np.asarray(nuisance_values(layout, jnp.asarray(flat))[0])
    sd = np.zeros(4)
    where = layout.size + np.arange(sum(spec.scales))
    sd[np.flatnonzero(spec.scales)] = np.sqrt(np.diag(np.asarray(cov))[where])
    z = NormalDist().inv_cdf(0.95)
    stated = problem.task.noise_sd.copy()
    stated[2] /= problem.task.angle_factor  # in the task file's unit
    return pd.DataFrame(
        {
            "coordinate": list(COORDINATE_NAMES),
            "stated_sd": stated,
            "inferred": list(spec.scales),
            "scale": np.exp(log_scale),
            "sd": np.exp(log_scale) * sd,  # of the scale, to first order
            "q05": np.exp(log_scale - z * sd),
            "q95": np.exp(log_scale + z * sd),
        }
    )


def set_aside_samples(demos, samples: pd.DataFrame) -> np.ndarray:
    """Which of ``demos``' samples a robust fit's ``samples.csv`` table sets aside (a
    ``p_outlier`` of at least :data:`SET_ASIDE_P`), matched by ``demo`` and ``t``; a
    sample it lacks is not."""
    kept = samples[samples.p_outlier >= SET_ASIDE_P]
    keys = set(zip(kept.demo.astype(str), kept.t.astype(float), strict=True))
    return np.array([(d, t) in keys for d, t in zip(demos.demo, demos.t, strict=True)])
