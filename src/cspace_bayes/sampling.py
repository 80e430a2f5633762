r"""NUTS (numpyro) from the posterior mode, in whitened coordinates, in one block or two.

The sampler's coordinates are :math:`y = (c, d \text{ per vertex}; s, w \text{ per edge})`
with the normal angle :math:`\alpha = \alpha_0 + \tfrac{\pi}{2}\tanh w`: each line has
exactly one normal within a quarter-turn of the mode's :math:`\alpha_0`, so the sign
symmetry :math:`(b, e, f) \to (-b, -e, -f)` cannot split the chains, and the uniform prior
on lines becomes the density :math:`\propto 1 - \tanh^2 w`. The edge's offset is taken
at an anchor (:class:`Frame`): :math:`b = s + g_k(\bar q_k)`, where
:math:`\varphi_k = g_k - b` is the edge's constraint with the most samples and
:math:`\bar q_k` their mean configuration, so :math:`s = -\varphi_k(\bar q_k)`, what the
data fix best, nearly apart from the vertex and the normal. NUTS samples
:math:`z` with :math:`y = y_0 + L z`, :math:`L L^\top` the inverse Hessian of
:math:`-\log p(y)` at the mode (the Laplace covariance), so that the posterior is close
to N(0, I) wherever the Laplace approximation holds.

Where it does not hold, one NUTS over every parameter is slow and does not mix. A
constraint that its data do not determine (on the simulated spindle: g-5, c-13, c-15)
has a posterior that is a thin curved tube, bounded only by the prior along its length;
the Laplace approximation is off by orders of magnitude a tenth of an sd from the mode,
NUTS adapts a step size small enough for the tube, and every parameter's trajectories
run to the tree-depth cap. Such **loose** features (:func:`loose_features`: the log
density one Laplace sd along one of the feature's principal directions, in the plain
coordinates with b itself, is more than :data:`LOOSE_RATIO` times the Gaussian's ½ below
the mode; the anchored offset straightens a tube near the mode, where that profile
looks, but not along its length, so in the sampler's coordinates a tube could pass for
Gaussian) are sampled in a block of their own: numpyro's ``Gibbs`` alternates a NUTS
transition of the other features given the loose ones with one of the loose features
given the rest (Metropolis-within-Gibbs: each kernel leaves its conditional invariant,
so the pair leaves the posterior invariant), each kernel adapting its own step size and
dense mass matrix, each block whitened by the Laplace covariance of its conditional. The
rest then takes the steps that its near-Gaussian conditional allows. The loose block's
kernel evaluates only the terms of the log density that its coordinates move (the
likelihood of the states with a constraint that moves with a loose feature, the prior
and the Jacobian): the states without one are most of the data, and their likelihood is
a constant of its conditional.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jax.sharding import Mesh, PartitionSpec
from numpyro.distributions import constraints
from numpyro.infer import MCMC, NUTS, Gibbs

from cspace_bayes.likelihood import Layout, constraint_params, log_likelihood
from cspace_bayes.posterior import Mode, log_posterior, log_prior, saddle_free

__all__ = [
    "CHAIN_METHODS",
    "LOOSE_RATIO",
    "LOOSE_TREE_DEPTH",
    "TARGET_ACCEPT",
    "Coordinates",
    "Frame",
    "Samples",
    "Whitening",
    "chain_devices",
    "coordinates",
    "feature_names",
    "loose_features",
    "make_frame",
    "moving_constraints",
    "profile_ratios",
    "run_nuts",
    "spread_chains",
    "whitened_model",
    "whitening",
]

#: A feature is loose when the log density one Laplace sd from the mode along one of
#: its principal directions, in the plain coordinates (the offset b itself, not the
#: anchored s), falls by more than this many times the Gaussian's ½. On the
#: simulated spindle (seeds 0–3, 23, 84) the features of g-5, c-13 and c-15 give
#: 1.6e3 to 1.5e9 and every other feature 1 to 5.8.
LOOSE_RATIO = 100.0
#: Tree depth of the loose block's NUTS (trajectories of at most 2**7 - 1 = 127 steps).
#: The loose chains mix slowly, and the determined constraints that share states with
#: them follow where they sit; depth 7 is the smallest at which those stayed at
#: R-hat <= 1.01 on the simulated spindle's seeds 0-19 (depth 5 did not), at 1.4 times
#: the time (docs/lab/2026-12-model-record.md, "Anchored offsets").
LOOSE_TREE_DEPTH = 7
#: The acceptance rate that the main block's step size is adapted to (numpyro's default
#: is 0.8). A couple of sds out from the mode the main block's curvature rises (15-40
#: times its value at the mode, measured at divergent transitions), and a leapfrog step
#: longer than 2/sqrt(curvature) diverges there: a high target gives the shorter steps
#: that stay stable (0.8 left tens of divergences per fit, 0.98 none on the spindle's
#: seeds 0-19; docs/lab/2026-12-model-record.md, "Sampling the loose features apart").
TARGET_ACCEPT = 0.98
#: The values of ``run_nuts``'s ``chain_method``.
CHAIN_METHODS = ("parallel", "vectorized")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Frame:
    r"""What maps the sampler's coordinates y to the flat vector, beside y itself.

    An edge's coordinates are :math:`(s, w)`: the normal angle
    :math:`\alpha = \alpha_0 + \tfrac{\pi}{2}\tanh w` and the offset at its anchor,

    .. math::

        b = s + g_k(\bar q_k;\ c, d, \alpha), \qquad \varphi_k = g_k - b,

    where k (``anchor_of``) is the constraint on the edge with the most samples and
    :math:`\bar q_k` (``anchor_q``) their mean configuration: :math:`s = -\varphi_k(\bar
    q_k)`. Every built-in model has this form, and for any model ``phi`` the map is
    :math:`b = s + \varphi_k(\bar q_k; 0, c, d, e, f)`. Why: on narrow data the data fix
    :math:`\varphi_k` near :math:`\bar q_k` to the noise over √n, but not the vertex
    along its lever arm nor the normal exactly; with b itself as the coordinate, moving
    either moves b with it (:math:`b \approx (e, f) \cdot (A + R(\theta)(c, d))` at
    :math:`\bar q_k`), a thin tube that turns as the normal turns. At the anchor the
    offset is nearly apart from them. The map is triangular with unit diagonal (b is s
    plus a function of the other coordinates), so its Jacobian determinant is 1. An
    edge whose constraints have no samples keeps :math:`s = b` (``anchor_of`` -1).
    """

    alpha0: jax.Array  # (edges,)
    anchor_q: jax.Array  # (edges, 4)
    anchor_of: tuple[int, ...] = dataclasses.field(metadata={"static": True})


def make_frame(layout: Layout, alpha0, anchored: bool = True) -> Frame:
    """The frame of ``layout`` with the mode's normal angles ``alpha0``.

    Each edge is anchored at the mean configuration of the samples of its constraint
    with the most samples (the first of them on a tie); with ``anchored`` false none is
    (the offset b itself is the coordinate, for comparison).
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
    return Frame(jnp.asarray(alpha0), jnp.asarray(anchor_q), tuple(anchor_of))


