r"""Blocks of the sampler's coordinates, each whitened by its conditional Laplace covariance."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.posterior import covariance as posterior_covariance
from cspace_bayes.posterior import saddle_free
from cspace_bayes.sampling.coordinates import Coordinates, Frame

__all__ = ["Whitening", "covariance", "inverse_root", "whitening", "y_from_z"]


def _floor(length_scale) -> float:
    """1 / L² of the largest of the prior's length scales (one, or one per length)."""
    return 1.0 / float(np.max(length_scale)) ** 2


def inverse_root(hessian, length_scale) -> np.ndarray:
    r"""A square root :math:`M` of the inverse of a Hessian, :math:`M M^\top = H^{-1}`.

    From :func:`cspace_bayes.posterior.saddle_free`: each curvature taken as its
    absolute value (a point short of the mode can hold a direction of negative
    curvature) and floored at the prior's least precision 1/L² (the largest L where
    the parts' differ), which bounds every length. No
    Cholesky factorisation: where curvatures span many orders of magnitude (1 to 5e17
    at a stop where two surfaces had become one) the inverse is not numerically
    positive definite, while its eigenvector form is exact.
    """
    values, vectors = saddle_free(hessian, _floor(length_scale))
    return vectors / np.sqrt(values)


def covariance(hessian, length_scale) -> np.ndarray:
    """The inverse of a Hessian, as :func:`inverse_root` treats it
    (:func:`cspace_bayes.posterior.covariance` with the prior's floor)."""
    return posterior_covariance(hessian, _floor(length_scale))


class Whitening(NamedTuple):
    r"""Blocks of coordinates, each whitened by its conditional Laplace covariance.

    :math:`y = y_0 + \sum_j P_j L_j z_j`, with :math:`P_j` placing block j's coordinates
    ``blocks[j]`` and :math:`L_j L_j^\top = (H_{jj})^{-1}` (:func:`inverse_root`), :math:`H`
    the Hessian of :math:`-\log p(y)` at the mode. With one block this is the plain
    Laplace whitening.
    """

    y0: jax.Array
    frame: Frame
    blocks: tuple  # index arrays into y
    chols: tuple


def whitening(coords: Coordinates, blocks, length_scale) -> Whitening:
    """The whitening of ``coords`` for the given ``blocks`` (index arrays into y)."""
    chols = []
    for index in blocks:
        chols.append(jnp.asarray(inverse_root(coords.hessian[np.ix_(index, index)], length_scale)))
    return Whitening(
        y0=jnp.asarray(coords.y0),
        frame=coords.frame,
        blocks=tuple(jnp.asarray(i) for i in blocks),
        chols=tuple(chols),
    )


def y_from_z(white: Whitening, zs):
    y = white.y0
    for index, chol, z in zip(white.blocks, white.chols, zs, strict=True):
        y = y.at[index].add(chol @ z)
    return y
