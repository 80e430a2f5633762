r"""NUTS (numpyro) around the posterior mode, in whitened coordinates, in one block or two.

The sampler's coordinates are :math:`y = (c, d \text{ per vertex}; s, w \text{ per edge})`
with the normal angle :math:`\alpha = \alpha_0 + \tfrac{\pi}{2}\tanh w`: each line has
exactly one normal within a quarter-turn of the mode's :math:`\alpha_0`, so the sign
symmetry :math:`(b, e, f) \to (-b, -e, -f)` cannot split the chains, and the uniform prior
on lines becomes the density :math:`\propto 1 - \tanh^2 w`. The edge's offset is taken
at an anchor (:class:`.Frame`, :mod:`cspace_bayes.anchors`): :math:`b = s + g_k(\bar q_k)`, where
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
run to the tree-depth cap. Such **loose** features (:func:`.loose_features`: the log
density one Laplace sd along one of the feature's principal directions, in the plain
coordinates with b itself, is more than :data:`.LOOSE_RATIO` times the Gaussian's ½ below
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

The package, one module per responsibility (as blackjax lays out its samplers):
:mod:`~cspace_bayes.sampling.coordinates` (the reparametrisation),
:mod:`~cspace_bayes.sampling.whitening`, :mod:`~cspace_bayes.sampling.blocks` (which
features are loose), :mod:`~cspace_bayes.sampling.kernels` (the numpyro model and
kernels), :mod:`~cspace_bayes.sampling.chains` (devices), :mod:`~cspace_bayes.sampling.starts`
(dispersed starting points), :mod:`~cspace_bayes.sampling.progress`,
and :mod:`~cspace_bayes.sampling.run`, which assembles them in :func:`run_nuts`.
"""

from cspace_bayes.sampling.blocks import LOOSE_RATIO, loose_features, profile_ratios
from cspace_bayes.sampling.chains import CHAIN_METHODS, chain_devices, spread_chains
from cspace_bayes.sampling.coordinates import (
    Coordinates,
    Frame,
    coordinates,
    feature_names,
    make_frame,
    moving_constraints,
)
from cspace_bayes.sampling.kernels import LOOSE_TREE_DEPTH, TARGET_ACCEPT, whitened_model
from cspace_bayes.sampling.run import Samples, run_nuts
from cspace_bayes.sampling.starts import DISPERSION, dispersed_starts
from cspace_bayes.sampling.whitening import Whitening, whitening

__all__ = [
    "CHAIN_METHODS",
    "DISPERSION",
    "LOOSE_RATIO",
    "LOOSE_TREE_DEPTH",
    "TARGET_ACCEPT",
    "Coordinates",
    "Frame",
    "Samples",
    "Whitening",
    "chain_devices",
    "coordinates",
    "dispersed_starts",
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
