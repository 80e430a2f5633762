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
    "RobustSamples",
    "alternative_labels",
    "component_terms",
    "explained_layout",
    "initial_nuisance",
    "log_width",
    "model_log_likelihood",
    "nuisance_log_prior",
    "nuisance_values",
    "responsibilities",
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


def nuisance_values(layout: Layout, x):
    """The log noise scales (4,) and log weights (3,) from the flat vector's tail, or
    from ``layout.nuisance`` where they are held fixed."""
    spec = layout.robust
    tail = x[layout.size :] if layout.nuisance is None else jnp.asarray(layout.nuisance)
    inferred = np.flatnonzero(spec.scales)
    log_scale = jnp.zeros(4).at[inferred].set(tail[: len(inferred)])
    if spec.mixture:
        eta = tail[len(inferred) : len(inferred) + 2]
        log_w = jax.nn.log_softmax(jnp.concatenate([jnp.zeros(1), eta]))
    else:
        log_w = jnp.array([0.0, -jnp.inf, -jnp.inf])
    return log_scale, log_w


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
class RobustSamples:
    r"""Every sample of the layout's groups, in their order, with the constraints of its
    labelled and its alternative state in ``slots`` padded slots.

    ``xi`` (2, slots, 5, n) and ``jac`` (2, slots, 5, 4, n) hold each slot's linear-form
    row :math:`\xi(q)` and :math:`\partial\xi/\partial q` (labelled state first, then
    the alternative), ``constraint`` (2, slots, n) its constraint's index and ``used``
    (2, slots, n) 1.0 where the slot holds a constraint; ``alternative`` (n,) is 1.0
    where the sample has an alternative state.
    """

    xi: np.ndarray
    jac: np.ndarray
    constraint: np.ndarray
    used: np.ndarray
    alternative: np.ndarray


def robust_samples(layout: Layout, alternatives: list) -> RobustSamples:
    """The :class:`RobustSamples` of ``layout``'s groups; ``alternatives`` gives, per group, each
    sample's alternative state's constraint indices (a tuple, ``()`` for free space)
    or ``None``.

    Raises
    ------
    ValueError
        When a model has no linear form.
    """
    if any(m.linear_form is None for m in layout.models):
        raise ValueError("the robust likelihood needs every constraint model's linear form")
    rows = []
    for group, alt in zip(layout.groups, alternatives, strict=True):
        for q, other in zip(group.q, alt, strict=True):
            rows.append((q, group.constraints, other))
    slots = max([len(c) for _, c, _ in rows] + [len(o or ()) for _, _, o in rows] + [1])
    n = len(rows)
    xi = np.zeros((2, slots, 5, n))
    jac = np.zeros((2, slots, 5, 4, n))
    constraint = np.zeros((2, slots, n), dtype=np.int64)
    used = np.zeros((2, slots, n))
    alternative = np.zeros(n)
    every_q = np.array([q for q, _, _ in rows]).reshape(n, 4)
    forms = {m.linear_form.xi for m in layout.models}
    moments = {f: (map_rows(f, every_q), map_rows(jacobian_in_q(f), every_q)) for f in forms}
    for i, (_, own, other) in enumerate(rows):
        alternative[i] = other is not None
        for side, cs in enumerate((own, other or ())):
            for j, c in enumerate(cs):
                values, derivatives = moments[layout.models[c].linear_form.xi]
                xi[side, j, :, i] = values[i]
                jac[side, j, :, :, i] = derivatives[i]
                constraint[side, j, i] = c
                used[side, j, i] = 1.0
    return RobustSamples(xi, jac, constraint, used, alternative)


def _state_terms(samples: RobustSamples, side, betas_t, noise_var, noise_var0, log_width):
    """Per sample: ``log f_s + 4 log W`` (n,) of one side's state, and its D² (n,)."""
    used = samples.used[side]  # (slots, n)
    betas = betas_t[:, samples.constraint[side]]  # (5, slots, n)
    r = jnp.sum(samples.xi[side] * jnp.moveaxis(betas, 0, 1), axis=1) * used  # (slots, n)
    g = jnp.sum(samples.jac[side] * jnp.moveaxis(betas, 0, 1)[:, :, None], axis=1)
    g = g * used[:, None]  # (slots, 4, n)
    pad = (1.0 - used)[:, None] * jnp.eye(used.shape[0])[:, :, None]  # unit variance
    e, logdet = whiten_logdet(r, noise_covariance(g, noise_var) + pad)
    d2 = jnp.sum(e**2, axis=1)
    value = jnp.sum(used, axis=0) * (log_width - 0.5 * math.log(2 * math.pi)) - 0.5 * d2
    if noise_var0 is not None:
        _, logdet0 = whiten_logdet(r, noise_covariance(g, noise_var0) + pad)
        value = value - 0.5 * (logdet - logdet0)
    return value, d2


