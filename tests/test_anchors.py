"""The anchored coordinates: each edge's offset at its data, each vertex relative to an
edge that it touches."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cspace_bayes.anchors import (
    VERTEX_ORIGINS,
    constraint_features,
    from_anchored,
    make_anchors,
    to_anchored,
    vertex_frame,
)
from cspace_bayes.likelihood import Group, arrange, constraint_params
from cspace_bayes.models import Feature, get_model


def four_model_layout():
    """A layout with every built-in model: body vertex b on floor edge 10 (50 samples)
    and on wall edge 8 (20); head vertex c on edge 13; world vertex 5 on body edge g;
    world vertex 1 on head edge e. The samples are random configurations: the anchors
    need only where the data are, not that they fit."""
    rng = np.random.default_rng(7)
    names = ("b-10", "b-8", "c-13", "g-5", "e-1")
    kinds = ("body_vertex_edge",) * 2 + ("head_vertex_edge", "body_edge_vertex", "head_edge_vertex")
    counts = (50, 20, 30, 40, 25)
    groups = tuple(
        Group(rng.normal(size=(n, 4)) * [0.1, 0.1, 0.3, 0.01] + [0.2, 0.3, 0.1, 0.005], (k,), name)
        for k, (n, name) in enumerate(zip(counts, names, strict=True))
    )
    return arrange(
        names,
        tuple(get_model(kind) for kind in kinds),
        tuple(Feature(part, "vertex", v) for part, v in
              (("body", "b"), ("head", "c"), ("environment", "5"), ("environment", "1"))),
        tuple(Feature(part, "edge", e) for part, e in
              (("environment", "10"), ("environment", "8"), ("environment", "13"),
               ("body", "g"), ("head", "e"))),
        (0, 0, 1, 2, 3),
        (0, 1, 2, 3, 4),
        groups,
        np.array([1e-3, 1e-3, 3e-3, 1e-3]),
        fast=False,
    )  # fmt: skip


def _phi_in_frame(model, q, origin, tangent, normal, a, t, u, theta):
    """φ of ``model`` at ``q`` with θ set, the vertex at o + tτ + uν, the normal at ``a``."""
    cd = origin + t * tangent + u * normal
    params = jnp.stack([0.0, cd[0], cd[1], jnp.cos(a), jnp.sin(a)])
    return model.phi(q.at[2].set(theta), params)


def test_each_vertex_is_placed_relative_to_the_edge_of_its_constraint_with_most_samples():
    layout = four_model_layout()
    anchors = make_anchors(layout, framed=range(len(layout.vertices)))
    samples = layout.constraint_samples
    assert {layout.models[k].name for k in range(len(layout.constraints))} == set(VERTEX_ORIGINS)
    for v, k in enumerate(anchors.vertex_ref):
        users = [j for j in range(len(layout.constraints)) if layout.vertex_of[j] == v]
        assert layout.vertex_of[k] == v and samples[k] == max(samples[j] for j in users)
        q = np.concatenate([g.q for g in layout.groups if k in g.constraints])
        np.testing.assert_allclose(anchors.vertex_q[v], q.mean(axis=0), rtol=1e-12)
    names = layout.constraints
    assert [names[k] for k in anchors.vertex_ref] == ["b-10", "c-13", "g-5", "e-1"]
    nv = len(layout.vertices)
    assert make_anchors(layout, anchored=False, framed=range(nv)).vertex_ref == (-1,) * nv
    assert make_anchors(layout).vertex_ref == (-1,) * nv  # the mode search frames none
    assert make_anchors(layout, framed=(1,)).vertex_ref == (-1, 2, -1, -1)
    # only on the edges allowed: vertex b on edge 8 (b-8, fewer samples) or not at all
    assert make_anchors(layout, framed=(0,), on_edges=(1,)).vertex_ref == (1, -1, -1, -1)
    assert make_anchors(layout, framed=(0,), on_edges=(2,)).vertex_ref == (-1,) * nv


def test_a_vertex_is_its_lever_arm_along_the_edge_and_its_offset_across_it():
    r"""With (c, d) = o + tτ + uν at the anchor q̄ of the vertex's constraint k, for each
    of the four models: φ_k(q̄) = u − s' (u moves φ_k only with the offset), ∂φ_k/∂θ at
    q̄ is ±t (the lever arm that θ's sweep fixes) and ∂²φ_k/∂θ∂u = 0 there, so u alone
    is what only the second order in θ − θ̄ sees: the direction a narrow sweep leaves
    free, straight whatever the normal."""
    layout = four_model_layout()
    anchors = make_anchors(layout, framed=range(len(layout.vertices)))
    seen = set()
    for v, k in enumerate(anchors.vertex_ref):
        model, q = layout.models[k], anchors.vertex_q[v]
        alpha = jnp.asarray(np.full(len(layout.edges), 0.3))  # any normals
        origin, normal = (np.asarray(a) for a in vertex_frame(layout, anchors, v, alpha))
        assert np.linalg.norm(normal) == pytest.approx(1.0, abs=1e-15)
        tangent = np.array([-normal[1], normal[0]])
        a = float(alpha[layout.edge_of[k]])

        phi = functools.partial(_phi_in_frame, model, q, origin, tangent, normal, a)
        t, u, theta = 0.31, -0.17, float(q[2])
        at_origin = float(phi(0.0, 0.0, theta))
        assert float(phi(t, u, theta)) - at_origin == pytest.approx(u, abs=1e-14)
        lever = float(jax.grad(phi, argnums=2)(t, u, theta))
        assert abs(lever) == pytest.approx(t, abs=1e-14)
        cross = float(jax.grad(jax.grad(phi, argnums=2), argnums=1)(t, u, theta))
        assert cross == pytest.approx(0.0, abs=1e-14)
        seen.add(model.name)
    assert seen == set(VERTEX_ORIGINS)


def test_the_map_withvertex_frames_inverts_and_keeps_volume(rng):
    layout = four_model_layout()
    anchors = make_anchors(layout, framed=range(len(layout.vertices)))
    flat = rng.normal(size=layout.size) * 0.3
    y = to_anchored(layout, anchors, flat)
    back = np.asarray(from_anchored(layout, anchors, jnp.asarray(y)))
    np.testing.assert_allclose(back, flat, rtol=0, atol=1e-14)
    jac = np.asarray(jax.jacfwd(lambda y: from_anchored(layout, anchors, y))(jnp.asarray(y)))
    assert abs(np.linalg.det(jac)) == pytest.approx(1.0, rel=1e-12)
    # a vertex's coordinates are a turn of (c, d) about its origin: lengths are kept
    nv = len(layout.vertices)
    assert not np.allclose(y[: 2 * nv], flat[: 2 * nv])


def test_a_vertex_placed_on_an_edge_moves_with_the_edges_normal():
    """Vertex b is placed relative to edge 10 (b-10, its constraint with more samples), so
    turning edge 10 moves b-8 as well, whose own features are vertex b and edge 8."""
    layout = four_model_layout()
    anchors = make_anchors(layout, framed=range(len(layout.vertices)))
    names, nv = layout.constraints, len(layout.vertices)
    edge_10 = nv + [e.name for e in layout.edges].index("10")
    b8 = names.index("b-8")
    assert edge_10 in constraint_features(layout, anchors, b8)
    assert edge_10 not in constraint_features(layout, make_anchors(layout), b8)
    y = jnp.asarray(to_anchored(layout, anchors, np.full(layout.size, 0.2)))
    before = constraint_params(layout, from_anchored(layout, anchors, y))
    turned = y.at[2 * edge_10 + 1].add(0.01)  # feature f's slots are 2f, 2f + 1
    after = constraint_params(layout, from_anchored(layout, anchors, turned))
    assert float(jnp.abs(after[b8, 1:3] - before[b8, 1:3]).max()) > 1e-4  # b-8's vertex moved


def test_a_loose_vertex_is_framed_where_its_spread_exceeds_its_swing():
    """framed_vertices frames a loose vertex on a loose edge when its Laplace sd along the
    edge's normal is at least its distance from its origin times the normal's sd, and
    not when the normal is the looser of the two (it would swing a vertex the data fix)."""
    from cspace_bayes.posterior import Mode
    from cspace_bayes.sampling.blocks import framed_vertices

    layout = four_model_layout()
    nv = len(layout.vertices)
    flat = np.full(layout.size, 0.3)
    loose = (0, nv + 0)  # vertex b and edge 10 (b-10: vertex b's most-sampled constraint)

    def mode(vertex_sd, angle_sd):
        sd = np.full(layout.size, 1e-3)
        sd[list(layout.vertex_slots(0))] = vertex_sd
        sd[layout.angle_index[0]] = angle_sd
        return Mode(flat, np.diag(sd**-2.0), True, "", 0, 0.0)

    # vertex b at (0.3, 0.3), 0.42 m from the body's origin
    assert framed_vertices(layout, mode(0.1, 0.01), loose) == ([0], [0])  # 0.1 >= 0.0042
    assert framed_vertices(layout, mode(0.001, 0.01), loose) == ([], [0])  # 0.001 < 0.0042
    assert framed_vertices(layout, mode(0.1, 0.01), (0,)) == ([], [])  # no loose edge
