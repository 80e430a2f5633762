r"""Contact-constraint models: one scalar C-surface equation each.

A configuration is ``q = (y, z, theta, delta)`` and the parameters of a
constraint are ``params = (b, c, d, e, f)``, where ``(c, d)`` is the contact
vertex and ``{p : (e, f)·p = b}`` the contact edge, ``(e, f)`` a unit normal.
With :math:`A = (y, z)` and :math:`R(\theta)` the rotation by ``theta``, the four
built-in models are

.. math::

    \phi_{\text{body\_vertex\_edge}} &= n\cdot(A + R(\theta)(c, d)) - b \\
    \phi_{\text{body\_edge\_vertex}} &= (R(\theta)n)\cdot((c, d) - A) - b \\
    \phi_{\text{head\_vertex\_edge}} &= n\cdot(A + R(\theta)(c - \delta, d)) - b \\
    \phi_{\text{head\_edge\_vertex}} &= (R(\theta)n)\cdot((c, d) - A) + e\,\delta - b

with :math:`n = (e, f)`. Each model is a pure JAX function ``phi(q, params)`` of
one configuration; ``jax.vmap`` maps it over arrays and ``jax.jacfwd`` gives
every derivative used downstream.

Each built-in model also has a homogeneous linear form (paper eq. 5),
:math:`\xi(q)\cdot\beta = 0`, with five columns
:math:`\xi = (\xi_1, \xi_2, \cos\theta, \sin\theta, 1)` and
:math:`\beta = (\pm e, f, P, Q, -b)`, from which ``(b, c, d, e, f)`` are read back.
A user model without one can still be fitted by every method except ``tls``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

__all__ = [
    "MODELS",
    "PARAMETER_NAMES",
    "ConstraintModel",
    "Feature",
    "LinearForm",
    "get_model",
    "register_model",
]

#: The order of the parameters in every ``params`` vector.
PARAMETER_NAMES = ("b", "c", "d", "e", "f")

#: The order of the coordinates in every configuration ``q``.
COORDINATE_NAMES = ("y", "z", "theta", "delta")


class Feature(NamedTuple):
    """A feature: ``part`` (body, head, environment), ``kind`` (vertex, edge) and ``name``."""

    part: str
    kind: str
    name: str

    def __str__(self) -> str:
        return f"{self.part} {self.kind} {self.name!r}"


class LinearForm(NamedTuple):
    r"""A model rearranged into :math:`\xi(q)\cdot\beta = 0` (paper eq. 5).

    Attributes
    ----------
    xi : callable
        ``xi(q) -> array (k,)``, one row of the paper's data matrix X (eq. 6).
    params_from_beta : callable
        ``params_from_beta(beta) -> array (5,)``: ``(b, c, d, e, f)`` from any
        non-zero multiple of the model's ``beta``, the normal made unit. The sign
        of ``(b, e, f)`` is whatever the sign of ``beta`` gives; orientation is
        decided elsewhere (:mod:`cspace_bayes.orientation`).
    beta_from_params : callable
        ``beta_from_params(params) -> array (k,)``, the inverse, so that
        ``xi(q) @ beta_from_params(params) == phi(q, params)``.
    """

    xi: Callable
    params_from_beta: Callable
    beta_from_params: Callable


class ConstraintModel(NamedTuple):
    """One kind of contact constraint.

    Attributes
    ----------
    name : str
        The name used in task files (``model = "..."``).
    phi : callable
        ``phi(q, params) -> scalar``, a pure JAX function of one configuration
        ``q = (y, z, theta, delta)`` and ``params = (b, c, d, e, f)``. It must
        satisfy ``phi(q, (-b, c, d, -e, -f)) == -phi(q, (b, c, d, e, f))``, the
        sign symmetry of the normal.
    vertex_part, edge_part : str
        Where the vertex ``(c, d)`` and the edge ``(b, e, f)`` live: ``"body"``,
        ``"head"`` or ``"environment"``.
    linear_form : LinearForm or None
        The homogeneous linear form used by the paper's TLS; ``None`` when the
        model has none (then ``tls`` is unavailable for it).
    """

    name: str
    phi: Callable
    vertex_part: str
    edge_part: str
    linear_form: LinearForm | None = None

    @property
    def uses_head(self) -> bool:
        """Whether the model depends on the head compression ``delta``."""
        return "head" in (self.vertex_part, self.edge_part)


def _rotate(theta, v):
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def body_vertex_edge(q, params):
    r""":math:`\phi = n\cdot(A + R(\theta)(c, d)) - b` (paper eq. 1)."""
    b, c, d, e, f = params
    n = jnp.stack([e, f])
    return jnp.dot(n, q[:2] + _rotate(q[2], jnp.stack([c, d]))) - b


def body_edge_vertex(q, params):
    r""":math:`\phi = (R(\theta)n)\cdot((c, d) - A) - b` (paper eq. 2)."""
    b, c, d, e, f = params
    return jnp.dot(_rotate(q[2], jnp.stack([e, f])), jnp.stack([c, d]) - q[:2]) - b


def head_vertex_edge(q, params):
    r""":math:`\phi = n\cdot(A + R(\theta)(c - \delta, d)) - b`."""
    b, c, d, e, f = params
    n = jnp.stack([e, f])
    return jnp.dot(n, q[:2] + _rotate(q[2], jnp.stack([c - q[3], d]))) - b


def head_edge_vertex(q, params):
    r""":math:`\phi = (R(\theta)n)\cdot((c, d) - A) + e\,\delta - b`."""
    b, c, d, e, f = params
    return jnp.dot(_rotate(q[2], jnp.stack([e, f])), jnp.stack([c, d]) - q[:2]) + e * q[3] - b


# --- linear forms -------------------------------------------------------------
# Vertex-on-edge:  phi = e*X1 + f*X2 + (c e + d f) cos θ + (c f - d e) sin θ - b,
#   X1 = y (- δ cos θ for the head), X2 = z (- δ sin θ), beta = (e, f, P, Q, -b),
#   so c = e P + f Q and d = f P - e Q once e² + f² = 1.
# Edge-on-vertex:  phi = -e*X1 + f*X2 + (c e + d f) cos θ + (d e - c f) sin θ - b,
#   X1 = y cos θ + z sin θ (- δ for the head), X2 = y sin θ - z cos θ,
#   beta = (-e, f, P, Q, -b), so c = e P - f Q and d = f P + e Q.


def _xi_body_vertex_edge(q):
    y, z, t, _ = q
    return jnp.stack([y, z, jnp.cos(t), jnp.sin(t), jnp.ones_like(y)])


def _xi_head_vertex_edge(q):
    y, z, t, delta = q
    ct, st = jnp.cos(t), jnp.sin(t)
    return jnp.stack([y - delta * ct, z - delta * st, ct, st, jnp.ones_like(y)])


def _xi_body_edge_vertex(q):
    y, z, t, _ = q
    ct, st = jnp.cos(t), jnp.sin(t)
    return jnp.stack([y * ct + z * st, y * st - z * ct, ct, st, jnp.ones_like(y)])


def _xi_head_edge_vertex(q):
    y, z, t, delta = q
    ct, st = jnp.cos(t), jnp.sin(t)
    return jnp.stack([y * ct + z * st - delta, y * st - z * ct, ct, st, jnp.ones_like(y)])


def _vertex_edge_from_beta(beta):
    beta = np.asarray(beta, dtype=np.float64)
    beta = beta / np.hypot(beta[0], beta[1])
    e, f, p, q, minus_b = beta
    return np.array([-minus_b, e * p + f * q, f * p - e * q, e, f])


def _edge_vertex_from_beta(beta):
    beta = np.asarray(beta, dtype=np.float64)
    beta = beta / np.hypot(beta[0], beta[1])
    minus_e, f, p, q, minus_b = beta
    e = -minus_e
    return np.array([-minus_b, e * p - f * q, f * p + e * q, e, f])


def _vertex_edge_beta(params):
    b, c, d, e, f = params
    return jnp.stack([e, f, c * e + d * f, c * f - d * e, -b])


def _edge_vertex_beta(params):
    b, c, d, e, f = params
    return jnp.stack([-e, f, c * e + d * f, d * e - c * f, -b])


MODELS: dict[str, ConstraintModel] = {}


def register_model(model: ConstraintModel) -> ConstraintModel:
    """Add a model to :data:`MODELS` so that task files can name it.

    Parameters
    ----------
    model : ConstraintModel
        Its ``phi`` is all that is required; give a ``linear_form`` to make the
        paper's TLS available for it.

    Returns
    -------
    ConstraintModel
        The model, unchanged.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> def phi(q, params):  # a body vertex on an environment edge, written out
    ...     b, c, d, e, f = params
    ...     y, z, theta, _ = q
    ...     x = y + jnp.cos(theta) * c - jnp.sin(theta) * d
    ...     w = z + jnp.sin(theta) * c + jnp.cos(theta) * d
    ...     return e * x + f * w - b
    >>> model = register_model(ConstraintModel("my_vertex_edge", phi, "body", "environment"))
    >>> get_model("my_vertex_edge") is model, model.linear_form is None
    (True, True)
    >>> float(model.phi(jnp.array([0.0, 0.2, 0.0, 0.0]), jnp.array([0.2, 0.0, 0.0, 0.0, 1.0])))
    0.0
    >>> del MODELS["my_vertex_edge"]  # (this example leaves the registry as it was)
    """
    parts = {"body", "head", "environment"}
    if model.vertex_part not in parts or model.edge_part not in parts:
        raise ValueError(f"model {model.name!r}: parts must be among {sorted(parts)}")
    MODELS[model.name] = model
    return model


def get_model(name: str) -> ConstraintModel:
    """Return the registered model called ``name`` (``KeyError`` if unknown)."""
    return MODELS[name]


for _model in (
    ConstraintModel(
        "body_vertex_edge",
        body_vertex_edge,
        "body",
        "environment",
        LinearForm(_xi_body_vertex_edge, _vertex_edge_from_beta, _vertex_edge_beta),
    ),
    ConstraintModel(
        "body_edge_vertex",
        body_edge_vertex,
        "environment",
        "body",
        LinearForm(_xi_body_edge_vertex, _edge_vertex_from_beta, _edge_vertex_beta),
    ),
    ConstraintModel(
        "head_vertex_edge",
        head_vertex_edge,
        "head",
        "environment",
        LinearForm(_xi_head_vertex_edge, _vertex_edge_from_beta, _vertex_edge_beta),
    ),
    ConstraintModel(
        "head_edge_vertex",
        head_edge_vertex,
        "environment",
        "head",
        LinearForm(_xi_head_edge_vertex, _edge_vertex_from_beta, _edge_vertex_beta),
    ),
):
    register_model(_model)
