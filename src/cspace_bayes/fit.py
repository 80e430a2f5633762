"""One entry point for every estimator: :func:`fit`."""

from __future__ import annotations

from cspace_bayes.errors import InputError
from cspace_bayes.problem import Problem
from cspace_bayes.results import FitResult
from cspace_bayes.tls import fit_tls

__all__ = ["METHODS", "fit"]

METHODS = ("tls", "map", "nuts")


def fit(
    problem: Problem,
    method: str = "nuts",
    *,
    mode: str = "joint",
    seed: int = 0,
    chains: int = 4,
    draws: int = 1000,
    warmup: int = 1000,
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
    seed, chains, draws, warmup
        Settings of ``nuts``.

    Returns
    -------
    FitResult
    """
    if method not in METHODS:
        raise InputError(f"method {method!r} is unknown; use one of {', '.join(METHODS)}")
    if mode not in ("joint", "independent"):
        raise InputError(f"mode {mode!r} is unknown; use joint or independent")
    if method == "tls":
        return fit_tls(problem)
    raise InputError(f"method {method!r} is not available yet; use --method tls")
