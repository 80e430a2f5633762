r"""The profile of the log posterior along one coordinate, and the Laplace intervals
that it widens where the posterior is wider than the Laplace approximation.

The profile of coordinate :math:`x_j` is the log posterior maximised over every other
coordinate with :math:`x_j` held,

.. math::

    \Delta(v) = \log p(\hat x) - \max_{x:\,x_j = v} \log p(x),

and its 90 % interval :math:`\{v : \Delta(v) < \tfrac12 \chi^2_{1,\,0.9}\}` (1.353:
Wilks's). For a Gaussian posterior it is the Laplace interval, :math:`\hat x_j \pm
1.645\,\sigma_j`. Where the data leave a valley that curves, a plateau or a
direction that the prior alone bounds, the profile falls much more slowly than the
curvature at the mode says (on the catalogue's training scenes a normal that the
data leave free had a Laplace sd of 0.16 rad and a profile flat over the whole
circle): :func:`laplace_widening` finds where the profile crosses its level on each
side and how much wider that is than the Laplace interval, never narrower.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from scipy.stats import chi2

from cspace_bayes.trust import minimize_finite

__all__ = ["MIN_WIDENING", "PROFILE_LEVEL", "Widening", "laplace_widening", "profile_drop"]

#: Half the chi-squared(1) 90 % quantile: where the profile's 90 % interval ends.
PROFILE_LEVEL = 0.5 * float(chi2.ppf(0.9, 1))

#: The z of the Laplace approximation's 90 % interval.
_Z90 = 1.6448536269514722

#: Wider than the Laplace interval by less than this factor, a side is left as it is:
#: the profile points are searched to about a hundredth in log density, and a few per
#: cent is within what the Laplace approximation is expected to get right.
MIN_WIDENING = 1.1

#: Steps of the constrained search at each profile point, and halvings of a bracket
#: (the bound to an eighth of the last doubling, 6 % of it at most).
_STEPS = 30
_BISECTIONS = 3


class Widening(NamedTuple):
    """Per flat coordinate, the factors by which the profile widens the Laplace interval
    below and above the mode (1 where it does not), and the profile's bounds (NaN where
    unchanged; an angle that the profile leaves open over the circle has ±π)."""

    low: np.ndarray
    high: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @property
    def widened(self) -> np.ndarray:
        """The coordinates whose interval the profile widened."""
        return np.flatnonzero((self.low > 1) | (self.high > 1))

    def factor(self, j: int) -> float:
        """The larger of coordinate ``j``'s two factors."""
        return float(max(self.low[j], self.high[j]))


def profile_drop(objective, grad_hess, mode_flat, j: int, value: float, warm=None, base=None):
    r"""The profile's drop :math:`\Delta` at :math:`x_j` = ``value``, and the point.

    ``objective`` and ``grad_hess`` are those of the negative log posterior (a value, and
    the gradient and Hessian, of the whole flat vector); the other coordinates start
    from ``warm`` (default the mode) and follow SciPy's ``trust-exact`` for at most
    30 steps, refusing points where the objective or its derivatives are not finite
    (:func:`cspace_bayes.trust.minimize_finite`; two surfaces of a state can be one
    there). A search that ends short gives a drop too large, and a start where the
    objective is not finite an infinite one, so the interval that follows is, if
    anything, too narrow, never wider than the data allow. ``base`` is the objective
    at the mode, where the caller has it already.
    """
    x0 = np.array(mode_flat if warm is None else warm, dtype=np.float64)
    x0[j] = value
    rest = np.delete(np.arange(x0.size), j)

    def full(u):
        x = x0.copy()
        x[rest] = u
        return jnp.asarray(x)

    def evaluate(u):
        x = full(u)
        g, h = (np.asarray(a) for a in grad_hess(x))
        return float(objective(x)), g[rest], h[np.ix_(rest, rest)]

    u, f, _ = minimize_finite(evaluate, x0[rest], max_steps=_STEPS, gtol=1e-6)
    point = np.asarray(full(u))
    if base is None:
        base = float(objective(jnp.asarray(mode_flat)))
    return f - base, point


def laplace_widening(objective, grad_hess, mode_flat, cov, coordinates, limits) -> Widening:
    """Where the profile of a coordinate is wider than its Laplace 90 % interval.

    For each of ``coordinates`` and each side, the drop at the Laplace bound
    (1.645 sd from the mode): at or above :data:`PROFILE_LEVEL`, the side is kept;
    below, the step from the mode doubles until the drop reaches the level or the
    coordinate's limit (``limits[j]``, a distance from the mode: π for an angle, a few
    prior scales for a length), and three halvings of the last step place the
    bound; a side that this widens by less than :data:`MIN_WIDENING` is kept. A
    coordinate whose profile stays below the level up to its limit is open that way
    (an angle free over the circle): its bound is the limit.

    Returns a :class:`Widening` over every flat coordinate.
    """
    size = len(mode_flat)
    low, high = np.ones(size), np.ones(size)
    lower, upper = np.full(size, np.nan), np.full(size, np.nan)
    mode_flat = np.asarray(mode_flat, dtype=np.float64)
    base = float(objective(jnp.asarray(mode_flat)))
    for j in coordinates:
        half = _Z90 * math.sqrt(cov[j, j])
        if not half < limits[j]:
            continue  # the Laplace interval already reaches the limit (or is not finite)
        # Each search starts from the profile's point nearest on the mode's side, moved
        # as the Laplace approximation moves the others with x_j (its conditional mean:
        # the profile itself where the posterior is Gaussian), so that it follows a
        # curved valley.
        slope = cov[:, j] / cov[j, j]
        for sign, factors, bounds in ((-1, low, lower), (1, high, upper)):
            found = {0.0: mode_flat}  # distance from the mode: the profile's point

            def drop_at(distance, j=j, sign=sign, slope=slope, found=found):
                near = max(d for d in found if d < distance)
                warm = found[near] + slope * sign * (distance - near)
                value = mode_flat[j] + sign * distance
                drop, found[distance] = profile_drop(
                    objective, grad_hess, mode_flat, j, value, warm, base
                )
                return drop

            step = half
            drop = drop_at(step)
            if drop >= PROFILE_LEVEL:
                continue
            inside = step  # the profile is below its level here
            while drop < PROFILE_LEVEL and step < limits[j]:
                inside, step = step, min(2 * step, limits[j])
                drop = drop_at(step)
            reach = limits[j]  # open up to the limit: an angle free over the circle
            if drop >= PROFILE_LEVEL:
                outside = step
                for _ in range(_BISECTIONS):
                    middle = 0.5 * (inside + outside)
                    below = drop_at(middle) < PROFILE_LEVEL
                    inside, outside = (middle, outside) if below else (inside, middle)
                reach = 0.5 * (inside + outside)
            if reach >= MIN_WIDENING * half:
                factors[j] = reach / half
                bounds[j] = mode_flat[j] + sign * reach
    return Widening(low, high, lower, upper)
