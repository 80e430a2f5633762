r"""Where the chains start: dispersed around the mode, so that R-hat can see what they miss.

Chains that all start at the mode agree on their first draws whatever the posterior
holds, so R-hat (which compares the chains) cannot see a second mode or a region that
the warm-up did not reach. Each chain instead starts at

.. math::

    z_0 = s\,\epsilon, \qquad \epsilon \sim N(0, I),

in the whitened coordinates (where the Laplace approximation is N(0, I)): a draw of the
Laplace approximation inflated :data:`DISPERSION` times, overdispersed as R-hat needs
(Gelman and Rubin's advice; Stan starts uniform on (−2, 2) in its unconstrained space).
Where the posterior is far from its Laplace approximation such a start can land where
the log density is not finite, or far lower than the approximation says (off a
curved tube); the start is then halved towards the mode until its log density is finite
and no further below the mode's than the inflated Gaussian's drop
:math:`\tfrac12 s^2 \chi^2_d` is in all but :data:`DROP_TAIL` of its draws (d
coordinates), and after :data:`HALVINGS` halvings the chain starts at the mode.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import numpy as np
import scipy.stats

__all__ = ["DISPERSION", "DROP_TAIL", "HALVINGS", "dispersed_starts"]

#: The inflation of the Laplace approximation's draws from which the chains start.
DISPERSION = 2.0
#: Halvings towards the mode before a chain starts at the mode itself.
HALVINGS = 6
#: The share of the inflated Gaussian's draws whose drop below the mode a start may
#: exceed before it is halved.
DROP_TAIL = 1e-3


def dispersed_starts(
    key,
    sizes: Sequence[int],
    chains: int,
    log_density: Callable,
    dispersion: float = DISPERSION,
) -> list[np.ndarray]:
    """Starting points of ``chains`` chains in whitened coordinates, one block at a time.

    Parameters
    ----------
    key : jax.Array
        The random key (the draws are reproducible from it).
    sizes : sequence of int
        The number of coordinates in each block.
    chains : int
    log_density : callable
        ``log_density(zs) -> float``, ``zs`` a list of one (size,) array per block; the
        mode is at zeros.
    dispersion : float
        :math:`s`: the start's sd in whitened units.

    Returns
    -------
    list of numpy.ndarray
        One (chains, size) array per block.

    Examples
    --------
    >>> import jax, jax.numpy as jnp
    >>> def gaussian(zs):  # finite only within a radius of 3
    ...     r2 = sum(jnp.sum(z**2) for z in zs)
    ...     return jnp.where(r2 < 9.0, -0.5 * r2, -jnp.inf)
    >>> starts = dispersed_starts(jax.random.PRNGKey(0), [2, 1], 4, gaussian)
    >>> [s.shape for s in starts]
    [(4, 2), (4, 1)]
    >>> bool(all(np.isfinite(gaussian([s[c] for s in starts])) for c in range(4)))
    True
    """
    sizes = [int(n) for n in sizes]
    dims = sum(sizes)
    drop = 0.5 * dispersion**2 * scipy.stats.chi2.ppf(1.0 - DROP_TAIL, dims)
    floor = float(log_density([np.zeros(n) for n in sizes])) - drop
    draws = np.asarray(jax.random.normal(key, (chains, dims)), dtype=np.float64) * dispersion
    for c in range(chains):
        for _ in range(HALVINGS):
            value = float(log_density(np.split(draws[c], np.cumsum(sizes)[:-1])))
            if np.isfinite(value) and value >= floor:
                break
            draws[c] *= 0.5
        else:
            draws[c] = 0.0
    return np.split(draws, np.cumsum(sizes)[:-1], axis=1)
