r"""The sampler's coordinates: the normal's angle mapped onto a quarter turn, each edge's
offset taken at an anchor, and the mode and its Hessian in them.

.. math::

    y = (c, d \text{ per vertex}; s, w \text{ per edge}), \qquad
    \alpha = \alpha_0 + \tfrac{\pi}{2}\tanh w, \qquad b = s + g_k(\bar q_k)

(:class:`Frame`). The map from y to the flat vector has Jacobian determinant
:math:`\prod (\pi/2)(1 - \tanh^2 w)`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.anchors import Anchors, from_anchored, make_anchors, to_anchored
from cspace_bayes.likelihood import Layout
from cspace_bayes.posterior import Mode, log_posterior

__all__ = [
    "Coordinates",
    "Frame",
    "coordinates",
    "feature_names",
    "flat_from_y",
    "log_density_y",
    "log_jacobian",
    "make_frame",
    "moving_constraints",
]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Frame:
    r"""What maps the sampler's coordinates y to the flat vector, beside y itself.

    An edge's coordinates are :math:`(s, w)`: the normal angle
    :math:`\alpha = \alpha_0 + \tfrac{\pi}{2}\tanh w` and the offset at its anchor
    (:mod:`cspace_bayes.anchors`: :math:`b = s + g_k(\bar q_k;\ c, d, \alpha)`, with
    k = ``anchor_of`` and :math:`\bar q_k` = ``anchor_q``), the coordinates in which
    the mode search steps too.
    """

    alpha0: jax.Array  # (edges,)
    anchors: Anchors

    @property
    def anchor_of(self) -> tuple[int, ...]:
        """Each edge's anchor constraint (-1: none, b itself)."""
        return self.anchors.anchor_of

    @property
    def anchor_q(self):
        """Each edge's anchor configuration, (edges, 4)."""
        return self.anchors.anchor_q


def make_frame(layout: Layout, alpha0, anchored: bool = True) -> Frame:
    """The frame of ``layout`` with the mode's normal angles ``alpha0`` and the anchors
    of :func:`~cspace_bayes.anchors.make_anchors` (none with ``anchored`` false: the
    offset b itself is the coordinate, for comparison)."""
    return Frame(jnp.asarray(alpha0), make_anchors(layout, anchored))


def moving_constraints(layout: Layout, frame: Frame, features) -> list[int]:
    """The constraints whose parameters move with any of ``features`` (vertices first).

    A constraint's parameters are its vertex's and its edge's, and its edge's offset b
    moves with the vertex of the edge's anchor as well.
    """
    held = set(features)
    nv = len(layout.vertices)
    uses = []
    for k in range(len(layout.constraints)):
        e = layout.edge_of[k]
        mine = {layout.vertex_of[k], nv + e}
        if frame.anchor_of[e] >= 0:
            mine.add(layout.vertex_of[frame.anchor_of[e]])
        if mine & held:
            uses.append(k)
    return uses


class Coordinates(NamedTuple):
    """The mode in the sampler's coordinates: ``y0``, the ``frame`` and the Hessian of −log p(y)."""

    y0: np.ndarray
    frame: Frame
    hessian: np.ndarray


def flat_from_y(layout: Layout, y, frame: Frame):
    angles = layout.angle_index
    alpha = frame.alpha0 + 0.5 * math.pi * jnp.tanh(y[angles])
    return from_anchored(layout, frame.anchors, y.at[angles].set(alpha))


def log_jacobian(layout: Layout, y):
    """log |dα/dw| summed over the edges, up to a constant."""
    w = y[2 * len(layout.vertices) :].reshape(-1, 2)[:, 1]
    return jnp.sum(jnp.log1p(-(jnp.tanh(w) ** 2)))


def log_density_y(layout: Layout, y, frame: Frame, length_scale):
    flat = flat_from_y(layout, y, frame)
    return log_posterior(layout, flat, length_scale) + log_jacobian(layout, y)


# Jitted, so that NUTS traces and batches the density once rather than at every use.
log_density_jit = jax.jit(log_density_y, static_argnums=3)
log_density_rows = jax.jit(jax.vmap(log_density_y, (None, 0, None, None)), static_argnums=3)


def coordinates(layout: Layout, mode: Mode, anchored: bool = True) -> Coordinates:
    r"""The mode in the sampler's coordinates (``w = 0`` there) and the Hessian there.

    ``anchored``: whether the edges' offsets are taken at their anchors (:class:`Frame`,
    :func:`make_frame`).

    The Hessian of :math:`-\log p(y)` follows from the mode's own (of the flat vector,
    ``mode.hessian``, which must be that of ``layout``'s posterior) by the chain rule,
    with no second compiled Hessian. In :math:`\tilde y = (c, d; b, w)`, at
    :math:`w = 0`, :math:`d\alpha/dw = \pi/2` and :math:`d^2\alpha/dw^2 = 0`, and
    :math:`-\log(1 - \tanh^2 w)` (the angle map's Jacobian) has second derivative 2,
    so :math:`H_{\tilde y} = D H_{\text{flat}} D + 2 \operatorname{diag}(1_w)` with
    :math:`D = \operatorname{diag}(1 \text{ per length}, \tfrac{\pi}{2} \text{ per } w)`;
    then the anchored offsets (:class:`Frame`), with :math:`J = \partial\tilde y/\partial
    y` (from JAX, small), give :math:`H_y = J^\top H_{\tilde y} J`, exact where the
    gradient vanishes (the term of the map's second derivatives is the gradient's).
    """
    _, _, alpha0 = layout.split(jnp.asarray(mode.flat))
    frame = make_frame(layout, alpha0, anchored)
    angles = layout.angle_index
    scale = np.ones(layout.size)
    scale[angles] = 0.5 * math.pi
    hessian = scale[:, None] * np.asarray(mode.hessian, dtype=np.float64) * scale[None, :]
    hessian[angles, angles] += 2.0
    y0 = to_anchored(layout, frame.anchors, mode.flat)
    y0[angles] = 0.0

    def unanchored(y):  # y -> (c, d; b, w)
        return flat_from_y(layout, y, frame).at[angles].set(y[angles])

    jac = np.asarray(jax.jacfwd(unanchored)(jnp.asarray(y0)))
    return Coordinates(y0=y0, frame=frame, hessian=jac.T @ hessian @ jac)


def feature_names(layout: Layout) -> list[str]:
    """``"vertex NAME"`` then ``"edge NAME"``, in the order of the flat vector."""
    return [f"vertex {f.name}" for f in layout.vertices] + [f"edge {f.name}" for f in layout.edges]
