r"""The errors-in-variables likelihood, with each sample's true configuration integrated out.

A measured configuration is :math:`q_i = \bar q_i + \varepsilon_i`,
:math:`\varepsilon_i \sim N(0, \Sigma)`, and :math:`\bar q_i` lies on the
intersection :math:`M_i` of the C-surfaces of its state. Integrating
:math:`\bar q_i` out under a prior uniform on :math:`M_i` in the metric of
:math:`\Sigma` gives, to first order in the noise,

.. math::

    \log p(q_i \mid \theta) = -\tfrac12\, r_i^\top (G_i \Sigma G_i^\top)^{-1} r_i + c,

the squared Mahalanobis distance from :math:`q_i` to :math:`M_i`, with
:math:`r_i` the vector of the state's φ at :math:`q_i` and
:math:`G_i = \partial r_i / \partial q` (from JAX). There is deliberately **no**
:math:`-\tfrac12\log\det(G_i\Sigma G_i^\top)` term: that normalises the density
of :math:`r_i`, not of :math:`q_i`, and grows without bound when two
constraints of a state become dependent. The approximation holds while the
noise is small beside the lever arms and the surfaces' radii of curvature
(see ``docs/model.md``).

Parameters are per *feature*: a vertex carries ``(c, d)``, an edge its offset
``b`` and the angle ``alpha`` of its normal ``(e, f) = (cos alpha, sin alpha)``.
:class:`Layout` maps the flat parameter vector to every constraint's
``(b, c, d, e, f)``; in ``independent`` mode every constraint has features of
its own and sees only its own φ, as the paper fits them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.problem import Problem
from cspace_bayes.task import Feature

__all__ = ["Group", "Layout", "constraint_params", "log_likelihood", "make_layout"]


class Group(NamedTuple):
    """Samples that share one set of constraints: ``q`` (n, 4) and constraint indices."""

    q: np.ndarray
    constraints: tuple[int, ...]
    label: str


class Layout(NamedTuple):
    """How the flat parameter vector maps to features and constraints.

    The flat vector is ``[c, d of each vertex..., b, alpha of each edge...]``.
    """

    constraints: tuple[str, ...]
    models: tuple
    vertices: tuple[Feature, ...]
    edges: tuple[Feature, ...]
    vertex_of: np.ndarray  # (m,) index into vertices
    edge_of: np.ndarray  # (m,) index into edges
    groups: tuple[Group, ...]
    noise_var: np.ndarray  # (4,)

    @property
    def size(self) -> int:
        """Length of the flat parameter vector."""
        return 2 * len(self.vertices) + 2 * len(self.edges)

    def split(self, flat):
        """``(vertex_cd (nv, 2), edge_b (ne,), edge_alpha (ne,))`` from the flat vector."""
        nv = len(self.vertices)
        vertex_cd = flat[: 2 * nv].reshape(nv, 2)
        edge = flat[2 * nv :].reshape(len(self.edges), 2)
        return vertex_cd, edge[:, 0], edge[:, 1]

    def join(self, vertex_cd, edge_b, edge_alpha):
        """The flat vector from its parts (inverse of :meth:`split`)."""
        return jnp.concatenate(
            [jnp.ravel(vertex_cd), jnp.ravel(jnp.stack([edge_b, edge_alpha], axis=-1))]
        )


def make_layout(problem: Problem, mode: str = "joint") -> Layout:
    """Arrange ``problem`` for the likelihood, sharing features (``joint``) or not."""
    m = len(problem.constraints)
    if mode == "joint":
        features = problem.features
        vertices = tuple(f for f in features if f.kind == "vertex")
        edges = tuple(f for f in features if f.kind == "edge")
        vertex_of = np.array([vertices.index(features[k]) for k in problem.vertex_index])
        edge_of = np.array([edges.index(features[k]) for k in problem.edge_index])
        groups = tuple(Group(problem.q[g.samples], g.constraints, g.label) for g in problem.groups)
    elif mode == "independent":
        specs = [problem.task.constraints[name] for name in problem.constraints]
        vertices = tuple(
            Feature(c.vertex.part, "vertex", f"{c.name}:{c.vertex.name}") for c in specs
        )
        edges = tuple(Feature(c.edge.part, "edge", f"{c.name}:{c.edge.name}") for c in specs)
        vertex_of = edge_of = np.arange(m)
        groups = tuple(
            Group(problem.q[problem.data_set(k)], (k,), name)
            for k, name in enumerate(problem.constraints)
        )
    else:
        raise ValueError(f"mode must be 'joint' or 'independent', not {mode!r}")
    return Layout(
        constraints=problem.constraints,
        models=problem.models,
        vertices=vertices,
        edges=edges,
        vertex_of=vertex_of,
        edge_of=edge_of,
        groups=groups,
        noise_var=np.asarray(problem.noise_sd, dtype=np.float64) ** 2,
    )


def constraint_params(layout: Layout, flat):
    """Every constraint's ``(b, c, d, e, f)`` (m, 5) from the flat parameter vector."""
    vertex_cd, edge_b, edge_alpha = layout.split(flat)
    cd = vertex_cd[layout.vertex_of]
    b = edge_b[layout.edge_of]
    alpha = edge_alpha[layout.edge_of]
    return jnp.column_stack([b, cd[:, 0], cd[:, 1], jnp.cos(alpha), jnp.sin(alpha)])


def _group_quadratic(phis, q, params, noise_var):
    """Per sample ``r^T (G Σ G^T)^{-1} r`` for one group (k constraints)."""

    def residual(x):
        return jnp.stack([phi(x, p) for phi, p in zip(phis, params, strict=True)])

    r = jax.vmap(residual)(q)  # (n, k)
    g = jax.vmap(jax.jacfwd(residual))(q)  # (n, k, 4)
    s = jnp.einsum("nki,i,nli->nkl", g, noise_var, g)
    k = r.shape[1]
    if k == 1:
        return r[:, 0] ** 2 / s[:, 0, 0]
    if k == 2:  # closed-form 2×2 inverse: faster than a batched solve
        a, b, d = s[:, 0, 0], s[:, 0, 1], s[:, 1, 1]
        det = a * d - b * b
        return (d * r[:, 0] ** 2 - 2 * b * r[:, 0] * r[:, 1] + a * r[:, 1] ** 2) / det
    chol = jnp.linalg.cholesky(s)
    w = jax.scipy.linalg.solve_triangular(chol, r[..., None], lower=True)[..., 0]
    return jnp.sum(w**2, axis=1)


def log_likelihood(layout: Layout, flat, per_sample: bool = False):
    r"""First-order log-likelihood :math:`-\tfrac12 \sum_i r_i^\top (G_i\Sigma G_i^\top)^{-1} r_i`.

    Parameters
    ----------
    layout : Layout
    flat : jax.Array, shape (layout.size,)
    per_sample : bool
        Return the list of per-group arrays of per-sample terms instead of the sum.
    """
    params = constraint_params(layout, flat)
    noise_var = jnp.asarray(layout.noise_var)
    terms = []
    for group in layout.groups:
        phis = tuple(layout.models[k].phi for k in group.constraints)
        p = [params[k] for k in group.constraints]
        terms.append(-0.5 * _group_quadratic(phis, jnp.asarray(group.q), p, noise_var))
    if per_sample:
        return terms
    return sum(jnp.sum(t) for t in terms)
