"""The normal's sign convention: the approach side, else the angle in (−π/2, π/2]."""

import numpy as np

from cspace_bayes.models import MODELS
from cspace_bayes.orientation import APPROACH_WINDOW, approach_samples, flip, orient

MODEL = MODELS["body_vertex_edge"]
NOISE = np.array([0.00076, 0.00076, 0.0026, 0.00076])


def test_approach_samples_are_the_ones_just_before_each_activation():
    holds = np.array([0, 0, 1, 1, 0, 0, 0, 1, 0] + [0] * 20 + [1], dtype=bool)
    demo = np.array(["A"] * 9 + ["B"] * 21)
    idx = approach_samples(holds, demo)
    assert list(idx[:2]) == [0, 1]
    assert list(idx[2:5]) == [4, 5, 6]
    assert len(idx[5:]) == APPROACH_WINDOW and idx[-1] == 28  # window, within demo B
    assert not holds[idx].any()
    # A constraint already active at a demonstration's first sample has no approach.
    assert approach_samples(np.array([1, 1, 0], dtype=bool), np.array(["A"] * 3)).size == 0


def test_orient_by_approach_side():
    params = np.array([0.2, 0.0, -0.011, 0.0, 1.0])  # floor z = 0.2 under a body vertex
    q_above = np.array([[0.0, 0.211 + h, 0.0, 0.0] for h in np.linspace(0.006, 0.001, 10)])
    out, rule = orient(flip(params), MODEL, q_above, NOISE)
    np.testing.assert_allclose(out, params)
    assert rule == "approach"
    q_below = q_above.copy()
    q_below[:, 1] = 0.211 - (q_above[:, 1] - 0.211)
    out, _ = orient(params, MODEL, q_below, NOISE)
    np.testing.assert_allclose(out, flip(params))


def test_angle_rule_when_the_approach_cannot_tell():
    params = np.array([0.2, 0.0, -0.011, -0.6, -0.8])
    q_on = np.array([[0.0, 0.0, 0.0, 0.0]]) * 0  # no samples
    out, rule = orient(params, MODEL, q_on[:0], NOISE)
    assert rule == "angle" and out[3] > 0
    vertical = np.array([0.2, 0.0, 0.0, 0.0, -1.0])
    out, _ = orient(vertical, MODEL, q_on[:0], NOISE)
    assert out[4] == 1.0  # angle π/2 is in (−π/2, π/2]; −π/2 is not
