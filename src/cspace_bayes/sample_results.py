"""Per-sample results (``samples.csv``) and the noise scales' posterior (``noise_scales.csv``).

``samples.csv`` has one row per input row, in the file's order: ``demo, t, state``,
``distance`` (the Mahalanobis distance from the sample to its labelled state's
surfaces at the estimate, at the estimated noise; 0 in free space), ``p_outlier``
(the posterior probability that the labelled state does not explain the sample, at
the mode; empty without the robust likelihood's mixture) and ``suggested_state``
(the state across the sample's nearest transition where that explains it best;
otherwise empty).
"""

from __future__ import annotations

from statistics import NormalDist

import jax.numpy as jnp
import numpy as np
import pandas as pd

from cspace_bayes.likelihood import Layout, squared_distances
from cspace_bayes.models import COORDINATE_NAMES
from cspace_bayes.problem import Problem
from cspace_bayes.robust import (
    alternative_labels,
    nuisance_values,
    responsibilities,
)

__all__ = ["NOISE_COLUMNS", "SAMPLE_COLUMNS", "noise_table", "sample_table"]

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
    if layout.robust is not None:
        log_scale, _ = nuisance_values(layout, jnp.asarray(x))
        if layout.robust.mixture:
            p, d2 = responsibilities(layout, x)
            p_outlier[:] = 0.0  # free space explains any sample
            p_outlier[order] = 1.0 - p[:, 0]
            across = alternative_labels(demos.demo, demos.state)[order]
            best = (p[:, 1] > p[:, 0]) & (p[:, 1] >= p[:, 2])
            suggested[order[best]] = across[best]
        else:
            plain = layout.replace(robust=None, robust_samples=None, nuisance=None)
            scaled = np.asarray(layout.noise_var) * np.exp(2 * np.asarray(log_scale))
            d2 = np.concatenate(squared_distances(plain.replace(noise_var=scaled), x))
    else:
        d2 = np.concatenate(squared_distances(layout, x)) if len(order) else np.zeros(0)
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
