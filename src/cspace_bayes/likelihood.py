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

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.models import Feature
from cspace_bayes.rows import jacobian_in_q, map_rows

__all__ = [
    "Batch",
    "Group",
    "Layout",
    "arrange",
    "constraint_params",
    "constraint_sd",
    "likelihood_derivatives",
    "log_likelihood",
    "noise_covariance",
    "squared_distances",
    "state_gradients",
    "state_residual",
    "whiten_logdet",
    "whitened_residuals",
]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Group:
    """Samples that share one set of constraints: ``q`` (n, 4) and constraint indices."""

    q: np.ndarray
    constraints: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    label: str = dataclasses.field(metadata={"static": True})


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Batch:
    r"""Every sample whose state holds ``k`` constraints, for the fast path.

    Arrays keep the sample axis last, so that the arithmetic vectorises, and
    samples of the same constraints sit side by side: ``runs`` lists, in order,
    each run's constraint indices (k,) and its length, and ``members`` the index
    in ``Layout.groups`` of each group whose samples follow one another here.
    ``xi[j]`` (5, n) is each sample's j-th constraint's :math:`\xi(q_i)` and
    ``jac[j]`` (5, 4, n) its :math:`\partial\xi/\partial q` (JAX), so that
    :math:`r_j = \xi_j^\top\beta_j` and :math:`G_j = \beta_j^\top J_j` exactly. Each
    sample's β comes from broadcasting over its run (static), so no traced index is
    needed.
    """

    runs: tuple[tuple[tuple[int, ...], int], ...] = dataclasses.field(metadata={"static": True})
    members: tuple[int, ...] = dataclasses.field(metadata={"static": True})  # groups, in order
    xi: np.ndarray  # (k, 5, n)
    jac: np.ndarray  # (k, 5, 4, n)

    def slot_betas(self, betas_t, j: int):
        """β of every sample's j-th constraint, (5, n), from ``betas_t`` (5, m)."""
        return jnp.concatenate(
            [jnp.broadcast_to(betas_t[:, key[j], None], (5, count)) for key, count in self.runs],
            axis=1,
        )