def _anchor_offsets(layout: Layout, frame: Frame, vertex_cd, alpha):
    r""":math:`g_k(\bar q_k)` of each edge's anchor (0 where it has none), (edges,)."""
    offsets = []
    for e, k in enumerate(frame.anchor_of):
        if k < 0:
            offsets.append(jnp.zeros(()))
            continue
        c, d = vertex_cd[layout.vertex_of[k]]
        params = jnp.stack([0.0, c, d, jnp.cos(alpha[e]), jnp.sin(alpha[e])])
        offsets.append(layout.models[k].phi(frame.anchor_q[e], params))
    return jnp.stack(offsets) if offsets else jnp.zeros(0)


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


def _flat_from_y(layout: Layout, y, frame: Frame):
    nv = len(layout.vertices)
    edge = y[2 * nv :].reshape(-1, 2)
    alpha = frame.alpha0 + 0.5 * math.pi * jnp.tanh(edge[:, 1])
    vertex_cd = y[: 2 * nv].reshape(nv, 2)
    b = edge[:, 0] + _anchor_offsets(layout, frame, vertex_cd, alpha)
    return layout.join(vertex_cd, b, alpha)


def _log_jacobian(layout: Layout, y):
    """log |dα/dw| summed over the edges, up to a constant."""
    w = y[2 * len(layout.vertices) :].reshape(-1, 2)[:, 1]
    return jnp.sum(jnp.log1p(-(jnp.tanh(w) ** 2)))


