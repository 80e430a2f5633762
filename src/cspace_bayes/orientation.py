r"""The sign convention of the normal: which of ``(b, e, f)`` and ``(-b, -e, -f)`` to report.

Both describe the same C-surface. The reported one is the *outward* normal:
:math:`\phi > 0` on the side the contact was approached from, judged on the
samples recorded just before the constraint became active. Where those samples
cannot tell (none exist, or their mean :math:`\phi` is within two standard
errors of zero), the normal angle :math:`\operatorname{atan2}(f, e)` is taken in
:math:`(-\pi/2, \pi/2]`.
"""

from __future__ import annotations

import numpy as np

from cspace_bayes.models import ConstraintModel
from cspace_bayes.rows import gradient_in_q, map_rows

__all__ = ["APPROACH_WINDOW", "approach_samples", "flip", "orient", "orient_all"]

#: Samples before each activation that count as "just before": 0.1 s at the paper's 120 Hz.
APPROACH_WINDOW = 12

#: How many standard errors the mean approach phi must clear to decide the sign.
APPROACH_Z = 2.0


def flip(params: np.ndarray) -> np.ndarray:
    """The same surface with the other normal: ``(b, c, d, e, f) -> (-b, c, d, -e, -f)``."""
    params = np.array(params, dtype=np.float64)
    params[..., [0, 3, 4]] *= -1.0
    return params


def approach_samples(holds: np.ndarray, demo: np.ndarray) -> np.ndarray:
    """Indices of the samples recorded just before a constraint became active.

    Parameters
    ----------
    holds : numpy.ndarray of bool, shape (n,)
        Whether each sample's state holds the constraint (samples in time order
        within each demonstration).
    demo : numpy.ndarray, shape (n,)
        The demonstration of each sample.

    Returns
    -------
    numpy.ndarray of int
        For every activation, up to :data:`APPROACH_WINDOW` contiguous preceding
        samples of the same demonstration that do not hold the constraint.
    """
    same_demo = np.r_[False, demo[1:] == demo[:-1]]
    starts = np.flatnonzero(holds & ~np.r_[False, holds[:-1]])
    out = []
    for i in starts:
        j = i
        while j > 0 and same_demo[j] and not holds[j - 1] and i - j < APPROACH_WINDOW:
            j -= 1
        out.extend(range(j, i))
    return np.array(out, dtype=np.int64)


def _angle_rule(params):
    e, f = params[3], params[4]
    return e > 0 or (e == 0 and f > 0)


def orient(
    params: np.ndarray, model: ConstraintModel, q_approach: np.ndarray, noise_sd: np.ndarray
) -> tuple[np.ndarray, str]:
    """Return ``params`` with the reported sign of ``(b, e, f)``, and the rule that decided it.

    Parameters
    ----------
    params : numpy.ndarray, shape (5,)
    model : ConstraintModel
    q_approach : numpy.ndarray, shape (k, 4)
        Configurations recorded just before the constraint became active.
    noise_sd : numpy.ndarray, shape (4,)

    Returns
    -------
    params : numpy.ndarray, shape (5,)
    rule : {"approach", "angle"}
    """
    params = np.asarray(params, dtype=np.float64)
    if len(q_approach):
        phi = map_rows(model.phi, q_approach, params)
        grad = map_rows(gradient_in_q(model.phi), q_approach, params)
        se = np.sqrt(np.mean(np.sum((grad * noise_sd) ** 2, axis=1)) / len(phi))
        if abs(phi.mean()) > APPROACH_Z * se:
            return (params if phi.mean() > 0 else flip(params)), "approach"
    return (params if _angle_rule(params) else flip(params)), "angle"


def orient_all(problem, params: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
    """Which constraints of ``problem`` to flip so that ``params`` (m, 5) follow the convention.

    Returns
    -------
    flips : numpy.ndarray of bool, shape (m,)
    rules : tuple of str
        The rule that decided each ("approach" or "angle").
    """
    flips, rules = np.zeros(len(problem.constraints), dtype=bool), []
    demo = problem.demos.demo
    for m, model in enumerate(problem.models):
        holds = np.zeros(len(problem.q), dtype=bool)
        holds[problem.data_set(m)] = True
        approach = approach_samples(holds, demo)
        oriented, rule = orient(params[m], model, problem.q[approach], problem.noise_sd)
        flips[m] = not np.allclose(oriented, params[m])
        rules.append(rule)
    return flips, tuple(rules)