def _static(**kwargs):
    return dataclasses.field(metadata={"static": True}, **kwargs)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Layout:
    """How the flat parameter vector maps to features and constraints.

    The flat vector is ``[c, d of each vertex..., b, alpha of each edge...]``.

    A layout is a JAX pytree: its arrays (the samples, the precomputed moments,
    the noise) are leaves and the rest is static, so compiled functions take it
    as an argument (one compilation serves every data set of the same
    structure) instead of baking its arrays in as constants.
    """

    constraints: tuple[str, ...] = _static()
    models: tuple = _static()
    vertices: tuple[Feature, ...] = _static()
    edges: tuple[Feature, ...] = _static()
    vertex_of: tuple[int, ...] = _static()  # (m,) index into vertices
    edge_of: tuple[int, ...] = _static()  # (m,) index into edges
    groups: tuple[Group, ...] = ()
    noise_var: np.ndarray = None  # (4,)
    batches: tuple[Batch, ...] | None = None  # the fast path, when every model is linear
    #: The robust likelihood's settings (:class:`cspace_bayes.robust.Robust`), or None.
    robust: object = _static(default=None)
    #: Its per-sample arrays (:class:`cspace_bayes.robust.RobustSamples`), or None.
    robust_samples: object = None
    #: Its nuisance parameters when they are held fixed (the parameter vector then
    #: holds the features alone), or None.
    nuisance: np.ndarray | None = None

    def replace(self, **changes) -> Layout:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def with_groups(self, groups: tuple[Group, ...]) -> Layout:
        """The same features and constraints with only ``groups`` of samples (the fast
        path's moments computed for them)."""
        batches = None if self.batches is None else _batches(groups, self.models)
        return self.replace(groups=tuple(groups), batches=batches)

    @property
    def size(self) -> int:
        """Length of the features' part of the flat parameter vector (all of it, but for
        the robust likelihood's nuisance parameters, :attr:`full_size`)."""
        return 2 * len(self.vertices) + 2 * len(self.edges)

    @property
    def full_size(self) -> int:
        """Length of the flat parameter vector: the features, then the robust
        likelihood's free nuisance parameters (none when they are fixed or absent)."""
        free = self.robust is not None and self.nuisance is None
        return self.size + (self.robust.size if free else 0)

    @property
    def constraint_samples(self) -> np.ndarray:
        """How many samples each constraint's states hold, (m,) integers."""
        samples = np.zeros(len(self.constraints), dtype=int)
        for group in self.groups:
            samples[list(group.constraints)] += len(group.q)
        return samples

    def vertex_slots(self, v: int) -> tuple[int, int]:
        """Positions of vertex ``v``'s (c, d) in the flat vector."""
        return 2 * int(v), 2 * int(v) + 1

    def edge_slots(self, e: int) -> tuple[int, int]:
        """Positions of edge ``e``'s (b, α) in the flat vector."""
        first = 2 * len(self.vertices) + 2 * int(e)
        return first, first + 1

    def constraint_slots(self, k: int) -> tuple[int, int, int, int]:
        """Positions of constraint ``k``'s (c, d, b, α) in the flat vector: its vertex's,
        then its edge's."""
        return (*self.vertex_slots(self.vertex_of[k]), *self.edge_slots(self.edge_of[k]))

    @property
    def offset_index(self) -> np.ndarray:
        """Positions of every edge's offset b in the flat vector, in the edges' order."""
        return 2 * len(self.vertices) + 2 * np.arange(len(self.edges))

    @property
    def angle_index(self) -> np.ndarray:
        """Positions of every edge's normal angle α in the flat vector, in the edges'
        order (constraint k's normal is ``angle_index[edge_of[k]]``)."""
        return self.offset_index + 1

    @property
    def length_index(self) -> np.ndarray:
        """Positions of the lengths (every c, d and b) in the flat vector; the rest are angles."""
        return np.r_[np.arange(2 * len(self.vertices)), self.offset_index]

    def split(self, flat):
        """``(vertex_cd (nv, 2), edge_b (ne,), edge_alpha (ne,))`` from the flat vector
        (any nuisance parameters after the features are ignored)."""
        nv, ne = len(self.vertices), len(self.edges)
        vertex_cd = flat[: 2 * nv].reshape(nv, 2)
        edge = flat[2 * nv : 2 * nv + 2 * ne].reshape(ne, 2)
        return vertex_cd, edge[:, 0], edge[:, 1]

    def join(self, vertex_cd, edge_b, edge_alpha):
        """The flat vector from its parts (inverse of :meth:`split`)."""
        return jnp.concatenate(
            [jnp.ravel(vertex_cd), jnp.ravel(jnp.stack([edge_b, edge_alpha], axis=-1))]
        )


def arrange(
    constraints, models, vertices, edges, vertex_of, edge_of, groups, noise_sd, fast=True
) -> Layout:
    """A :class:`Layout` from plain parts: what the likelihood needs, and nothing else.

    Parameters
    ----------
    constraints : tuple of str
        The constraint names, in the order of the flat vector's constraints.
    models : tuple of ConstraintModel
        Each constraint's model.
    vertices, edges : tuple of Feature
        The distinct features; a vertex carries (c, d), an edge (b, alpha).
    vertex_of, edge_of : sequence of int
        Each constraint's vertex and edge, as indices into ``vertices`` / ``edges``.
    groups : tuple of Group
        The samples of each state (each constraint's data set in independent mode).
    noise_sd : array_like, shape (4,)
        The measurement noise sd of (y, z, theta, delta), theta in radians.
    fast : bool
        Precompute the linear-form moments where every model has a linear form,
        which makes each evaluation a few small contractions (the same value as
        the general path to rounding).

    Returns
    -------
    Layout
    """
    noise_var = np.asarray(noise_sd, dtype=np.float64) ** 2
    batches = None
    if fast and all(model.linear_form is not None for model in models):
        batches = _batches(groups, models)
    return Layout(
        constraints=tuple(constraints),
        models=tuple(models),
        vertices=tuple(vertices),
        edges=tuple(edges),
        vertex_of=tuple(int(v) for v in vertex_of),
        edge_of=tuple(int(e) for e in edge_of),
        groups=tuple(groups),
        noise_var=noise_var,
        batches=batches,
    )


