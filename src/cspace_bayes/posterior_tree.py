"""A fit's draws as an ArviZ DataTree (``posterior.nc``), and ArviZ's summary of them."""

from __future__ import annotations

import numpy as np
import pandas as pd

from cspace_bayes.models import PARAMETER_NAMES
from cspace_bayes.problem import Problem

__all__ = ["angle_draws", "angle_stats", "datatree", "posterior_stats", "prior_attrs"]


#: The priors, as the posterior's ``prior`` attribute states them (docs/model.md).
PRIOR = (
    "c, d ~ N(0, L^2) per vertex and b ~ N(0, L^2) per edge, centred on each part's frame "
    "origin, with L = {L:g} m{parts}; the normal's angle atan2(f, e) uniform on the circle"
)


def prior_attrs(task) -> dict:
    """The attributes that state the priors: ``prior`` (:data:`PRIOR`), ``length_scale``
    and any part's own ``<part>_length_scale``.

    >>> from cspace_bayes.simulate import floor_wall_task
    >>> prior_attrs(floor_wall_task())["prior"][:60]
    'c, d ~ N(0, L^2) per vertex and b ~ N(0, L^2) per edge, cent'
    """
    own = [f"{value:g} m for the {part}'s features" for part, value in task.part_length_scales]
    parts = f" ({', '.join(own)})" if own else ""
    return {
        "prior": PRIOR.format(L=task.length_scale, parts=parts),
        "length_scale": float(task.length_scale),
        **{f"{part}_length_scale": float(value) for part, value in task.part_length_scales},
    }


def datatree(
    problem: Problem,
    draws,
    stats,
    *,
    method: str,
    sharing: str,
    seed: int,
    loose=((), (), None),
    noise: pd.DataFrame | None = None,
):
    """The ArviZ DataTree of ``posterior.nc``: ``b c d e f``, dims (chain, draw, constraint).

    For ``map`` the "posterior" holds draws of the Laplace approximation (one
    chain, no sampler statistics), so that every fit with an uncertainty leaves
    draws for :mod:`cspace_bayes.denoise`. For ``nuts`` the posterior's attributes
    ``loose_features`` and ``loose_constraints`` name, comma-separated, the features
    sampled in a block of their own and the constraints that use them (empty when
    none; :mod:`cspace_bayes.sampling`), whose sampler statistics are the
    ``loose_*`` variables of ``sample_stats``, and ``main_constraints`` the
    constraints that move with a feature of the main block (all of them without a
    loose block; ``None`` for ``loose[2]`` means all). The attributes ``prior``,
    ``length_scale`` and any ``<part>_length_scale`` state the priors (:func:`prior_attrs`).

    With ``noise`` (the ``noise_scales.csv`` table of a fit with inferred noise
    scales, :func:`~cspace_bayes.sample_results.noise_table`), the group
    ``noise_scales`` holds its columns over the dimension ``coordinate``
    (``y, z, theta, delta``): the stated sd, whether the scale was inferred, and the
    scale's mode, Laplace sd and 90 % interval.
    """
    import arviz as az
    import xarray as xr

    names = list(problem.constraints)
    specs = [problem.task.constraints[n] for n in names]
    groups = {"posterior": {p: draws[..., k] for k, p in enumerate(PARAMETER_NAMES)}}
    if stats is not None:
        groups["sample_stats"] = stats
    tree = az.from_dict(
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
                "sharing": sharing,
                "seed": seed,
                "task": problem.task.name,
                **prior_attrs(problem.task),
                **(
                    {
                        "loose_features": ", ".join(loose[0]),
                        "loose_constraints": ", ".join(loose[1]),
                        "main_constraints": ", ".join(names if loose[2] is None else loose[2]),
                    }
                    if method == "nuts"
                    else {}
                ),
            }
        },
    )
    if noise is not None:
        scales = xr.Dataset.from_dataframe(noise.set_index("coordinate"))
        scales.attrs["description"] = (
            "each coordinate's noise scale (the true noise sd over the task file's "
            "stated_sd): its mode, Laplace sd and 90 % interval (of the log scale, "
            "mapped back); where inferred is false the scale is held at 1"
        )
        tree["noise_scales"] = scales
    return tree


def posterior_stats(posterior, constraints) -> pd.DataFrame:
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


def angle_draws(posterior, constraint: str, centre: float) -> np.ndarray:
    r"""The draws (chain, draw) of one constraint's normal angle
    :math:`\alpha = \operatorname{atan2}(f, e)`, in radians, unwrapped around
    ``centre``: each in :math:`(\text{centre} - \pi, \text{centre} + \pi]`."""
    post = posterior["posterior"]
    e = post["e"].sel(constraint=constraint).to_numpy()
    f = post["f"].sel(constraint=constraint).to_numpy()
    turn = np.remainder(np.arctan2(f, e) - centre + np.pi, 2 * np.pi) - np.pi
    return centre + turn


def angle_stats(posterior, params, constraints) -> pd.DataFrame:
    r"""mean, sd, q05, q95, r_hat, ess_bulk, ess_tail of each constraint's normal angle
    :math:`\alpha = \operatorname{atan2}(f, e)` (radians), one row per constraint.

    ``mean`` is the angle of the estimate's normal (``params`` (m, 5)); the rest come
    from the draws unwrapped around it (:func:`angle_draws`), so that the interval is
    taken on the circle: it holds the estimate, and a normal near ±π does not give an
    interval of 2π. R-hat and the ESS are ArviZ's, as for the other parameters, and
    need two or more chains (NaN otherwise); with no ``posterior`` only the mean is
    given.
    """
    import arviz as az

    columns = ["mean", "sd", "q05", "q95", "r_hat", "ess_bulk", "ess_tail"]
    centres = np.arctan2(params[:, 4], params[:, 3]).astype(float)
    table = pd.DataFrame(np.nan, index=range(len(constraints)), columns=columns)
    table["mean"] = centres
    if posterior is None or not len(constraints):
        return table
    alpha = np.stack(
        [angle_draws(posterior, name, c) for name, c in zip(constraints, centres, strict=True)],
        axis=-1,
    )  # (chain, draw, constraint)
    flat = alpha.reshape(-1, len(constraints))
    table["sd"] = flat.std(axis=0, ddof=1)
    table["q05"], table["q95"] = np.quantile(flat, [0.05, 0.95], axis=0)
    if alpha.shape[0] > 1:
        stats = az.summary(
            az.from_dict(
                {"posterior": {"angle": alpha}},
                dims={"angle": ["constraint"]},
                coords={"constraint": list(constraints)},
            ),
            kind="diagnostics",
            round_to="none",
        )
        for column in ("r_hat", "ess_bulk", "ess_tail"):
            table[column] = stats[column].to_numpy(dtype=float)
    return table
