r"""The numpyro model in whitened coordinates, its log density in one block or two, and
the NUTS kernel that runs a Gibbs block on its own conditional."""

from __future__ import annotations

import jax
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints
from numpyro.infer import NUTS

from cspace_bayes.likelihood import log_likelihood
from cspace_bayes.posterior import log_prior
from cspace_bayes.sampling.coordinates import flat_from_y, log_density_y, log_jacobian
from cspace_bayes.sampling.whitening import Whitening, y_from_z

__all__ = [
    "LOOSE_TREE_DEPTH",
    "SITES",
    "TARGET_ACCEPT",
    "ConditionalNUTS",
    "blocked_log_density",
    "whitened_model",
]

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


SITES = ("z", "z_loose")


def blocked_log_density(layouts, white: Whitening, zs, length_scale, conditional=False):
    """The log density at whitened coordinates ``zs``, one array per block.

    With two blocks, ``layouts`` holds the groups without and with a constraint that
    moves with a loose feature (:func:`moving_constraints`; the same features: one
    flat vector serves both). ``conditional`` keeps only the terms that vary with the
    loose block's coordinates: the likelihood of the groups with such a constraint, the
    prior and the angle map's Jacobian. The likelihood of the other groups uses none of
    the loose coordinates, so given the main block it is a constant; the loose block's
    conditional is the same without it, and its kernel never computes it.
    """
    y = y_from_z(white, zs)
    if len(layouts) == 1:
        return log_density_y(layouts[0], y, white.frame, length_scale)
    main, loose = layouts
    flat = flat_from_y(main, y, white.frame)
    value = log_likelihood(loose, flat) + log_prior(main, flat, length_scale)
    value = value + log_jacobian(main, y)
    if not conditional:
        value = value + log_likelihood(main, flat)
    return value


blocked_log_density_jit = jax.jit(blocked_log_density, static_argnums=(3, 4))


def whitened_model(layouts: tuple, white: Whitening, length_scale, conditional=False):
    r"""The posterior as a numpyro model in whitened coordinates, one site per block.

    Sites ``z`` (and ``z_loose`` with two blocks) have an improper flat base measure;
    the whole log density enters as one ``numpyro.factor``. ``layouts`` holds the
    layout (one block) or the layouts of the states without and with a constraint
    that moves with a loose feature (two blocks); the data travel in them, model
    arguments. With ``conditional`` (two blocks), the density lacks the likelihood of
    the states without such a constraint: the loose block's conditional, up to a
    constant (:func:`blocked_log_density`).
    """
    zs = [
        numpyro.sample(
            name, dist.ImproperUniform(constraints.real_vector, (), event_shape=(len(index),))
        )
        for name, index in zip(SITES, white.blocks, strict=False)
    ]
    density = blocked_log_density_jit(layouts, white, zs, length_scale, conditional)
    numpyro.factor("log_density", density)


class ConditionalNUTS(NUTS):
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
