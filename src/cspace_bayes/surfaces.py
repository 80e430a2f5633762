r"""Evaluate the C-surfaces of a state: φ and its derivatives for padded constraint slots.

A sample's state holds up to :data:`MAX_SLOTS` constraints. Each sample carries,
per slot, the index of its model in a tuple of models, its parameters and a
mask; empty slots give φ = 0 and zero derivatives. One compiled function then
serves every state of a task, with no Python loop over states:

.. math::

    r(q) = \bigl(m_k\,\phi_{\mathrm{model}_k}(q; \theta_k)\bigr)_{k=1..K}.
"""

from __future__ import annotations

import jax

__all__ = ["MAX_SLOTS", "slot_residual"]

#: Most constraints a state may hold: a planar task has 4 configuration
#: variables, and a state with 4 independent constraints would leave no motion.
MAX_SLOTS = 4


def slot_residual(phis: tuple, q, params, model_index, mask):
    """φ of every slot at one configuration.

    Parameters
    ----------
    phis : tuple of callable
        The ``phi(q, params)`` of each model that may appear.
    q : jax.Array, shape (4,)
    params : jax.Array, shape (K, 5)
    model_index : jax.Array of int, shape (K,)
    mask : jax.Array of float, shape (K,)
        1 for a used slot, 0 for an empty one.

    Returns
    -------
    jax.Array, shape (K,)
    """

    def one(p, k):
        if len(phis) == 1:
            return phis[0](q, p)
        return jax.lax.switch(k, phis, q, p)

    return jax.vmap(one)(params, model_index) * mask