def _batches(groups, models) -> tuple[Batch, ...]:
    """Precompute the linear-form moments, samples of equal ``k`` side by side."""
    # ξ and ∂ξ/∂q of every model over all samples at once: one compilation per model.
    start = np.cumsum([0] + [len(g.q) for g in groups])
    where = {id(g): slice(a, b) for g, a, b in zip(groups, start[:-1], start[1:], strict=True)}
    every_q = np.concatenate([g.q for g in groups]) if groups else np.zeros((0, 4))
    forms = {m.linear_form.xi for m in models}
    moments = {xi: (map_rows(xi, every_q), map_rows(jacobian_in_q(xi), every_q)) for xi in forms}
    out = []
    for k in sorted({len(g.constraints) for g in groups}):
        order = sorted(
            (i for i, g in enumerate(groups) if len(g.constraints) == k),
            key=lambda i: groups[i].constraints,
        )
        members = [groups[i] for i in order]
        runs = []
        for g in members:
            if runs and runs[-1][0] == g.constraints:
                runs[-1][1] += len(g.q)
            else:
                runs.append([g.constraints, len(g.q)])
        xi, jac = [[] for _ in range(k)], [[] for _ in range(k)]
        for g in members:
            for j, m in enumerate(g.constraints):
                values, derivatives = moments[models[m].linear_form.xi]
                xi[j].append(values[where[id(g)]])  # (n, 5)
                jac[j].append(derivatives[where[id(g)]])  # (n, 5, 4)
        xi = np.stack([np.concatenate(x).T for x in xi])
        jac = np.stack([np.moveaxis(np.concatenate(x), 0, -1) for x in jac])
        out.append(
            Batch(
                runs=tuple((tuple(c), n) for c, n in runs),
                members=tuple(order),
                xi=np.ascontiguousarray(xi),
                jac=np.ascontiguousarray(jac),
            )
        )
    return tuple(out)


def constraint_params(layout: Layout, flat):
    """Every constraint's ``(b, c, d, e, f)`` (m, 5) from the flat parameter vector."""
    vertex_cd, edge_b, edge_alpha = layout.split(flat)
    cd = vertex_cd[np.asarray(layout.vertex_of)]
    b = edge_b[np.asarray(layout.edge_of)]
    alpha = edge_alpha[np.asarray(layout.edge_of)]
    return jnp.column_stack([b, cd[:, 0], cd[:, 1], jnp.cos(alpha), jnp.sin(alpha)])


def constraint_sd(layout: Layout, flat, cov) -> np.ndarray:
    """Sds of every constraint's ``(b, c, d, e, f)`` (m, 5) from a covariance of the flat
    vector, by the delta method through :func:`constraint_params` (``flat`` and ``cov``
    may include nuisance parameters after the features)."""
    flat = jnp.asarray(flat)
    jac = jax.jacfwd(lambda x: constraint_params(layout, x))(flat)
    jac = np.asarray(jac).reshape(-1, flat.shape[0])
    var = np.einsum("ij,jk,ik->i", jac, np.asarray(cov), jac)
    return np.sqrt(np.maximum(var, 0.0)).reshape(-1, 5)


def state_residual(phis, params):
    """``r(q)``: the φ of a state's constraints at one configuration, stacked (k,)."""

    def residual(q):
        return jnp.stack([phi(q, p) for phi, p in zip(phis, params, strict=True)])

    return residual


def noise_covariance(g, noise_var):
    r""":math:`G \Sigma G^\top` per sample: the covariance of k residuals to first order in
    the noise, (k, k, n), from their gradients G (k, 4, n) in q (sample axis last) and
    the noise variances :math:`\Sigma` (4,). The likelihood's two paths and the advice's
    information use it; FNS's weight matrix (the same product for the linear form's
    row, :mod:`cspace_bayes.fns`) keeps its own einsum for now, since this summation
    order moves its starts by rounding and, through them, the spindle's map digits.

    Examples
    --------
    >>> import numpy as np
    >>> g = np.array([[[1.0], [0.0], [2.0], [0.0]]])  # one residual, one sample
    >>> noise_covariance(g, np.array([1.0, 1.0, 0.25, 1.0]))[:, :, 0]
    array([[2.]])
    """
    return (g[:, None] * g[None, :] * noise_var[:, None]).sum(axis=2)


