r"""Each edge's offset taken at its data, and each vertex placed relative to an edge
that it touches: the coordinates in which the mode search steps and the sampler samples.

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
mixes slowly. At the anchor the offset is nearly apart from them. An edge whose
constraints have no samples keeps :math:`s = b` (``anchor_of`` -1).

A vertex's coordinates are :math:`(t, u)`, with

.. math::

    (c, d) = o + t\,\tau + u\,\nu, \qquad
    \nu = \nabla_{c,d}\,\varphi_j(\bar q_j), \quad \tau = (-\nu_2, \nu_1),

where j (``vertex_ref``) is the vertex's constraint with the most samples,
:math:`\bar q_j` (``vertex_q``) their mean configuration, ν the unit normal of j's
edge in the vertex's frame at :math:`\bar q_j` and o the point of zero lever arm
(:data:`VERTEX_ORIGINS`). Then :math:`\partial\varphi_j/\partial\theta = \pm t` at
:math:`\bar q_j`, what the data's sweep in θ fixes, and u moves :math:`\varphi_j` there
only with the offset and at second order in :math:`\theta - \bar\theta`: the direction
that a narrow sweep leaves free, now one coordinate however the normal turns (in
(c, d) it is a line that turns with α). A vertex whose constraints have no samples,
or only of a registered model of the user's, keeps (c, d) (``vertex_ref`` -1).

The map is triangular: the angles pass through, each vertex is a rotation of its
(t, u) by its edge's angle, and each b is s plus a function of the rest, so its
Jacobian determinant is ±1 and no density term is needed.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.likelihood import Layout
from cspace_bayes.models import MODELS

__all__ = [
    "VERTEX_ORIGINS",
    "Anchors",
    "anchor_offsets",
    "constraint_features",
    "from_anchored",
    "make_anchors",
    "to_anchored",
    "vertex_frame",
    "vertex_positions",
]

#: Each built-in model's vertex origin o at an anchor configuration q̄ = (y, z, θ, δ),
#: in the frame of the vertex's part: the point whose lever arm about the pose is
#: zero, so that the vertex's offset t along the edge from it is what the data's θ
#: fixes. A body vertex: the body's origin; a head vertex: the head's origin at the
#: compression δ̄; an environment vertex: the body's origin's place (ȳ, z̄).
VERTEX_ORIGINS = {
    "body_vertex_edge": lambda q: jnp.zeros(2),
    "head_vertex_edge": lambda q: jnp.stack([q[3], 0.0]),
    "body_edge_vertex": lambda q: q[:2],
    "head_edge_vertex": lambda q: q[:2],
}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Anchors:
    """Where each edge's offset is taken: the mean configuration ``anchor_q``
    (edges, 4) of the samples of its constraint ``anchor_of`` (-1: none, b itself);
    and where each vertex is placed relative to an edge: the mean configuration
    ``vertex_q`` (vertices, 4) of the samples of its constraint ``vertex_ref`` (-1:
    none, (c, d) themselves)."""

    anchor_q: jax.Array  # (edges, 4)
    anchor_of: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    vertex_q: jax.Array = None  # (vertices, 4)
    vertex_ref: tuple[int, ...] = dataclasses.field(default=(), metadata={"static": True})


def _mean_q(layout: Layout, k: int) -> np.ndarray:
    """The mean configuration of constraint ``k``'s samples."""
    return np.concatenate([np.asarray(g.q) for g in layout.groups if k in g.constraints]).mean(
        axis=0
    )


def make_anchors(layout: Layout, anchored: bool = True, framed=(), on_edges=None) -> Anchors:
    """The anchors of ``layout``: each edge at the mean configuration of the samples of
    its constraint with the most samples (the first of them on a tie), and each vertex
    of ``framed`` (indices into ``layout.vertices``) relative to the edge of its own
    constraint with the most samples among those of a model in
    :data:`VERTEX_ORIGINS` whose edge is in ``on_edges`` (indices into
    ``layout.edges``; ``None``: any); with ``anchored`` false none is (the offset b and
    the vertex's (c, d) themselves are the coordinates).

    The mode search frames no vertex: a well-determined vertex is fixed in (c, d), and
    tied to a normal it would swing with it (on the catalogue's training seeds 0–19,
    framing every vertex sent the search to worse modes in 16 scenes). The sampler
    frames the vertices of its loose block on the loose block's edges, whose tubes the
    frame straightens: on an edge of the main block, a loose vertex far along its free
    direction u would swing by u·Δα with every step that the main block takes.

    Examples
    --------
    >>> from cspace_bayes.problem import make_layout
    >>> from cspace_bayes.simulate import example_problem
    >>> anchors = make_anchors(make_layout(example_problem()), framed=(0,))
    >>> anchors.anchor_of, anchors.vertex_ref
    ((0, 1), (0,))
    >>> make_anchors(make_layout(example_problem())).vertex_ref
    (-1,)
    """
    framed = set(framed)
    on_edges = None if on_edges is None else set(on_edges)
    samples = layout.constraint_samples
    m = len(layout.constraints)
    anchor_of, anchor_q = [], np.zeros((len(layout.edges), 4))
    for e in range(len(layout.edges)):
        users = [k for k in range(m) if layout.edge_of[k] == e]
        k = max(users, key=lambda k: samples[k])
        if samples[k] == 0 or not anchored:
            anchor_of.append(-1)
            continue
        anchor_of.append(k)
        anchor_q[e] = _mean_q(layout, k)
    vertex_ref, vertex_q = [], np.zeros((len(layout.vertices), 4))
    for v in range(len(layout.vertices)):
        users = [
            k
            for k in range(m)
            if layout.vertex_of[k] == v
            and samples[k] > 0
            and _built_in(layout.models[k])
            and (on_edges is None or layout.edge_of[k] in on_edges)
        ]
        if not (users and anchored and v in framed):
            vertex_ref.append(-1)
            continue
        k = max(users, key=lambda k: samples[k])
        vertex_ref.append(k)
        vertex_q[v] = _mean_q(layout, k)
    return Anchors(
        jnp.asarray(anchor_q), tuple(anchor_of), jnp.asarray(vertex_q), tuple(vertex_ref)
    )


