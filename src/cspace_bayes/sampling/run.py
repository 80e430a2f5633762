r"""NUTS from the posterior mode: the blocks, the whitening, the kernels and the chains
assembled (:func:`run_nuts`)."""

from __future__ import annotations

import functools
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import MCMC, NUTS

from cspace_bayes.likelihood import Layout, constraint_params
from cspace_bayes.posterior import Mode
from cspace_bayes.sampling import blocks as _blocks
from cspace_bayes.sampling import kernels as _kernels
from cspace_bayes.sampling.chains import CHAIN_METHODS, chain_devices, spread_chains
from cspace_bayes.sampling.coordinates import (
    coordinates,
    feature_names,
    flat_from_y,
    moving_constraints,
)
from cspace_bayes.sampling.kernels import SITES, ConditionalNUTS, whitened_model
from cspace_bayes.sampling.progress import Progress, TickingGibbs, TickingNUTS
from cspace_bayes.sampling.starts import dispersed_starts
from cspace_bayes.sampling.whitening import Whitening, whitening, y_from_z

__all__ = ["Samples", "run_nuts"]


class Samples(NamedTuple):
    """Draws of every constraint's parameters and NUTS's per-draw statistics.

    ``stats`` holds ``diverging``, ``energy``, ``n_steps``, ``acceptance_rate``
    (chain, draw) of the main block's NUTS and, when some features were sampled in a
    block of their own, the same with the prefix ``loose_`` for that block.
    ``loose_features`` names those features and ``loose_constraints`` the
    constraints that move with them (:func:`moving_constraints`);
    ``main_constraints`` names those that move with a feature of the main block (every
    constraint when there is no loose block), so that each block's divergences can
    be counted against the constraints it holds.
    """

    params: np.ndarray  # (chain, draw, m, 5)
    stats: dict  # name -> (chain, draw)
    loose_features: tuple[str, ...] = ()
    loose_constraints: tuple[str, ...] = ()
    main_constraints: tuple[str, ...] = ()


@jax.jit
def _draw_params(zs, white: Whitening, layout: Layout):
    """Every constraint's (b, c, d, e, f) (chain, draw, m, 5) from whitened draws."""

    def one(*z):
        return constraint_params(layout, flat_from_y(layout, y_from_z(white, z), white.frame))

    return jax.vmap(jax.vmap(one))(*zs)


def run_nuts(
    layout: Layout,
    mode: Mode,
    length_scale,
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
    """Sample the posterior with numpyro's NUTS in whitened coordinates, around the mode.

    Every chain starts at its own dispersed point around the mode
    (:func:`~cspace_bayes.sampling.starts.dispersed_starts`), so that R-hat can see what
    the chains miss; the dense mass matrix is adapted from the identity, which the
    whitening makes a good first guess. ``max_tree_depth``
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
        loose = _blocks.loose_features(layout, plain, length_scale)
    loose = tuple(loose)
    every = len(layout.vertices) + len(layout.edges)
    if loose and len(loose) < every:
        blocks, layouts, uses = _blocks.split_blocks(layout, coords.frame, loose)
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
        bar = Progress(warmup + draws, chains)  # numpyro shows none under a callable
    settings = {"dense_mass": True, "max_tree_depth": max_tree_depth}
    if loose:
        main_kernel = NUTS(whitened_model, target_accept_prob=_kernels.TARGET_ACCEPT, **settings)
        settings["max_tree_depth"] = min(max_tree_depth, _kernels.LOOSE_TREE_DEPTH)
        conditional = functools.partial(whitened_model, conditional=True)
        loose_kernel = ConditionalNUTS(whitened_model, conditional, **settings)
        kernel = TickingGibbs([(main_kernel, [SITES[0]]), (loose_kernel, [SITES[1]])])
    else:
        kernel = TickingNUTS(whitened_model, target_accept_prob=_kernels.TARGET_ACCEPT, **settings)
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

    def log_density(zs):
        zs = [jnp.asarray(z) for z in zs]
        return _kernels.blocked_log_density_jit(layouts, white, zs, length_scale, False)

    key = jax.random.fold_in(jax.random.PRNGKey(seed), 1)  # not the sampler's own key
    starts = dispersed_starts(key, [len(i) for i in blocks], chains, log_density)
    init = {
        name: jnp.asarray(start if chains > 1 else start[0])
        for name, start in zip(sites, starts, strict=True)
    }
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
    main = moving_constraints(layout, coords.frame, sorted(set(range(every)) - set(loose)))
    return Samples(
        params=np.asarray(params),
        stats=stats,
        loose_features=tuple(features[f] for f in loose),
        loose_constraints=tuple(layout.constraints[k] for k in uses),
        main_constraints=tuple(layout.constraints[k] for k in main),
    )