def _whiten(r, s):
    """:math:`L^{-1} r` with :math:`L L^\\top = s`, sample axis last: r (k, n), s (k, k, n).

    An unrolled Cholesky solve in elementwise arithmetic: for the k ≤ 4 of a
    planar task it vectorises over samples far better than a batched factorisation.
    """
    return whiten_logdet(r, s)[0]


def whiten_logdet(r, s):
    """:func:`_whiten`'s :math:`L^{-1} r` (n, k) and :math:`\\log\\det s` (n,), from one
    factorisation.

    Examples
    --------
    >>> import numpy as np
    >>> s = np.array([[[4.0]], ])  # one residual, one sample: variance 4
    >>> e, logdet = whiten_logdet(np.array([[2.0]]), s)
    >>> float(e[0, 0]), round(float(logdet[0]), 6)
    (1.0, 1.386294)
    """
    k = r.shape[0]
    chol = [[None] * k for _ in range(k)]
    out = []
    logdet = jnp.zeros(r.shape[1:])
    for i in range(k):
        for j in range(i + 1):
            acc = s[i, j]
            for m in range(j):
                acc = acc - chol[i][m] * chol[j][m]
            chol[i][j] = jnp.sqrt(acc) if i == j else acc / chol[j][j]
        logdet = logdet + 2.0 * jnp.log(chol[i][i])
        acc = r[i]
        for m in range(i):
            acc = acc - chol[i][m] * out[m]
        out.append(acc / chol[i][i])
    return jnp.stack(out, axis=-1), logdet


def _held(s, hold: bool):
    """``s`` held constant under differentiation when ``hold``."""
    return jax.lax.stop_gradient(s) if hold else s


def _group_whitened(phis, q, params, noise_var, hold=False):
    """Whitened residuals of one group from φ and JAX's ∂φ/∂q (any model)."""
    residual = state_residual(phis, params)
    r = jax.vmap(residual)(q)  # (n, k)
    g = jax.vmap(jax.jacfwd(residual))(q)  # (n, k, 4)
    return _whiten(r.T, _held(noise_covariance(jnp.moveaxis(g, 0, -1), noise_var), hold))


def _sample_betas(batch: Batch, betas_t) -> list:
    """Each slot's β per sample, k arrays (5, n), from ``betas_t`` (5, m) per constraint."""
    return [batch.slot_betas(betas_t, j) for j in range(batch.xi.shape[0])]


def _batch_gradients(batch: Batch, betas):
    r""":math:`G = \partial r/\partial q` of every sample of a batch, (k, 4, n), from
    the precomputed moments; ``betas`` each slot's β per sample (:func:`_sample_betas`)."""
    return jnp.stack([jnp.sum(batch.jac[j] * b[:, None], axis=0) for j, b in enumerate(betas)])


def _batch_whitened(batch: Batch, betas, noise_var, hold=False):
    """The same from the precomputed moments; ``betas`` as for :func:`_batch_gradients`."""
    r = jnp.stack([jnp.sum(batch.xi[j] * b, axis=0) for j, b in enumerate(betas)])
    g = _batch_gradients(batch, betas)
    return _whiten(r, _held(noise_covariance(g, noise_var), hold))


def _betas_t(layout: Layout, params):
    """Every constraint's linear-form coefficients β, (5, m): one vectorised call per
    distinct ``beta_from_params`` (two for the four built-in models), not one per
    constraint, which keeps the compiled functions small."""
    rows: dict = {}
    for i, model in enumerate(layout.models):
        rows.setdefault(model.linear_form.beta_from_params, []).append(i)
    order = np.concatenate([np.asarray(i) for i in rows.values()])
    betas = jnp.concatenate([jax.vmap(f)(params[np.asarray(i)]) for f, i in rows.items()])
    return betas[np.argsort(order)].T


def _group_residual(layout: Layout, group: Group, params):
    """``r(q)`` of one group's constraints (:func:`state_residual`)."""
    phis = tuple(layout.models[k].phi for k in group.constraints)
    return state_residual(phis, [params[k] for k in group.constraints])