def _log_density_y(layout: Layout, y, frame: Frame, length_scale):
    flat = _flat_from_y(layout, y, frame)
    return log_posterior(layout, flat, length_scale) + _log_jacobian(layout, y)


# Jitted, so that NUTS traces and batches the density once rather than at every use.
_log_density_y_jit = jax.jit(_log_density_y, static_argnums=3)
_log_density_rows = jax.jit(jax.vmap(_log_density_y, (None, 0, None, None)), static_argnums=3)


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
    nv = len(layout.vertices)
    vertex_cd, _, alpha0 = layout.split(jnp.asarray(mode.flat))
    frame = make_frame(layout, alpha0, anchored)
    angles = np.arange(2 * nv + 1, layout.size, 2)
    scale = np.ones(layout.size)
    scale[angles] = 0.5 * math.pi
    hessian = scale[:, None] * np.asarray(mode.hessian, dtype=np.float64) * scale[None, :]
    hessian[angles, angles] += 2.0
    y0 = np.asarray(mode.flat, dtype=np.float64).copy()
    y0[angles] = 0.0
    y0[2 * nv :: 2] -= np.asarray(_anchor_offsets(layout, frame, vertex_cd, alpha0))

    def unanchored(y):  # y -> (c, d; b, w)
        return _flat_from_y(layout, y, frame).at[angles].set(y[angles])

    jac = np.asarray(jax.jacfwd(unanchored)(jnp.asarray(y0)))
    return Coordinates(y0=y0, frame=frame, hessian=jac.T @ hessian @ jac)


def feature_names(layout: Layout) -> list[str]:
    """``"vertex NAME"`` then ``"edge NAME"``, in the order of the flat vector."""
    return [f"vertex {f.name}" for f in layout.vertices] + [f"edge {f.name}" for f in layout.edges]


def _inverse_root(hessian, length_scale: float) -> np.ndarray:
    r"""A square root :math:`M` of the inverse of a Hessian, :math:`M M^\top = H^{-1}`.

    From the eigendecomposition, each curvature taken as its absolute value (as in the
    saddle-free Newton step: a point short of the mode can hold a direction of negative
    curvature, seed 12 of the simulated spindle one of −3e5) and floored at the
    prior's 1/L², which bounds every length. No Cholesky factorisation: with
    curvatures from 1 to 5e17 (that seed again) the inverse is not numerically
    positive definite, while its eigenvector form is exact.
    """
    values, vectors = saddle_free(hessian, 1.0 / length_scale**2)
    return vectors / np.sqrt(values)


def _covariance(hessian, length_scale: float) -> np.ndarray:
    """The inverse of a Hessian, as :func:`_inverse_root` treats it."""
    root = _inverse_root(hessian, length_scale)
    return root @ root.T


