"""SciPy's ``trust-exact`` on an objective that is not finite everywhere.

The first-order errors-in-variables density is not finite where two surfaces of a
state coincide (their noise covariance is singular), and such points lie close to
the valleys that the mode search and the profile follow. :func:`minimize_finite`
counts a point where the objective, its gradient or its Hessian is not finite as
+inf, so that a step onto it is refused and the trust region shrinks. SciPy builds
its quadratic model at each proposed point before it tests the point, so such a
point is given a finite stand-in gradient and Hessian, which are never used.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import minimize

__all__ = ["minimize_finite"]


def minimize_finite(
    evaluate: Callable, x0, *, max_steps: int, gtol: float
) -> tuple[np.ndarray, float, int]:
    """Minimise with SciPy's ``trust-exact``, refusing points that are not finite.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(x) -> (f, g, h)``: the objective, its gradient and its Hessian at
        ``x``, a float64 vector.
    x0 : array_like
        The start.
    max_steps, gtol : int, float
        ``trust-exact``'s ``maxiter`` and ``gtol``.

    Returns
    -------
    x : ndarray
        The point reached (where SciPy's subproblem fails outright, the best point
        evaluated).
    f : float
        The objective there: +inf where no finite point was found.
    steps : int
        Steps taken (evaluations, where SciPy failed).

    Examples
    --------
    The objective (x − 3)², not defined beyond x = 2: the search ends at the edge of
    where it is finite, without an error.

    >>> import numpy as np
    >>> def evaluate(x):
    ...     f = (x[0] - 3) ** 2 if x[0] <= 2 else np.nan
    ...     return f, np.array([2 * (x[0] - 3)]), np.array([[2.0]])
    >>> x, f, _ = minimize_finite(evaluate, np.zeros(1), max_steps=60, gtol=1e-8)
    >>> bool(1.9 < x[0] <= 2.0), bool(np.isfinite(f))
    (True, True)
    """
    x0 = np.array(x0, dtype=np.float64)
    memory = {}
    best = [np.inf, x0.copy(), 0]  # objective, point, evaluations

    def cached(u):
        key = u.tobytes()
        if key not in memory:
            f, g, h = evaluate(u)
            f, g, h = float(f), np.asarray(g, dtype=np.float64), np.asarray(h, dtype=np.float64)
            if not (np.isfinite(f) and np.isfinite(g).all() and np.isfinite(h).all()):
                f, g, h = np.inf, np.zeros_like(u), np.eye(len(u))
            memory.clear()
            memory[key] = f, g, h
            best[2] += 1
            if f < best[0]:
                best[:2] = f, np.array(u)
        return memory[key]

    try:
        result = minimize(
            lambda u: cached(u)[0],
            x0,
            jac=lambda u: cached(u)[1],
            hess=lambda u: cached(u)[2],
            method="trust-exact",
            options={"gtol": gtol, "maxiter": max_steps},
        )
    except UnboundLocalError:
        # SciPy's trust-exact subproblem (1.18) returns a step it never set when every
        # factorisation of one solve fails (a Hessian of curvatures 1e22 and more, next
        # to two surfaces made one): the run ends at the best point it evaluated.
        f, u, evaluations = best
        return u, float(f), evaluations
    return np.asarray(result.x), float(result.fun), int(result.nit)
