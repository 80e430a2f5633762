r"""Evaluate a function of one configuration over many rows, with few compilations.

``jax.vmap(fn)(q)`` outside ``jax.jit`` runs op by op, and JAX compiles every
operation anew for every new number of rows: preparing the simulated spindle
task (its groups and data sets all differ in size) spent about 18 s compiling so.
:func:`map_rows` instead compiles ``jit(vmap(fn))`` once per function, for
blocks of :data:`BLOCK_ROWS` rows: the rows are padded up to a whole number of
blocks by repeating the last row, each block is one call, and only the real rows
are returned, as NumPy arrays. One shape per function means one compilation per
function for every task (and one entry in the persistent compilation cache that
every later task reads back), at the price of evaluating up to a block of padding.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["BLOCK_ROWS", "gradient_in_q", "jacobian_in_q", "map_rows", "padded_size"]

#: Rows per compiled call of :func:`map_rows`: a function of one configuration costs
#: microseconds per row, so a block of padding costs less than a compilation (0.05-0.2 s).
BLOCK_ROWS = 1024

#: The smallest padded number of rows of :func:`padded_size`.
MIN_ROWS = 64


def padded_size(n: int) -> int:
    """The next power of two at or above ``n``, at least 64 (for arrays that a compiled
    function takes whole, such as the report's sweeps).

    Examples
    --------
    >>> padded_size(1), padded_size(64), padded_size(65)
    (64, 64, 128)
    """
    return max(MIN_ROWS, 1 << max(n - 1, 0).bit_length())


@functools.cache
def jacobian_in_q(fn):
    """``jax.jacfwd(fn)`` (derivative in the first argument), made once per ``fn``."""
    return jax.jacfwd(fn)


@functools.cache
def gradient_in_q(fn):
    """``jax.grad(fn)`` (derivative in the first argument), made once per ``fn``."""
    return jax.grad(fn)


@functools.cache
def _mapped(fn, n_constants: int):
    return jax.jit(jax.vmap(fn, in_axes=(0,) + (None,) * n_constants))


def map_rows(fn, q, *constants):
    """``fn(q[i], *constants)`` for every row ``i``, as NumPy arrays.

    Parameters
    ----------
    fn : callable
        A JAX function of one row (and of ``constants``, shared by every row). It
        must be the same object from call to call for its compilation to be
        reused (see :func:`jacobian_in_q`).
    q : array_like, shape (n, ...)
    *constants : array_like

    Returns
    -------
    numpy.ndarray or pytree of them, leading axis n
    """
    q = np.asarray(q, dtype=np.float64)
    n = len(q)
    blocks = max(1, -(-n // BLOCK_ROWS))
    if n:
        padded = np.pad(q, [(0, blocks * BLOCK_ROWS - n)] + [(0, 0)] * (q.ndim - 1), mode="edge")
    else:
        padded = np.zeros((BLOCK_ROWS, *q.shape[1:]))
    mapped = _mapped(fn, len(constants))
    constants = tuple(jnp.asarray(c, dtype=jnp.float64) for c in constants)
    outs = [
        mapped(jnp.asarray(padded[k * BLOCK_ROWS : (k + 1) * BLOCK_ROWS]), *constants)
        for k in range(blocks)
    ]
    return jax.tree.map(lambda *a: np.concatenate([np.asarray(b) for b in a])[:n], *outs)
