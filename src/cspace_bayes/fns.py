r"""A noise-aware algebraic fit: the maximum-likelihood solution on the linear form.

With the linear form :math:`\phi = \xi(q)^\top\beta` of a model and the first-order
variance :math:`\beta^\top B_i \beta` of :math:`\xi(q_i)^\top\beta`,
:math:`B_i = J_i \Sigma J_i^\top`, :math:`J_i = \partial\xi/\partial q\,(q_i)` (JAX),
one constraint's first-order likelihood is maximised by minimising

.. math::

    J(\beta) = \sum_i \frac{\beta^\top A_i \beta}{\beta^\top B_i \beta},
    \qquad A_i = \xi(q_i)\,\xi(q_i)^\top,

the Sampson error. It is solved by Chojnacki et al.'s *fundamental numerical
scheme* (FNS): :math:`\beta` is repeatedly the eigenvector, of eigenvalue nearest
zero, of :math:`X(\beta) = \sum_i A_i / w_i - \sum_i (\beta^\top A_i\beta) B_i / w_i^2`,
:math:`w_i = \beta^\top B_i \beta`, started from Taubin's fit (the generalised
eigenvector of :math:`(\sum A_i, \sum B_i)` of least eigenvalue). Unlike the
paper's TLS, it weighs every column by its real noise; it is the start that
the posterior mode is sought from.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from cspace_bayes.rows import jacobian_in_q, map_rows

__all__ = ["fns_params", "taubin_beta"]

#: FNS steps; it converges in a handful on these problems, and the best iterate is kept.
FNS_ITERATIONS = 30


def _moments(model, q, noise_sd):
    xi = map_rows(model.linear_form.xi, q)
    jac = map_rows(jacobian_in_q(model.linear_form.xi), q)  # (n, k, 4)
    b = np.einsum("nki,i,nli->nkl", jac, np.asarray(noise_sd, dtype=np.float64) ** 2, jac)
    return xi, b


def taubin_beta(xi: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Taubin's fit; the constant last column (noise-free) is eliminated exactly."""
    m = xi.T @ xi
    n = b.sum(axis=0)
    # min over beta_5 of beta^T M beta for fixed beta[:4]: the Schur complement.
    reduced = m[:4, :4] - np.outer(m[:4, 4], m[4, :4]) / m[4, 4]
    _, vectors = scipy.linalg.eigh(reduced, n[:4, :4])
    head = vectors[:, 0]
    return np.r_[head, -m[4, :4] @ head / m[4, 4]]


def _sampson(beta, xi, b):
    w = np.einsum("j,njk,k->n", beta, b, beta)
    if not np.all(w > 0):
        return np.inf
    return np.sum((xi @ beta) ** 2 / w)


def fns_params(model, q: np.ndarray, noise_sd: np.ndarray) -> np.ndarray:
    """The FNS estimate of one constraint's ``(b, c, d, e, f)`` from its samples ``q`` (n, 4).

    The sign of ``(b, e, f)`` is as the eigenvector gives it; see
    :func:`cspace_bayes.orientation.orient`.
    """
    xi, b = _moments(model, q, noise_sd)
    beta = taubin_beta(xi, b)
    best, best_cost = beta, _sampson(beta, xi, b)
    a = np.einsum("nj,nk->njk", xi, xi)
    for _ in range(FNS_ITERATIONS):
        w = np.einsum("j,njk,k->n", beta, b, beta)
        if not np.all(w > 0):  # an iterate where some sample has no first-order variance
            break
        r2 = (xi @ beta) ** 2
        x = np.einsum("njk,n->jk", a, 1 / w) - np.einsum("njk,n->jk", b, r2 / w**2)
        values, vectors = np.linalg.eigh(x)
        new = vectors[:, np.argmin(np.abs(values))]
        new = new if new @ beta >= 0 else -new
        cost = _sampson(new, xi, b)
        if cost < best_cost:
            best, best_cost = new, cost
        if np.linalg.norm(new - beta) < 1e-12:
            break
        beta = new
    return model.linear_form.params_from_beta(best)
