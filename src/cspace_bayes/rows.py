r"""Evaluate a function of one configuration over many rows, with few compilations.

``jax.vmap(fn)(q)`` outside ``jax.jit`` runs op by op, and JAX compiles every
operation anew for every new number of rows: preparing the simulated spindle
task (its groups and data sets all differ in size) spent about 18 s compiling so.
:func:`map_rows` instead compiles ``jit(vmap(fn))`` once per function and per
size class, padding the rows up to the next power of two (at least 64) by
repeating the last row, and returns NumPy arrays of the real rows only.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["gradient_in_q", "jacobian_in_q", "map_rows", "padded_size"]

#: The smallest padded number of rows.
MIN_ROWS = 64


def padded_size(n: int) -> int:
    """The number of rows ``n`` is padded to: the next power of two, at least 64."""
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
    if n:
        padded = np.pad(q, [(0, padded_size(n) - n)] + [(0, 0)] * (q.ndim - 1), mode="edge")
    else:
        padded = np.zeros((MIN_ROWS, *q.shape[1:]))
    out = _mapped(fn, len(constants))(
        jnp.asarray(padded), *(jnp.asarray(c, dtype=jnp.float64) for c in constants)
    )
    return jax.tree.map(lambda a: np.asarray(a)[:n], out)