@jax.jit
def state_gradients(layout: Layout, flat):
    r""":math:`G_i = \partial r_i/\partial q` of every sample, one array (n, k, 4) per
    group of ``layout.groups``, in that order, whichever path computes it (compiled
    once per layout's structure)."""
    params = constraint_params(layout, flat)
    if layout.batches is None:
        return [
            jax.vmap(jax.jacfwd(_group_residual(layout, group, params)))(jnp.asarray(group.q))
            for group in layout.groups
        ]
    betas_t = _betas_t(layout, params)
    out = [None] * len(layout.groups)
    for batch in layout.batches:
        g = _batch_gradients(batch, _sample_betas(batch, betas_t))
        start = 0
        for i in batch.members:
            n = layout.groups[i].q.shape[0]
            out[i] = jnp.moveaxis(g[:, :, start : start + n], -1, 0)
            start += n
    return out


def whitened_residuals(layout: Layout, flat, hold_covariance: bool = False):
    """Whitened residuals :math:`L_i^{-1} r_i`, a list of (n, k) arrays.

    One array per group, in the order of ``layout.groups`` (general path), or one
    per batch of equal ``k`` (fast path).

    Their squares sum to :math:`\\sum_i r_i^\\top (G_i \\Sigma G_i^\\top)^{-1} r_i`; at the
    truth each entry is N(0, 1) to first order. With ``hold_covariance`` the factor
    :math:`L_i` (:math:`L_i L_i^\\top = G_i\\Sigma G_i^\\top`) is held constant under
    differentiation, so that the Jacobian of the residuals is :math:`L_i^{-1} H_i`
    (:math:`H_i = \\partial r_i/\\partial\\text{params}`) and its Gram matrix is the
    Fisher information of :mod:`cspace_bayes.kcr`.
    """
    params = constraint_params(layout, flat)
    noise_var = jnp.asarray(layout.noise_var)
    if layout.batches is not None:
        betas_t = _betas_t(layout, params)
        return [
            _batch_whitened(batch, _sample_betas(batch, betas_t), noise_var, hold_covariance)
            for batch in layout.batches
        ]
    out = []
    for group in layout.groups:
        phis = tuple(layout.models[k].phi for k in group.constraints)
        p = [params[k] for k in group.constraints]
        out.append(_group_whitened(phis, jnp.asarray(group.q), p, noise_var, hold_covariance))
    return out


def log_likelihood(layout: Layout, flat, per_sample: bool = False):
    r"""First-order log-likelihood :math:`-\tfrac12 \sum_i r_i^\top (G_i\Sigma G_i^\top)^{-1} r_i`.

    Parameters
    ----------
    layout : Layout
    flat : jax.Array, shape (layout.size,)
    per_sample : bool
        Return the per-sample terms instead of the sum, one array for each array
        of :func:`whitened_residuals`.
    """
    terms = [-0.5 * jnp.sum(e**2, axis=1) for e in whitened_residuals(layout, flat)]
    if per_sample:
        return terms
    return sum(jnp.sum(t) for t in terms)


def squared_distances(layout: Layout, flat) -> list[np.ndarray]:
    r"""Each sample's squared Mahalanobis distance :math:`r_i^\top (G_i\Sigma G_i^\top)^{-1} r_i`
    to the intersection of its state's C-surfaces, one array (n,) per group of
    ``layout.groups``, in that order, whichever path computes it.

    At the truth, to first order, a sample of a ``k``-constraint state gives a
    :math:`\chi^2_k` variate.
    """
    terms = [np.asarray(t) for t in _squared_terms(layout, jnp.asarray(flat))]
    if layout.batches is None:
        return terms
    out = [None] * len(layout.groups)
    for batch, term in zip(layout.batches, terms, strict=True):
        start = 0
        for i in batch.members:
            n = len(layout.groups[i].q)
            out[i] = term[start : start + n]
            start += n
    return out


@jax.jit
def _squared_terms(layout: Layout, flat):
    """−2 × the per-sample log-likelihood terms, compiled (one pass, not op by op)."""
    return [-2.0 * t for t in log_likelihood(layout, flat, per_sample=True)]