def profile_ratios(layout: Layout, coords: Coordinates, length_scale: float) -> np.ndarray:
    r"""How far from Gaussian the posterior is along each feature, (features,).

    For each feature (a vertex's (c, d), an edge's (b, w)) and each principal direction
    :math:`u` of its Laplace marginal covariance :math:`S_{ff}`, the point
    :math:`y_0 + S_{\cdot f} S_{ff}^{-1}\delta` with :math:`\delta = \pm\sqrt{\lambda} u`
    (the feature one marginal sd off, every other coordinate at its Laplace conditional
    mean) has, under the Laplace approximation, a log density ½ below the mode's. The
    ratio is the largest actual fall over the four points divided by ½: 1 where the
    Laplace approximation holds.
    """
    cov = _covariance(coords.hessian, length_scale)
    points = []
    for f in range(len(layout.vertices) + len(layout.edges)):
        slots = np.array([2 * f, 2 * f + 1])
        block = cov[np.ix_(slots, slots)]
        values, vectors = np.linalg.eigh(block)
        for j in range(2):
            for sign in (-1.0, 1.0):
                delta = sign * math.sqrt(values[j]) * vectors[:, j]
                points.append(coords.y0 + cov[:, slots] @ np.linalg.solve(block, delta))
    frame = coords.frame
    top = float(_log_density_y_jit(layout, jnp.asarray(coords.y0), frame, length_scale))
    points = jnp.asarray(np.array(points))
    values = np.asarray(_log_density_rows(layout, points, frame, length_scale))
    fall = np.where(np.isfinite(values), top - values, np.inf)
    return (fall / 0.5).reshape(-1, 4).max(axis=1)


def loose_features(layout: Layout, coords: Coordinates, length_scale: float) -> tuple[int, ...]:
    """Features whose :func:`profile_ratios` exceed :data:`LOOSE_RATIO`.

    Indices into ``vertices + edges`` of the layout (vertices first). :func:`run_nuts`
    passes the plain coordinates (``coordinates(..., anchored=False)``): the anchored
    offsets straighten a tube near the mode, where the one-sd profile looks, but not
    along its length, so in them a tube can pass for Gaussian (docs/lab/2026-12-model-record.md).
    """
    ratios = profile_ratios(layout, coords, length_scale)
    return tuple(int(f) for f in np.flatnonzero(ratios > LOOSE_RATIO))


class Whitening(NamedTuple):
    r"""Blocks of coordinates, each whitened by its conditional Laplace covariance.

    :math:`y = y_0 + \sum_j P_j L_j z_j`, with :math:`P_j` placing block j's coordinates
    ``blocks[j]`` and :math:`L_j L_j^\top = (H_{jj})^{-1}` (:func:`_inverse_root`), :math:`H`
    the Hessian of :math:`-\log p(y)` at the mode. With one block this is the plain
    Laplace whitening.
    """

    y0: jax.Array
    frame: Frame
    blocks: tuple  # index arrays into y
    chols: tuple


def whitening(coords: Coordinates, blocks, length_scale: float) -> Whitening:
    """The whitening of ``coords`` for the given ``blocks`` (index arrays into y)."""
    chols = []
    for index in blocks:
        chols.append(jnp.asarray(_inverse_root(coords.hessian[np.ix_(index, index)], length_scale)))
    return Whitening(
        y0=jnp.asarray(coords.y0),
        frame=coords.frame,
        blocks=tuple(jnp.asarray(i) for i in blocks),
        chols=tuple(chols),
    )


def _y(white: Whitening, zs):
    y = white.y0
    for index, chol, z in zip(white.blocks, white.chols, zs, strict=True):
        y = y.at[index].add(chol @ z)
    return y


SITES = ("z", "z_loose")


def _blocked_log_density(layouts, white: Whitening, zs, length_scale, conditional=False):
    """The log density at whitened coordinates ``zs``, one array per block.

    With two blocks, ``layouts`` holds the groups without and with a constraint that
    moves with a loose feature (:func:`moving_constraints`; the same features: one
    flat vector serves both). ``conditional`` keeps only the terms that vary with the
    loose block's coordinates: the likelihood of the groups with such a constraint, the
    prior and the angle map's Jacobian. The likelihood of the other groups uses none of
    the loose coordinates, so given the main block it is a constant; the loose block's
    conditional is the same without it, and its kernel never computes it.
    """
    y = _y(white, zs)
    if len(layouts) == 1:
        return _log_density_y(layouts[0], y, white.frame, length_scale)
    main, loose = layouts
    flat = _flat_from_y(main, y, white.frame)
    value = log_likelihood(loose, flat) + log_prior(main, flat, length_scale)
    value = value + _log_jacobian(main, y)
    if not conditional:
        value = value + log_likelihood(main, flat)
    return value


