r"""A progress bar for chains run in lockstep, and the kernels that tick it."""

from __future__ import annotations

import threading

import jax
from numpyro.infer import NUTS, Gibbs

__all__ = ["Progress", "TickingGibbs", "TickingNUTS"]


class Progress:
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


class Ticking:
    """A kernel mixin that calls ``tick`` (when set) after every transition."""

    tick = None

    def sample(self, state, model_args, model_kwargs):
        state = super().sample(state, model_args, model_kwargs)
        if self.tick is not None:
            jax.debug.callback(self.tick, jax.tree.leaves(state.z)[0])
        return state


class TickingGibbs(Ticking, Gibbs):
    """numpyro's ``Gibbs``, ticking."""


class TickingNUTS(Ticking, NUTS):
    """numpyro's ``NUTS``, ticking."""
