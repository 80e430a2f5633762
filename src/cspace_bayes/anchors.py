r"""Each edge's offset taken at its data: the coordinates in which the mode search
steps and the sampler samples.

.. math::

    b = s + g_k(\bar q_k;\ c, d, \alpha), \qquad \varphi_k = g_k - b,
    \qquad s = -\varphi_k(\bar q_k),

where k (``anchor_of``) is the constraint on the edge with the most samples and
:math:`\bar q_k` (``anchor_q``) their mean configuration. Every built-in model has
this form, and for any model ``phi`` the map is
:math:`b = s + \varphi_k(\bar q_k; 0, c, d, e, f)`.

Why: on narrow data the data fix :math:`\varphi_k` near :math:`\bar q_k` to the noise
over √n, but neither the vertex along its lever arm nor the normal exactly. With b
itself as a coordinate, moving either moves b with it
(:math:`b \approx (e, f) \cdot (A + R(\theta)(c, d))` at :math:`\bar q_k`): a thin
tube that turns as the normal turns, along which Newton and trust-region steps crawl
(500 trust-region steps on the simulated spindle, 37 in these coordinates) and NUTS
mixes slowly. At the anchor the offset is nearly apart from them. The map is
triangular with unit diagonal (b is s plus a function of the other coordinates), so
its Jacobian determinant is 1. An edge whose constraints have no samples keeps
:math:`s = b` (``anchor_of`` -1).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.likelihood import Layout

__all__ = ["Anchors", "anchor_offsets", "from_anchored", "make_anchors", "to_anchored"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Anchors:
    """Where each edge's offset is taken: the mean configuration ``anchor_q``
    (edges, 4) of the samples of its constraint ``anchor_of`` (-1: none, b itself)."""

    anchor_q: jax.Array  # (edges, 4)
    anchor_of: tuple[int, ...] = dataclasses.field(metadata={"static": True})


def make_anchors(layout: Layout, anchored: bool = True) -> Anchors:
    """The anchors of ``layout``: each edge at the mean configuration of the samples of
    its constraint with the most samples (the first of them on a tie); with
    ``anchored`` false none is (the offset b itself is the coordinate).

    Examples
    --------
    >>> from cspace_bayes.problem import make_layout
    >>> from cspace_bayes.simulate import example_problem
    >>> anchors = make_anchors(make_layout(example_problem()))
    >>> anchors.anchor_of
    (0, 1)
    """
    samples = layout.constraint_samples
    anchor_of, anchor_q = [], np.zeros((len(layout.edges), 4))
    for e in range(len(layout.edges)):
        users = [k for k in range(len(layout.constraints)) if layout.edge_of[k] == e]
        k = max(users, key=lambda k: samples[k])
        if samples[k] == 0 or not anchored:
            anchor_of.append(-1)
            continue
        anchor_of.append(k)
        anchor_q[e] = np.concatenate(
            [np.asarray(g.q) for g in layout.groups if k in g.constraints]
        ).mean(axis=0)
    return Anchors(jnp.asarray(anchor_q), tuple(anchor_of))


def anchor_offsets(layout: Layout, anchors, vertex_cd, alpha):
    r""":math:`g_k(\bar q_k)` of each edge's anchor (0 where it has none), (edges,);
    ``anchors`` anything with ``anchor_q`` and ``anchor_of`` (:class:`Anchors`, the
    sampler's :class:`~cspace_bayes.sampling.Frame`)."""
    offsets = []
    for e, k in enumerate(anchors.anchor_of):
        if k < 0:
            offsets.append(jnp.zeros(()))
            continue
        c, d = vertex_cd[layout.vertex_of[k]]
        params = jnp.stack([0.0, c, d, jnp.cos(alpha[e]), jnp.sin(alpha[e])])
        offsets.append(layout.models[k].phi(anchors.anchor_q[e], params))
    return jnp.stack(offsets) if offsets else jnp.zeros(0)


def from_anchored(layout: Layout, anchors: Anchors, y):
    """The flat vector from the anchored one ``y``: the same but each edge's offset b
    for its s; any entries after the features (the robust likelihood's nuisance
    parameters) pass through."""
    size = layout.size
    vertex_cd, s, alpha = layout.split(y[:size])
    b = s + anchor_offsets(layout, anchors, vertex_cd, alpha)
    return jnp.concatenate([layout.join(vertex_cd, b, alpha), y[size:]])


def to_anchored(layout: Layout, anchors: Anchors, flat) -> np.ndarray:
    """The inverse of :func:`from_anchored`.

    Examples
    --------
    >>> import numpy as np
    >>> from cspace_bayes.problem import make_layout
    >>> from cspace_bayes.simulate import example_problem
    >>> layout = make_layout(example_problem())
    >>> anchors = make_anchors(layout)
    >>> flat = np.linspace(0.1, 0.9, layout.size)
    >>> y = to_anchored(layout, anchors, flat)
    >>> bool(np.allclose(from_anchored(layout, anchors, y), flat, rtol=0, atol=1e-15))
    True
    """
    flat = np.asarray(flat, dtype=np.float64)
    vertex_cd, _, alpha = layout.split(jnp.asarray(flat[: layout.size]))
    y = flat.copy()
    y[layout.offset_index] -= np.asarray(anchor_offsets(layout, anchors, vertex_cd, alpha))
    return y