_blocked_log_density_jit = jax.jit(_blocked_log_density, static_argnums=(3, 4))


def whitened_model(layouts: tuple, white: Whitening, length_scale: float, conditional=False):
    r"""The posterior as a numpyro model in whitened coordinates, one site per block.

    Sites ``z`` (and ``z_loose`` with two blocks) have an improper flat base measure;
    the whole log density enters as one ``numpyro.factor``. ``layouts`` holds the
    layout (one block) or the layouts of the states without and with a constraint
    that moves with a loose feature (two blocks); the data travel in them, model
    arguments. With ``conditional`` (two blocks), the density lacks the likelihood of
    the states without such a constraint: the loose block's conditional, up to a
    constant (:func:`_blocked_log_density`).
    """
    zs = [
        numpyro.sample(
            name, dist.ImproperUniform(constraints.real_vector, (), event_shape=(len(index),))
        )
        for name, index in zip(SITES, white.blocks, strict=False)
    ]
    density = _blocked_log_density_jit(layouts, white, zs, length_scale, conditional)
    numpyro.factor("log_density", density)


class _ConditionalNUTS(NUTS):
    """A NUTS block of numpyro's ``Gibbs`` that runs on a model of its own conditional.

    ``Gibbs`` builds every block on one model and conditions it on the sites that the
    block does not own (``wrap_model``); this kernel is built on that model, for the
    check, and binds the wrapper to ``conditional`` instead: a model with the same sites
    whose log density differs from the model's by a term that is constant in this
    block's sites, which the kernel then never computes.
    """

    def __init__(self, model, conditional, **settings):
        super().__init__(model, **settings)
        self._conditional = conditional
        self._settings = settings

    def wrap_model(self, wrapper):
        return NUTS(wrapper(self._conditional), **self._settings)


class Samples(NamedTuple):
    """Draws of every constraint's parameters and NUTS's per-draw statistics.

    ``stats`` holds ``diverging``, ``energy``, ``n_steps``, ``acceptance_rate``
    (chain, draw) of the main block's NUTS and, when some features were sampled in a
    block of their own, the same with the prefix ``loose_`` for that block.
    ``loose_features`` names those features and ``loose_constraints`` the
    constraints that move with them (:func:`moving_constraints`).
    """

    params: np.ndarray  # (chain, draw, m, 5)
    stats: dict  # name -> (chain, draw)
    loose_features: tuple[str, ...] = ()
    loose_constraints: tuple[str, ...] = ()


@jax.jit
def _draw_params(zs, white: Whitening, layout: Layout):
    """Every constraint's (b, c, d, e, f) (chain, draw, m, 5) from whitened draws."""

    def one(*z):
        return constraint_params(layout, _flat_from_y(layout, _y(white, z), white.frame))

    return jax.vmap(jax.vmap(one))(*zs)


class _Progress:
    """A progress bar over the iterations of chains run in lockstep under ``jax.vmap``.

    numpyro's own bar cannot run there (its callback sits inside a ``cond``, which
    ``vmap`` refuses); the ticking kernels call :meth:`tick` once per chain and
    iteration instead, from one thread per device when the chains are spread over
    several.
    """

    def __init__(self, total: int, chains: int):
        from tqdm.auto import tqdm

        self.bar = tqdm(total=total, desc="sampling (warm-up, then draws)")
        self.chains = chains
        self.calls = 0
        self.lock = threading.Lock()

    def tick(self, _):
        with self.lock:
            self.calls += 1
            if self.calls % self.chains == 0:
                self.bar.update(1)


