r"""Where the chains run: spread evenly over JAX's host devices, each device's share in
lockstep."""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

__all__ = ["CHAIN_METHODS", "chain_devices", "spread_chains"]

#: The values of ``run_nuts``'s ``chain_method``.
CHAIN_METHODS = ("parallel", "vectorized")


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
