r"""The robust likelihood: each sample explained by its labelled state, by the state across
its nearest transition, or by neither (a glitch), with the noise's scale inferred.

Contact recognition lags at transitions, and trackers glitch. Per sample :math:`q_i`,
in the coordinates whitened by the task's stated noise :math:`\Sigma_0`, the robust
likelihood is a mixture of three parts, each sample marginalised over them (no
discrete variable is sampled, so NUTS and the mode search see a smooth density):

.. math::

    p(q_i) = w_1\, f_{s_i}(q_i) + w_2\, f_{a_i}(q_i) + w_3\, f_\varnothing,

- :math:`f_{s_i}`: explained by its labelled state :math:`s_i` (the first-order
  errors-in-variables term of :mod:`cspace_bayes.likelihood`);
- :math:`f_{a_i}`: explained by the *alternative* state :math:`a_i`, the state of the
  same demonstration across the sample's nearest transition, for samples within
  :data:`ALTERNATIVE_WINDOW` samples of it (:func:`alternative_labels`). Label lag
  carries the previous state's label a few samples into the next state, and early
  recognition the reverse; either way the sample's true state is the one across its
  nearest transition, so one alternative per sample covers both. Samples farther from
  a transition have none, and their weights :math:`(w_1, w_3)` are renormalised;
- :math:`f_\varnothing`: a glitch, uniform over the data's box.

A state of :math:`k` constraints is a manifold of dimension :math:`4 - k`. With the
sample's true configuration uniform along it and the noise :math:`N(0, \Sigma)`,
:math:`\Sigma = S \Sigma_0 S` (:math:`S` the noise scales), the first-order density in
the whitened coordinates is

.. math::

    \log f_s(q) = -(4 - k)\log W - \tfrac k2 \log 2\pi - \tfrac12 D^2(q; \Sigma)
                  - \tfrac12 \log\frac{|G \Sigma G^\top|}{|G \Sigma_0 G^\top|},

with :math:`D^2 = r^\top (G\Sigma G^\top)^{-1} r` the squared Mahalanobis distance to
the manifold (:func:`~cspace_bayes.likelihood.squared_distances`) and :math:`W` the
data box's width per coordinate in noise sds (the geometric mean over the coordinates
that the models use, :func:`log_width`). The glitch density is :math:`W^{-4}`, the
free state's too. The log-determinant ratio is that of the noise projected on the
manifold's normals, :math:`|N^\top S^2 N|`: it is bounded when two constraints of a
state become dependent, and zero at the stated noise, where the robust likelihood's
first part is today's plain one up to a constant. Each state's surfaces thus cost
:math:`\log W - \tfrac12\log 2\pi` per constraint over a glitch: the more specific
explanation wins where both fit.

Priors: the weights :math:`w \sim \mathrm{Dirichlet}(` :data:`WEIGHT_PRIOR` :math:`)`,
sampled as :math:`w = \mathrm{softmax}(0, \eta_2, \eta_3)` (density
:math:`\prod_c w_c^{\alpha_c}` in η); each inferred noise scale
:math:`\log s_j \sim N(0,` :data:`SCALE_PRIOR_SD` :math:`^2)`. The nuisance parameters
follow the features in the flat parameter vector: the inferred :math:`\log s_j` in the
order (y, z, θ, δ), then :math:`\eta_2, \eta_3`.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from cspace_bayes.likelihood import (
    Layout,
    _betas_t,
    _run_sums,
    constraint_params,
    log_likelihood,
    noise_covariance,
    whiten_logdet,
)
from cspace_bayes.rows import jacobian_in_q, map_rows

__all__ = [
    "ALTERNATIVE_WINDOW",
    "COMPONENTS",
    "SCALE_PRIOR_SD",
    "WEIGHT_PRIOR",
    "Robust",
    "RobustBlock",
    "RobustSamples",
    "alternative_contains_label",
    "alternative_labels",
    "component_terms",
    "explained_layout",
    "initial_nuisance",
    "label_explained",
    "likelihood_and_responsibilities",
    "log_width",
    "model_log_likelihood",
    "nuisance_log_prior",
    "nuisance_values",
    "responsibilities",
    "robust_derivatives",
    "robust_samples",
]

#: The three parts of the mixture, in order.
COMPONENTS = ("label", "alternative", "glitch")
#: Dirichlet concentration of the weights (label, alternative, glitch): a prior mean of
#: 96 % explained by the label, and a weight of one sample each for the other parts.
WEIGHT_PRIOR = (48.0, 1.0, 1.0)
#: How many samples from a transition a sample may be explained by the state across it:
#: label lag of contact recognition is a few samples (at 120 Hz, 0.1 s is 12 samples).
ALTERNATIVE_WINDOW = 12
#: Prior sd of each inferred log noise scale: a stated noise 1.35 times too small or
#: too large is one prior sd off.
SCALE_PRIOR_SD = 0.3


@dataclasses.dataclass(frozen=True)
class Robust:
    r"""The robust likelihood's settings (static: hashable, part of a layout's structure).

    Attributes
    ----------
    mixture : bool
        Whether samples may be explained by their alternative state or be glitches.
    scales : tuple of bool, length 4
        Which of the (y, z, θ, δ) noise scales are inferred (the rest stay at 1).
    log_width : float
        :math:`\log W`, the data box's width per coordinate in noise sds (:func:`log_width`).
    """

    mixture: bool
    scales: tuple[bool, bool, bool, bool]
    log_width: float

    @property
    def size(self) -> int:
        """How many nuisance parameters: one per inferred scale, two for the weights."""
        return sum(self.scales) + 2 * self.mixture


def log_width(q: np.ndarray, noise_sd: np.ndarray, used: np.ndarray) -> float:
    """:math:`\\log W`: the mean over the ``used`` coordinates of the log of the data's
    range in noise sds (each range at least one sd).

    Examples
    --------
    >>> q = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.1, 0.0, 0.0]])
    >>> round(log_width(q, np.array([0.001, 0.001, 0.01, 1.0]), np.array([0, 1, 2])), 4)
    3.8376
    """
    span = np.ptp(q[:, used], axis=0) / noise_sd[used]
    return float(np.mean(np.log(np.maximum(span, 1.0))))


def alternative_labels(
    demo: np.ndarray, state: np.ndarray, window: int = ALTERNATIVE_WINDOW
) -> np.ndarray:
    """Each sample's alternative state: the label across its nearest transition in its
    demonstration, or ``""`` where that transition is more than ``window`` samples away
    or the demonstration never changes state.

    Samples must be ordered by demonstration, then time. A sample as far from the
    transition before it as from the one after takes the one after (label lag carries a
    label forward).

    Examples
    --------
    >>> demo = np.array(["a"] * 6 + ["b"] * 2)
    >>> state = np.array(["1", "1", "1", "2", "2", "3", "4", "4"])
    >>> alternative_labels(demo, state).tolist()
    ['2', '2', '2', '1', '3', '2', '', '']
    >>> alternative_labels(demo, state, window=1).tolist()
    ['', '', '2', '1', '3', '2', '', '']
    """
    demo, state = np.asarray(demo, dtype=str), np.asarray(state, dtype=str)
    n = len(state)
    out = np.full(n, "", dtype=object)
    change = np.r_[True, (demo[1:] != demo[:-1]) | (state[1:] != state[:-1])]
    starts = np.flatnonzero(change)
    ends = np.r_[starts[1:], n]
    for r, (a, b) in enumerate(zip(starts, ends, strict=True)):
        before = r > 0 and demo[starts[r - 1]] == demo[a]
        after = r + 1 < len(starts) and demo[starts[r + 1]] == demo[a]
        if not (before or after):
            continue
        position = np.arange(a, b)
        to_start, to_end = position - a + 1, b - position
        take_after = (to_end <= to_start) if (before and after) else np.full(b - a, after)
        near = np.where(take_after, to_end, to_start) <= window
        across = np.where(take_after, state[b] if after else "", state[a - 1] if before else "")
        out[a:b] = np.where(near, across, "")
    return out.astype(str)


def _nuisance(spec: Robust, tail):
    """The log noise scales (4,) and log weights (3,) from the free nuisance vector."""
    inferred = np.flatnonzero(spec.scales)
    log_scale = jnp.zeros(4).at[inferred].set(tail[: len(inferred)])
    if spec.mixture:
        eta = tail[len(inferred) : len(inferred) + 2]
        log_w = jax.nn.log_softmax(jnp.concatenate([jnp.zeros(1), eta]))
    else:
        log_w = jnp.array([0.0, -jnp.inf, -jnp.inf])
    return log_scale, log_w


def _free_tail(layout: Layout, x):
    """The nuisance vector the terms use: the flat vector's tail, or ``layout.nuisance``
    where they are held fixed."""
    return x[layout.size :] if layout.nuisance is None else jnp.asarray(layout.nuisance)


def nuisance_values(layout: Layout, x):
    """The log noise scales (4,) and log weights (3,) from the flat vector's tail, or
    from ``layout.nuisance`` where they are held fixed."""
    return _nuisance(layout.robust, _free_tail(layout, x))


def initial_nuisance(spec: Robust) -> np.ndarray:
    """The nuisance parameters' start: the stated noise, and the weights' prior mean."""
    alpha = np.asarray(WEIGHT_PRIOR)
    eta = np.log(alpha[1:] / alpha[0]) if spec.mixture else np.zeros(0)
    return np.concatenate([np.zeros(sum(spec.scales)), eta])


def nuisance_log_prior(layout: Layout, x):
    """Log prior density of the free nuisance parameters (0 where they are fixed)."""
    if layout.nuisance is not None:
        return 0.0
    spec = layout.robust
    log_scale, log_w = nuisance_values(layout, x)
    value = -0.5 * jnp.sum((log_scale[np.flatnonzero(spec.scales)] / SCALE_PRIOR_SD) ** 2)
    if spec.mixture:
        value = value + jnp.sum(jnp.asarray(WEIGHT_PRIOR) * log_w)
    return value


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RobustBlock:
    r"""Samples side by side, those of the same two states in runs, as
    :class:`~cspace_bayes.likelihood.Batch` keeps them for the plain likelihood: either
    the samples with no alternative state whose labelled state holds ``k``
    constraints, or every sample with an alternative. Each side has the slots of its
    widest state in the block (:meth:`used`): fewer blocks, so fewer compiled paths,
    for a little padding of the few samples near transitions.

    ``runs`` lists each run's ``(labelled state's constraints, alternative state's
    constraints or None)`` and its length (static, so that each sample's β comes from
    broadcasting, with no traced index); ``xi`` (k, 5, n) and ``jac`` (k, 5, 4, n) are
    the labelled state's linear-form rows :math:`\xi(q)` and
    :math:`\partial\xi/\partial q`, and ``alt_xi`` (k', 5, n) and ``alt_jac`` the
    alternative's; an empty slot's rows are zero.
    """

    runs: tuple = dataclasses.field(metadata={"static": True})
    xi: np.ndarray
    jac: np.ndarray
    alt_xi: np.ndarray
    alt_jac: np.ndarray

    @property
    def has_alternative(self) -> bool:
        """Whether this block's samples have an alternative state."""
        return self.runs[0][0][1] is not None

    def width(self, side: int) -> int:
        """Slots of one side (0: the labelled state, 1: the alternative)."""
        return (self.xi if side == 0 else self.alt_xi).shape[0]

    def used(self, side: int) -> np.ndarray:
        """1.0 where a slot of one side holds a constraint, (k, n): the alternative
        states of a block may hold fewer constraints than its widest (none, for free
        space), and their empty slots have zero rows and unit variance."""
        width = self.width(side)
        return np.concatenate(
            [
                np.broadcast_to((np.arange(width) < len(key[side] or ()))[:, None], (width, count))
                for key, count in self.runs
            ],
            axis=1,
        ).astype(np.float64)

    def betas(self, betas_t, side: int):
        """Each sample's β of one side's constraints, (k, 5, n), from ``betas_t`` (5, m)
        (side 0: the labelled state, 1: the alternative; an empty slot's β is zero)."""
        width = self.width(side)
        n = sum(count for _, count in self.runs)
        if width == 0:
            return jnp.zeros((0, 5, n))

        def slot(key, j, count):
            cs = key[side] or ()
            value = betas_t[:, cs[j], None] if j < len(cs) else jnp.zeros((5, 1))
            return jnp.broadcast_to(value, (5, count))

        return jnp.stack(
            [
                jnp.concatenate([slot(key, j, count) for key, count in self.runs], axis=1)
                for j in range(width)
            ]
        )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RobustSamples:
    """Every sample of the layout's groups in :class:`RobustBlock` s; ``order`` (n,) takes
    the blocks' samples, concatenated, back to the order of the layout's groups."""

    blocks: tuple[RobustBlock, ...]
    order: np.ndarray


def robust_samples(layout: Layout, alternatives: list, mixture: bool = True) -> RobustSamples:
    """The :class:`RobustSamples` of ``layout``'s groups; ``alternatives`` gives, per group, each
    sample's alternative state's constraint indices (a tuple, ``()`` for free space)
    or ``None``; without the ``mixture`` no sample has one.

    Raises
    ------
    ValueError
        When a model has no linear form.
    """
    if any(m.linear_form is None for m in layout.models):
        raise ValueError("the robust likelihood needs every constraint model's linear form")
    keys, qs = [], []
    for group, alt in zip(layout.groups, alternatives, strict=True):
        for q, other in zip(group.q, alt, strict=True):
            keys.append(
                (group.constraints, tuple(other) if mixture and other is not None else None)
            )
            qs.append(q)
    n = len(keys)
    every_q = np.array(qs, dtype=np.float64).reshape(n, 4)
    forms = {m.linear_form.xi for m in layout.models}
    moments = {f: (map_rows(f, every_q), map_rows(jacobian_in_q(f), every_q)) for f in forms}

    def kind(key):  # the samples with an alternative in one block, the rest by k
        return (True, 0) if key[1] is not None else (False, len(key[0]))

    def sort_key(i):
        label, other = keys[i]
        return (kind(keys[i]), label, other or (), i)

    def rows(cs, members):
        xi = np.zeros((max([len(c) for c in cs] + [0]), 5, len(members)))
        jac = np.zeros((xi.shape[0], 5, 4, len(members)))
        for col, i in enumerate(members):
            for j, c in enumerate(cs[col]):
                values, derivatives = moments[layout.models[c].linear_form.xi]
                xi[j, :, col] = values[i]
                jac[j, :, :, col] = derivatives[i]
        return xi, jac

    blocks, order = [], []
    every = sorted(range(n), key=sort_key)
    for which in sorted({kind(key) for key in keys}):
        members = [i for i in every if kind(keys[i]) == which]
        runs = []
        for i in members:
            if runs and runs[-1][0] == keys[i]:
                runs[-1][1] += 1
            else:
                runs.append([keys[i], 1])
        xi, jac = rows([keys[i][0] for i in members], members)
        alt_xi, alt_jac = rows([keys[i][1] or () for i in members], members)
        blocks.append(
            RobustBlock(
                runs=tuple((key, count) for key, count in runs),
                xi=xi,
                jac=jac,
                alt_xi=alt_xi,
                alt_jac=alt_jac,
            )
        )
        order.extend(members)
    return RobustSamples(tuple(blocks), np.argsort(np.asarray(order, dtype=np.int64)))


def _state_terms(xi, jac, betas, used, noise_var, noise_var0, log_width):
    """Per sample: ``log f_s + 4 log W`` (n,) of one state, and its D² (n,), from its
    linear-form rows ``xi`` (k, 5, n), ``jac`` (k, 5, 4, n), β (k, 5, n) and the slots
    it uses, ``used`` (k, n) or None for all; ``noise_var0`` the stated noise where the
    scales are inferred, else None. A state with no slot used is free space: the glitch's
    density, 0."""
    k, n = xi.shape[0], xi.shape[-1]
    if k == 0:
        return jnp.zeros(n), jnp.zeros(n)
    r = jnp.sum(xi * betas, axis=1)  # (k, n)
    g = jnp.sum(jac * betas[:, :, None], axis=1)  # (k, 4, n)
    count = k
    pad = 0.0
    if used is not None:  # an empty slot: r = 0, G = 0, unit variance
        pad = (1.0 - used)[:, None] * np.eye(k)[:, :, None]
        count = jnp.asarray(used.sum(axis=0))
    e, logdet = whiten_logdet(r, noise_covariance(g, noise_var) + pad)
    d2 = jnp.sum(e**2, axis=1)
    value = count * (log_width - 0.5 * math.log(2 * math.pi)) - 0.5 * d2
    if noise_var0 is not None:
        _, logdet0 = whiten_logdet(r, noise_covariance(g, noise_var0) + pad)
        value = value - 0.5 * (logdet - logdet0)
    return value, d2


def _block_terms(spec: Robust, block: RobustBlock, label_betas, alt_betas, tail, noise_var0):
    """One block's per-sample log of :math:`w_c f_c(q_i)` (n, 3), or (n, 1) without the
    mixture, and its D² (n,) to the labelled state."""
    log_scale, log_w = _nuisance(spec, tail)
    noise_var = noise_var0 * jnp.exp(2 * log_scale)
    stated = None if not any(spec.scales) else noise_var0

    def side(which, xi, jac, betas):
        used = block.used(which)
        mask = None if used.all() else used
        return _state_terms(xi, jac, betas, mask, noise_var, stated, spec.log_width)

    label, d2 = side(0, block.xi, block.jac, label_betas)
    if not spec.mixture:
        return label[:, None], d2
    glitch = jnp.zeros_like(label)
    if not block.has_alternative:
        norm = jnp.logaddexp(log_w[0], log_w[2])
        missing = jnp.full_like(label, -jnp.inf)
        return jnp.stack([label + log_w[0] - norm, missing, glitch + log_w[2] - norm], 1), d2
    other, _ = side(1, block.alt_xi, block.alt_jac, alt_betas)
    return jnp.stack([label + log_w[0], other + log_w[1], glitch + log_w[2]], axis=1), d2


def _block_sum(spec, block, label_betas, alt_betas, tail, noise_var0):
    """One block's log-likelihood: each sample's parts marginalised, summed."""
    terms, _ = _block_terms(spec, block, label_betas, alt_betas, tail, noise_var0)
    return jnp.sum(jax.nn.logsumexp(terms, axis=1))


def _inputs(layout: Layout, x):
    """What every block's terms take: each constraint's β (5, m), the nuisance vector
    and the stated noise variances."""
    betas_t = _betas_t(layout, constraint_params(layout, x))
    return betas_t, _free_tail(layout, x), jnp.asarray(layout.noise_var)


def component_terms(layout: Layout, x):
    """Each sample's three parts' log densities with their weights, (n, 3), and its
    squared distance to its labelled state (n,), for the samples of ``layout.groups``
    in order: the log of :math:`w_c f_c(q_i)`, the glitch's :math:`f` as the unit.

    The alternative part is ``-inf`` where a sample has none, and the others are then
    renormalised over :math:`w_1 + w_3`. Without the mixture, the labelled state's
    part alone, (n, 1).
    """
    spec, samples = layout.robust, layout.robust_samples
    betas_t, tail, noise_var0 = _inputs(layout, x)
    if not samples.blocks:
        return jnp.zeros((0, 3 if spec.mixture else 1)), jnp.zeros(0)
    terms, d2 = zip(
        *(
            _block_terms(spec, b, b.betas(betas_t, 0), b.betas(betas_t, 1), tail, noise_var0)
            for b in samples.blocks
        ),
        strict=True,
    )
    order = samples.order
    return jnp.concatenate(terms)[order], jnp.concatenate(d2)[order]


def model_log_likelihood(layout: Layout, x):
    """The data's log-likelihood under ``layout``'s model: the plain first-order term
    (:func:`cspace_bayes.likelihood.log_likelihood`) or, with ``layout.robust``, the
    robust one (up to a constant)."""
    if layout.robust is None:
        return log_likelihood(layout, x)
    betas_t, tail, noise_var0 = _inputs(layout, x)
    return sum(
        _block_sum(layout.robust, b, b.betas(betas_t, 0), b.betas(betas_t, 1), tail, noise_var0)
        for b in layout.robust_samples.blocks
    )


@jax.jit
def robust_derivatives(layout: Layout, flat):
    r"""The gradient and Hessian of :func:`model_log_likelihood` (robust, its nuisance
    parameters free) in the flat vector: the features, then the nuisance parameters
    :math:`\nu`.

    Each sample's term depends on the flat vector only through the β of its labelled
    and its alternative state's constraints and through :math:`\nu`: 5(k + k') + |ν|
    numbers. Its Hessian there is one block per sample, summed over each run of a
    :class:`RobustBlock` and placed by the run's constraints; then, as for the plain
    likelihood (:func:`~cspace_bayes.likelihood.likelihood_derivatives`), with
    :math:`J = \partial\beta/\partial x` and :math:`g_B` the gradient in β,

    .. math::

        \nabla^2_{xx} \log L = J^\top H_{BB} J + \sum_{a,m} g_{B,am}\,\nabla^2_x \beta_{am},
        \qquad \nabla^2_{x\nu} \log L = J^\top H_{B\nu}.

    The samples' β come from broadcasting over the runs, so no traced index is
    differentiated (a gather of each sample's β by an index array would cost a scatter
    over every sample in each direction).
    """
    if layout.nuisance is not None:
        raise ValueError("robust_derivatives needs the nuisance parameters free")
    spec, size = layout.robust, layout.size
    m = len(layout.constraints)
    noise_var0 = jnp.asarray(layout.noise_var)
    tail = flat[size:]
    nu = tail.shape[0]

    def betas_of(x):
        return _betas_t(layout, constraint_params(layout, x))  # (5, m)

    betas_t = betas_of(flat[:size])
    grad_b = jnp.zeros(5 * m)  # (constraint, coefficient)
    hess_b = jnp.zeros((5 * m, 5 * m))
    cross = jnp.zeros((5 * m, nu))
    grad_t = jnp.zeros(nu)
    hess_t = jnp.zeros((nu, nu))
    for block in layout.robust_samples.blocks:
        lb, ab = block.betas(betas_t, 0), block.betas(betas_t, 1)
        k, k2, n = lb.shape[0], ab.shape[0], lb.shape[-1]
        width = 5 * (k + k2)

        def total(lb, ab, t, block=block):
            return _block_sum(spec, block, lb, ab, t, noise_var0)

        gradient = jax.grad(total, argnums=(0, 1, 2))

        def column(unit, lb=lb, ab=ab, gradient=gradient, k=k, k2=k2, n=n):
            tl = jnp.broadcast_to(unit[: 5 * k].reshape(k, 5, 1), lb.shape)
            ta = jnp.broadcast_to(unit[5 * k : 5 * (k + k2)].reshape(k2, 5, 1), ab.shape)
            dl, da, dt = jax.jvp(gradient, (lb, ab, tail), (tl, ta, unit[5 * (k + k2) :]))[1]
            return jnp.concatenate([dl.reshape(5 * k, n), da.reshape(5 * k2, n)]), dt

        g_l, g_a, g_t = gradient(lb, ab, tail)
        per_sample = jnp.concatenate([g_l.reshape(5 * k, n), g_a.reshape(5 * k2, n)])
        rows, tails = jax.vmap(column)(jnp.eye(width + nu))  # (width+nu, width, n), (., nu)

        # each run's rows of hess_b: 5 × constraint + coefficient, labelled state first
        # (an empty slot's rows are those of constraint 0: its derivatives are zero)
        def padded(cs, slots):
            return (*cs, *[0] * (slots - len(cs)))

        place = np.asarray(
            [
                [5 * c + a for c in padded(key[0], k) + padded(key[1] or (), k2) for a in range(5)]
                for key, _ in block.runs
            ]
        ).reshape(len(block.runs), width)
        grad_b = grad_b.at[place].add(_run_sums(block, per_sample))
        summed = _run_sums(block, rows)  # (runs, width+nu columns, width rows)
        hess_b = hess_b.at[place[:, :, None], place[:, None, :]].add(
            jnp.swapaxes(summed[:, :width], 1, 2)
        )
        cross = cross.at[place].add(jnp.swapaxes(summed[:, width:], 1, 2))
        grad_t = grad_t + g_t
        hess_t = hess_t + tails[width:]
    # to the order of jacfwd(betas_of): coefficient, then constraint
    to_coefficient = np.arange(5 * m).reshape(m, 5).T.ravel()
    jac = jax.jacfwd(betas_of)(flat[:size]).reshape(5 * m, size)[np.argsort(to_coefficient)]
    grad_bt = grad_b.reshape(m, 5).T
    curvature = jax.hessian(lambda x: jnp.sum(jax.lax.stop_gradient(grad_bt) * betas_of(x)))(
        flat[:size]
    )
    h_xx = jac.T @ hess_b @ jac + curvature
    h_xt = jac.T @ cross
    gradient = jnp.concatenate([jac.T @ grad_b, grad_t])
    hessian = jnp.block([[h_xx, h_xt], [h_xt.T, hess_t]])
    return gradient, hessian


def alternative_contains_label(layout: Layout) -> np.ndarray:
    """Per sample of ``layout.groups``, in order: whether its alternative state holds
    every constraint of its labelled state and more (a contact made a few samples
    before the label says, or left a few samples after).

    Explained by such a state, the sample lies on all of its label's surfaces too: its
    label is then incomplete near the transition, not wrong, and
    :func:`label_explained` counts that part for the label.
    """
    flags = [
        np.full(count, other is not None and set(label) < set(other))
        for block in layout.robust_samples.blocks
        for (label, other), count in block.runs
    ]
    if not flags:
        return np.zeros(0, dtype=bool)
    return np.concatenate(flags)[layout.robust_samples.order]


def label_explained(layout: Layout, p: np.ndarray) -> np.ndarray:
    r"""Each sample's posterior probability that its labelled state's constraints hold
    for it, from its parts' responsibilities ``p`` (n, 3) (:func:`responsibilities`):
    the label's part, plus the alternative's where the alternative state holds every
    constraint of the label (:func:`alternative_contains_label`). One minus it is the
    sample's ``p_outlier``.

    Near a transition into a state with one constraint more, a sample that fits its own
    state also lies near the other surface, and the more specific explanation gains
    :math:`\log W - \tfrac12 \log 2\pi` per constraint: it is ambiguous, not
    mislabelled, and is not counted against its label.
    """
    p = np.asarray(p)
    return p[:, 0] + np.where(alternative_contains_label(layout), p[:, 1], 0.0)


@jax.jit
def likelihood_and_responsibilities(layout: Layout, x):
    """The robust log-likelihood (:func:`model_log_likelihood`, up to rounding), each
    sample's responsibilities (n, 3) and its squared distance to its labelled state
    (n,), for the samples of ``layout.groups`` in order: one compiled program for the
    mode search's values and for :func:`responsibilities`."""
    terms, d2 = component_terms(layout, x)
    return jnp.sum(jax.nn.logsumexp(terms, axis=1)), jax.nn.softmax(terms, axis=1), d2


def responsibilities(layout: Layout, x) -> tuple[np.ndarray, np.ndarray]:
    """Each sample's posterior probability of each part (n, 3) at ``x``, in the order of
    :data:`COMPONENTS`, and its squared distance to its labelled state (n,), for the
    samples of ``layout.groups`` in order."""
    if layout.robust is None or not layout.robust.mixture:
        raise ValueError("responsibilities need the robust likelihood's mixture")
    _, p, d2 = likelihood_and_responsibilities(layout, jnp.asarray(x))
    return np.asarray(p), np.asarray(d2)


def explained_layout(layout: Layout, x) -> Layout:
    """The plain layout of the samples that ``x`` explains by their label (a label
    responsibility of at least a half; all of them without the mixture), at the noise
    the scales in ``x`` give: what the misfit and dependence checks then judge. A
    sample explained by a state that holds its label's constraints and more counts as
    explained by its label (:func:`label_explained`)."""
    log_scale, _ = nuisance_values(layout, x)
    noise_var = np.asarray(layout.noise_var) * np.exp(2 * np.asarray(log_scale))
    groups = layout.groups
    if layout.robust.mixture:
        p, _ = responsibilities(layout, x)
        keep = label_explained(layout, p) >= 0.5
        start, kept = 0, []
        for g in groups:
            n = len(g.q)
            kept.append(dataclasses.replace(g, q=np.asarray(g.q)[keep[start : start + n]]))
            start += n
        groups = tuple(g for g in kept if len(g.q))
    plain = layout.replace(robust=None, robust_samples=None, nuisance=None, noise_var=noise_var)
    return plain.with_groups(groups)