class _Ticking:
    """A kernel mixin that calls ``tick`` (when set) after every transition."""

    tick = None

    def sample(self, state, model_args, model_kwargs):
        state = super().sample(state, model_args, model_kwargs)
        if self.tick is not None:
            jax.debug.callback(self.tick, jax.tree.leaves(state.z)[0])
        return state


class _TickingGibbs(_Ticking, Gibbs):
    """numpyro's ``Gibbs``, ticking."""


class _TickingNUTS(_Ticking, NUTS):
    """numpyro's ``NUTS``, ticking."""


def chain_devices(chains: int, devices: int) -> int:
    """How many of ``devices`` host devices the chains are spread over: the most that
    share ``chains`` evenly (1: every chain on one device)."""
    return max(d for d in range(1, min(chains, devices) + 1) if chains % d == 0)


def spread_chains(devices: int):
    """A numpyro chain method: the chains split evenly over the first ``devices`` host
    devices, each running its share in lockstep (``jax.shard_map`` of ``jax.vmap``).

    On the CPU each host device has a thread of its own, so this uses as many cores.
    numpyro's own ``"parallel"`` (``jax.pmap``, one chain per device) was measured here
    (jax 0.12.1, numpyro 0.22) to grow the process's memory by about 250 kB per
    leapfrog step and chain; this does not (docs/lab/2026-12-model-record.md, "Pipeline").
    """
    mesh = Mesh(np.array(jax.devices()[:devices]), ("chain",))

    def transform(fn):
        spec = PartitionSpec("chain")
        # check_vma off: numpyro's loops start some carried values from constants, which
        # shard_map's type check takes for replicated, and make them per chain.
        mapped = jax.shard_map(
            jax.vmap(fn), mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False
        )
        return jax.jit(mapped)

    return transform


def _split(layout: Layout, frame: Frame, loose: tuple[int, ...]):
    """Coordinate blocks and layouts for the loose features ``loose``.

    Returns ``(blocks, layouts, loose constraint indices)``: the main block and the
    loose one (y indices), the layout of the groups without a constraint that moves
    with a loose feature (:func:`moving_constraints`) and that of the groups with one.
    """
    loose_slots = np.array([2 * f + j for f in loose for j in (0, 1)])
    main_slots = np.setdiff1d(np.arange(layout.size), loose_slots)
    uses = moving_constraints(layout, frame, loose)
    with_loose = tuple(g for g in layout.groups if set(g.constraints) & set(uses))
    without = tuple(g for g in layout.groups if not set(g.constraints) & set(uses))
    layouts = (layout.with_groups(without), layout.with_groups(with_loose))
    return (main_slots, loose_slots), layouts, uses