def component_terms(layout: Layout, x):
    """Each sample's three parts' log densities with their weights, (n, 3), and its
    squared distance to its labelled state (n,), for the samples of ``layout.groups``
    in order: the log of :math:`w_c f_c(q_i)`, the glitch's :math:`f` as the unit.

    The alternative part is ``-inf`` where a sample has none, and the others are then
    renormalised over :math:`w_1 + w_3`.
    """
    spec, samples = layout.robust, layout.robust_samples
    params = constraint_params(layout, x)
    betas_t = jnp.stack(
        [m.linear_form.beta_from_params(p) for m, p in zip(layout.models, params, strict=True)],
        axis=1,
    )
    log_scale, log_w = nuisance_values(layout, x)
    noise_var0 = jnp.asarray(layout.noise_var)
    noise_var = noise_var0 * jnp.exp(2 * log_scale)
    stated = None if not any(spec.scales) else noise_var0
    label, d2 = _state_terms(samples, 0, betas_t, noise_var, stated, spec.log_width)
    if not spec.mixture:
        return label[:, None], d2
    other, _ = _state_terms(samples, 1, betas_t, noise_var, stated, spec.log_width)
    has = samples.alternative > 0
    norm = jnp.where(has, 0.0, jnp.logaddexp(log_w[0], log_w[2]))
    terms = jnp.stack(
        [
            label + log_w[0] - norm,
            jnp.where(has, other + log_w[1], -jnp.inf),
            jnp.zeros_like(label) + log_w[2] - norm,
        ],
        axis=1,
    )
    return terms, d2


def model_log_likelihood(layout: Layout, x):
    """The data's log-likelihood under ``layout``'s model: the plain first-order term
    (:func:`cspace_bayes.likelihood.log_likelihood`) or, with ``layout.robust``, the
    robust one (up to a constant)."""
    if layout.robust is None:
        return log_likelihood(layout, x)
    terms, _ = component_terms(layout, x)
    return jnp.sum(jax.nn.logsumexp(terms, axis=1))


@jax.jit
def _responsibilities(layout: Layout, x):
    terms, d2 = component_terms(layout, x)
    return jax.nn.softmax(terms, axis=1), d2


def responsibilities(layout: Layout, x) -> tuple[np.ndarray, np.ndarray]:
    """Each sample's posterior probability of each part (n, 3) at ``x``, in the order of
    :data:`COMPONENTS`, and its squared distance to its labelled state (n,), for the
    samples of ``layout.groups`` in order."""
    if layout.robust is None or not layout.robust.mixture:
        raise ValueError("responsibilities need the robust likelihood's mixture")
    p, d2 = _responsibilities(layout, jnp.asarray(x))
    return np.asarray(p), np.asarray(d2)


def explained_layout(layout: Layout, x) -> Layout:
    """The plain layout of the samples that ``x`` explains by their label (a label
    responsibility of at least a half; all of them without the mixture), at the noise
    the scales in ``x`` give: what the misfit and dependence checks then judge."""
    log_scale, _ = nuisance_values(layout, x)
    noise_var = np.asarray(layout.noise_var) * np.exp(2 * np.asarray(log_scale))
    groups = layout.groups
    if layout.robust.mixture:
        p, _ = responsibilities(layout, x)
        keep = p[:, 0] >= 0.5
        start, kept = 0, []
        for g in groups:
            n = len(g.q)
            kept.append(dataclasses.replace(g, q=np.asarray(g.q)[keep[start : start + n]]))
            start += n
        groups = tuple(g for g in kept if len(g.q))
    plain = layout.replace(robust=None, robust_samples=None, nuisance=None, noise_var=noise_var)
    return plain.with_groups(groups)