def _batch_terms(batch: Batch, betas, noise_var):
    """The sum of a batch's log-likelihood terms from each sample's own β, (k, 5, n)."""
    return -0.5 * jnp.sum(_batch_whitened(batch, list(betas), noise_var) ** 2)


def _run_sums(batch, x):
    """``x`` (..., n) summed over each run of a batch, (runs, ...): any ``batch`` whose
    ``runs`` are (key, count) pairs (:class:`Batch`, :class:`~cspace_bayes.robust.RobustBlock`)."""
    ids = np.repeat(np.arange(len(batch.runs)), [count for _, count in batch.runs])
    return jax.ops.segment_sum(
        jnp.moveaxis(x, -1, 0), ids, num_segments=len(batch.runs), indices_are_sorted=True
    )


@jax.jit
def likelihood_derivatives(layout: Layout, flat):
    r"""The gradient and Hessian of :func:`log_likelihood` in the flat vector, fast path.

    Each sample's term depends on the flat vector only through the β of its state's
    k constraints (5k numbers), so its Hessian there is a 5k × 5k block; summed over
    the samples of each run and placed by the run's constraints, the blocks give the
    Hessian :math:`H_B` in every constraint's β, and

    .. math::

        \nabla^2_x \log L = J^\top H_B J + \sum_{a,m} g_{B,am}\,\nabla^2_x \beta_{am}(x),
        \qquad J = \partial\beta/\partial x,\ g_B = \partial\log L/\partial\beta,

    which costs 5k directional derivatives of each batch's gradient rather than one
    per entry of the flat vector (32 on the simulated spindle) of the whole.
    """
    if layout.batches is None:
        raise ValueError("likelihood_derivatives needs the fast path (layout.batches)")
    m = len(layout.constraints)
    noise_var = jnp.asarray(layout.noise_var)

    def betas_of(x):
        return _betas_t(layout, constraint_params(layout, x))  # (5, m)

    betas_t = betas_of(flat)
    grad_b = jnp.zeros((m, 5))
    hess_b = jnp.zeros((5 * m, 5 * m))  # row (constraint, coefficient), column likewise
    for batch in layout.batches:
        k = batch.xi.shape[0]
        betas = jnp.stack(_sample_betas(batch, betas_t))  # (k, 5, n)
        gradient = jax.grad(_batch_terms, argnums=1)

        def column(tangent, batch=batch, betas=betas, gradient=gradient):
            tangent = jnp.broadcast_to(tangent[:, :, None], betas.shape)
            return jax.jvp(lambda b: gradient(batch, b, noise_var), (betas,), (tangent,))[1]

        grad = gradient(batch, betas, noise_var)  # (k, 5, n)
        columns = jax.vmap(column)(jnp.eye(5 * k).reshape(5 * k, k, 5))  # (5k, k, 5, n)
        keys = np.asarray([key for key, _ in batch.runs])  # (runs, k) constraint indices
        runs = len(keys)
        grad_b = grad_b.at[keys.ravel()].add(_run_sums(batch, grad).reshape(runs * k, 5))
        # [run, slot, coefficient] of the column, then of the row; placed (row, column)
        h_run = _run_sums(batch, columns).reshape(runs, k, 5, k, 5).transpose(0, 3, 4, 1, 2)
        place = 5 * keys[:, :, None] + np.arange(5)  # (runs, k, 5) rows of hess_b
        hess_b = hess_b.at[place[:, :, :, None, None], place[:, None, None, :, :]].add(h_run)
    # in the order of jacfwd(betas_of): coefficient, then constraint
    grad_b = grad_b.T
    hess_b = hess_b.reshape(m, 5, m, 5).transpose(1, 0, 3, 2).reshape(5 * m, 5 * m)
    jac = jax.jacfwd(betas_of)(flat).reshape(5 * m, -1)  # (5m, size)
    curvature = jax.hessian(lambda x: jnp.sum(jax.lax.stop_gradient(grad_b) * betas_of(x)))(flat)
    hessian = jac.T @ hess_b @ jac + curvature
    return jac.T @ grad_b.reshape(-1), hessian
