r"""The paper's baseline: total least squares on the linear form (paper eq. 5–7).

For each constraint, the rows :math:`\xi(q_i)` of its data set form
:math:`X` (eq. 6), and :math:`\beta` minimises

.. math::

    \mathrm{SSE}(\beta) = \frac{\lVert X\beta \rVert^2}{\lVert\beta\rVert^2},

the sum of squared orthogonal distances of the rows to the hyperplane (eq. 7):
:math:`\beta` is the right singular vector of :math:`X` with the smallest
singular value. Every column, the constant one included, is treated as noisy
with equal variance, exactly as the paper does; this is the baseline, kept
faithful even where it is poor. ``(b, c, d, e, f)`` are read back from
:math:`\beta`, the normal made unit and oriented to the approach side
(:mod:`cspace_bayes.orientation`).
"""

from __future__ import annotations

import numpy as np

from cspace_bayes.errors import InputError
from cspace_bayes.orientation import flip, orient_all
from cspace_bayes.problem import Problem
from cspace_bayes.results import FitResult
from cspace_bayes.rows import map_rows

__all__ = ["fit_tls", "tls_params"]


def tls_params(model, q: np.ndarray) -> np.ndarray:
    """TLS estimate of one constraint's ``(b, c, d, e, f)`` from its samples ``q`` (n, 4).

    The sign of ``(b, e, f)`` is as the SVD gives it; see
    :func:`cspace_bayes.orientation.orient`.
    """
    X = map_rows(model.linear_form.xi, q)
    _, _, vt = np.linalg.svd(X, full_matrices=False)
    return model.linear_form.params_from_beta(vt[-1])


def fit_tls(problem: Problem) -> FitResult:
    """Fit every constraint of ``problem`` on its own data set by the paper's TLS.

    Returns
    -------
    FitResult
        ``method="tls"``, point estimates only (no sd).

    Raises
    ------
    InputError
        When a constraint's model has no linear form.
    """
    params = np.empty((len(problem.constraints), 5))
    for m, (name, model) in enumerate(zip(problem.constraints, problem.models, strict=True)):
        if model.linear_form is None:
            raise InputError(
                f"{problem.task.source}: constraint {name!r} uses model {model.name!r}, which has "
                "no linear form, so --method tls cannot fit it; use --method map or nuts"
            )
        params[m] = tls_params(model, problem.q[problem.data_set(m)])
    flips, rules = orient_all(problem, params)
    params[flips] = flip(params[flips])
    return FitResult(method="tls", problem=problem, params=params, orientation=rules)
