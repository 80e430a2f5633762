r"""The accuracy limit: the KCR (Kanatani–Cramér–Rao) bound of every parameter.

For the first-order likelihood of :mod:`cspace_bayes.likelihood`, the Fisher
information of the flat parameter vector is

.. math::

    \mathcal{I} = \sum_i H_i^\top (G_i \Sigma G_i^\top)^{-1} H_i + \frac{1}{L^2} P,
    \qquad H_i = \partial r_i / \partial\,\text{params}, \quad G_i = \partial r_i / \partial q,

summed over every sample and every state (shared features counted once), with
the weak prior precision :math:`P/L^2` on the lengths so that directions the data
do not reach stay finite instead of hidden. The bound on the covariance is
:math:`\mathcal{I}^{-1}`; standard deviations of each constraint's
``(b, c, d, e, f)`` and of its normal angle follow by the delta method.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.likelihood import Layout, constraint_sd, whitened_residuals
from cspace_bayes.posterior import covariance, length_scales

__all__ = ["KCRBound", "fisher_information", "kcr_bound"]


class KCRBound(NamedTuple):
    """KCR standard deviations per constraint.

    ``sd`` is (m, 5) for ``(b, c, d, e, f)``; ``angle_sd`` is (m,) for the normal
    angle ``atan2(f, e)`` in radians; ``cov`` is the flat covariance bound.
    """

    sd: np.ndarray
    angle_sd: np.ndarray
    cov: np.ndarray


def fisher_information(layout: Layout, flat, length_scale) -> np.ndarray:
    """Fisher information of the flat parameter vector, with the weak prior's precision
    (``length_scale``: one, or one per length parameter, as in :mod:`cspace_bayes.posterior`)."""
    info = np.asarray(_information(jnp.asarray(flat), layout))
    prior = np.zeros(layout.size)
    prior[layout.length_index] = 1.0 / length_scales(layout, length_scale) ** 2
    return info + np.diag(prior)


@jax.jit
def _information(x, layout: Layout):
    """Σ_i H_iᵀ (G_i Σ G_iᵀ)⁻¹ H_i as JᵀJ, with J the Jacobian of the whitened residuals
    whose factors L_i are held constant (so J stacks L_i⁻¹ H_i); the layout is an
    argument, not a captured constant."""

    def residuals(x):
        return jnp.concatenate(
            [jnp.ravel(e) for e in whitened_residuals(layout, x, hold_covariance=True)]
        )

    jac = jax.jacfwd(residuals)(x)  # (N, P)
    return jac.T @ jac


def kcr_bound(layout: Layout, flat, length_scale) -> KCRBound:
    """The KCR bound at parameters ``flat`` (the truth, for a benchmark; an estimate otherwise)."""
    cov = covariance(fisher_information(layout, flat, length_scale))
    sd = constraint_sd(layout, flat, cov)
    # The normal angle of each constraint is its edge's alpha.
    angle_sd = np.sqrt(np.diag(cov)[layout.angle_index[list(layout.edge_of)]])
    return KCRBound(sd=sd, angle_sd=angle_sd, cov=cov)
