"""A fit's draws as an ArviZ DataTree (``posterior.nc``), and ArviZ's summary of them."""

from __future__ import annotations

import numpy as np
import pandas as pd

from cspace_bayes.models import PARAMETER_NAMES
from cspace_bayes.problem import Problem

__all__ = ["datatree", "posterior_stats"]


def datatree(
    problem: Problem, draws, stats, *, method: str, sharing: str, seed: int, loose=((), ())
):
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
                "sharing": sharing,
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