def run_nuts(
    layout: Layout,
    mode: Mode,
    length_scale: float,
    *,
    seed: int,
    chains: int,
    draws: int,
    warmup: int,
    max_tree_depth: int = 10,
    chain_method: str = "parallel",
    progress: bool = False,
    loose: tuple[int, ...] | None = None,
) -> Samples:
    """Sample the posterior with numpyro's NUTS in whitened coordinates, from the mode.

    Every chain starts at the mode; the dense mass matrix is adapted from the
    identity, which the whitening makes a good first guess. ``max_tree_depth``
    bounds a trajectory at 2**depth leapfrog steps (numpyro's default, 10).
    Features that :func:`loose_features` finds in the plain coordinates (or the
    feature indices ``loose``, vertices first, when given) are sampled in a block of
    their own, with trees of depth at most :data:`LOOSE_TREE_DEPTH`; both blocks
    sample in the anchored coordinates (:class:`Frame`; see the module's text).

    ``chain_method``: ``"parallel"`` (the default) spreads the chains over the
    host devices (:func:`spread_chains`; as many as share the chains evenly,
    :func:`chain_devices`), each device running its share in lockstep;
    ``"vectorized"`` runs every chain in lockstep on one device. On the CPU JAX
    has one device unless told otherwise before it starts (the command line does
    that; from Python, :func:`cspace_bayes.xla_flags.spread_over_cores` before the
    first JAX computation); with one device, ``"parallel"`` is
    ``"vectorized"``. Both give draws of the same posterior, but not the same
    draws (the arithmetic of 2 chains in lockstep and of 4 rounds differently).
    """
    if chain_method not in CHAIN_METHODS:
        raise ValueError(f"chain_method must be one of {CHAIN_METHODS}, not {chain_method!r}")
    coords = coordinates(layout, mode)
    if loose is None:
        plain = coordinates(layout, mode, anchored=False)
        loose = loose_features(layout, plain, length_scale)
    loose = tuple(loose)
    every = len(layout.vertices) + len(layout.edges)
    if loose and len(loose) < every:
        blocks, layouts, uses = _split(layout, coords.frame, loose)
    else:
        loose, uses = (), []
        blocks, layouts = (np.arange(layout.size),), (layout,)
    white = whitening(coords, blocks, length_scale)
    devices = 1
    if chain_method == "parallel":
        devices = chain_devices(chains, jax.local_device_count())
    if devices > 1:
        method = spread_chains(devices)
    elif loose:
        method = jax.vmap  # Gibbs initialises one chain per random key
    else:
        method = "vectorized"
    bar = None
    if progress and chains > 1 and callable(method):
        bar = _Progress(warmup + draws, chains)  # numpyro shows none under a callable
    settings = {"dense_mass": True, "max_tree_depth": max_tree_depth}
    if loose:
        main_kernel = NUTS(whitened_model, target_accept_prob=TARGET_ACCEPT, **settings)
        settings["max_tree_depth"] = min(max_tree_depth, LOOSE_TREE_DEPTH)
        conditional = functools.partial(whitened_model, conditional=True)
        loose_kernel = _ConditionalNUTS(whitened_model, conditional, **settings)
        kernel = _TickingGibbs([(main_kernel, [SITES[0]]), (loose_kernel, [SITES[1]])])
    else:
        kernel = _TickingNUTS(whitened_model, target_accept_prob=TARGET_ACCEPT, **settings)
    if bar is not None:
        kernel.tick = bar.tick
    mcmc = MCMC(
        kernel,
        num_warmup=warmup,
        num_samples=draws,
        num_chains=chains,
        chain_method=method,
        progress_bar=progress and bar is None,
    )
    sites = SITES[: len(blocks)]
    shape = (chains,) if chains > 1 else ()
    init = {name: jnp.zeros((*shape, len(i))) for name, i in zip(sites, blocks, strict=True)}
    fields = ("diverging", "energy", "num_steps", "accept_prob")
    if loose:
        extra = tuple(f"block_states.{j}.{name}" for j in (0, 1) for name in fields)
    else:
        extra = fields
    with warnings.catch_warnings():
        # Under a callable chain method numpyro's collection loop cannot reuse the buffers
        # it donates to XLA; a lost optimisation, not a fault.
        warnings.filterwarnings("ignore", message="Some donated buffers were not usable")
        mcmc.run(
            jax.random.PRNGKey(seed),
            layouts,
            white,
            length_scale,
            init_params=init,
            extra_fields=extra,
        )
    z = mcmc.get_samples(group_by_chain=True)
    if bar is not None:
        bar.bar.close()
    params = _draw_params(tuple(z[name] for name in sites), white, layout)
    got = mcmc.get_extra_fields(group_by_chain=True)
    names = {"diverging": "diverging", "energy": "energy", "num_steps": "n_steps"}
    names["accept_prob"] = "acceptance_rate"
    stats = {}
    for j, prefix in enumerate(("", "loose_")[: len(blocks)]):
        for field in fields:
            key = f"block_states.{j}.{field}" if loose else field
            stats[prefix + names[field]] = np.asarray(got[key])
    features = feature_names(layout)
    return Samples(
        params=np.asarray(params),
        stats=stats,
        loose_features=tuple(features[f] for f in loose),
        loose_constraints=tuple(layout.constraints[k] for k in uses),
    )