def _built_in(model) -> bool:
    """Whether ``model`` is the built-in model of its name (one of :data:`VERTEX_ORIGINS`)."""
    return model.name in VERTEX_ORIGINS and MODELS.get(model.name) == model


def vertex_frame(layout: Layout, anchors: Anchors, v: int, alpha):
    r"""Vertex ``v``'s origin o and unit normal ν (each (2,), in the vertex's part's
    frame) at its anchor: :math:`\nu = \nabla_{c,d}\,\varphi_k(\bar q; 0, c, d, e, f)`
    (constant: every model of :data:`VERTEX_ORIGINS` is affine in (c, d))."""
    k = anchors.vertex_ref[v]
    model, q = layout.models[k], anchors.vertex_q[v]
    a = alpha[layout.edge_of[k]]
    origin = VERTEX_ORIGINS[model.name](q)

    def phi(cd):
        return model.phi(q, jnp.stack([0.0, cd[0], cd[1], jnp.cos(a), jnp.sin(a)]))

    normal = jax.grad(phi)(origin)
    return origin, normal / jnp.linalg.norm(normal)


def vertex_positions(layout: Layout, anchors: Anchors, vertex_y, alpha):
    """Every vertex's (c, d), (vertices, 2), from its coordinates ``vertex_y``
    (vertices, 2): (t, u) for a vertex with a reference (:math:`(c, d) = o + t\tau +
    u\nu`), (c, d) themselves for one without."""
    if all(k < 0 for k in anchors.vertex_ref):
        return vertex_y  # the same program as with no frames at all
    rows = []
    for v, k in enumerate(anchors.vertex_ref):
        if k < 0:
            rows.append(vertex_y[v])
            continue
        origin, normal = vertex_frame(layout, anchors, v, alpha)
        tangent = jnp.stack([-normal[1], normal[0]])
        rows.append(origin + vertex_y[v, 0] * tangent + vertex_y[v, 1] * normal)
    return jnp.stack(rows)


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


def constraint_features(layout: Layout, anchors: Anchors, k: int) -> set[int]:
    """The features (indices into ``vertices + edges``, vertices first) whose
    coordinates constraint ``k``'s parameters move with: its vertex's and its edge's,
    the reference edge of its vertex, and the vertex of its edge's anchor with that
    vertex's reference edge.

    Examples
    --------
    >>> from cspace_bayes.problem import make_layout
    >>> from cspace_bayes.simulate import example_problem
    >>> layout = make_layout(example_problem())
    >>> sorted(constraint_features(layout, make_anchors(layout), 1))  # vertex 0, edge 1
    [0, 2]
    >>> sorted(constraint_features(layout, make_anchors(layout, framed=(0,)), 1))  # and edge 0
    [0, 1, 2]
    """
    nv = len(layout.vertices)

    def vertex(v):
        ref = anchors.vertex_ref[v] if anchors.vertex_ref else -1
        return {v} if ref < 0 else {v, nv + layout.edge_of[ref]}

    e = layout.edge_of[k]
    features = vertex(layout.vertex_of[k]) | {nv + e}
    if anchors.anchor_of[e] >= 0:
        features |= vertex(layout.vertex_of[anchors.anchor_of[e]])
    return features


def from_anchored(layout: Layout, anchors: Anchors, y):
    """The flat vector from the anchored one ``y``: the same but each edge's offset b
    for its s; any entries after the features (the robust likelihood's nuisance
    parameters) pass through."""
    size = layout.size
    vertex_y, s, alpha = layout.split(y[:size])
    vertex_cd = vertex_positions(layout, anchors, vertex_y, alpha)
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
    for v, k in enumerate(anchors.vertex_ref):
        if k >= 0:
            origin, normal = (np.asarray(a) for a in vertex_frame(layout, anchors, v, alpha))
            rel = np.asarray(vertex_cd[v]) - origin
            y[2 * v : 2 * v + 2] = [normal[0] * rel[1] - normal[1] * rel[0], normal @ rel]
    return y
