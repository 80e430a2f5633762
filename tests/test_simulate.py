"""The simulated spindle scene: exact truth, the structure the issue asks for, reproducible."""

import jax
import numpy as np
import pandas as pd
import pytest

from cspace_bayes.models import MODELS
from cspace_bayes.simulate import RATE_HZ, simulate_spindle


@pytest.mark.slow
def test_true_configurations_lie_on_every_surface_of_their_state(spindle):
    state = spindle.demonstrations["state"].to_numpy()
    truth = spindle.truth.set_index("constraint")
    for label, names in spindle.task.states.items():
        rows = spindle.true_q[state == label]
        for name in names:
            model = spindle.task.constraints[name].model
            phi = jax.vmap(model.phi, (0, None))(rows, truth.loc[name].to_numpy())
            assert np.max(np.abs(phi)) < 1e-9, (label, name)


@pytest.mark.slow
def test_scene_structure(spindle):
    task = spindle.task
    assert len(task.constraints) >= 9
    assert {c.model.name for c in task.constraints.values()} == set(MODELS)
    sizes = {len(v) for v in task.states.values()}
    assert {0, 1, 2, 3} <= sizes
    edge_users = pd.Series([c.edge for c in task.constraints.values()]).value_counts()
    vertex_users = pd.Series([c.vertex for c in task.constraints.values()]).value_counts()
    assert edge_users.max() >= 2  # h-3 and j-3 on the support's top 3
    assert vertex_users[vertex_users.index.map(lambda f: f.part == "head")].max() >= 2
    df = spindle.demonstrations
    assert df["demo"].nunique() == 6
    last = df.groupby("demo")["state"].last()
    assert (last == "1").all() and len(task.states["1"]) == 3  # fully assembled
    np.testing.assert_allclose(np.diff(df[df.demo == "D1"]["t"]), 1 / RATE_HZ)


def _range_deg(spindle, states):
    rows = spindle.true_q[spindle.demonstrations["state"].isin(states).to_numpy()]
    return np.degrees(np.ptp(rows[:, 2]))


@pytest.mark.slow
def test_coverage_patterns_of_the_paper(spindle):
    df = spindle.demonstrations
    holds = {
        n: [s for s, names in spindle.task.states.items() if n in names]
        for n in spindle.task.constraints
    }
    # j-3 in passing: one demonstration, under a second of data.
    j3 = df[df.state.isin(holds["j-3"])]
    assert j3.demo.nunique() == 1 and len(j3) < RATE_HZ
    # pivotal b-10 and h-3: in every demonstration, over a wide range of θ.
    for name in ("b-10", "h-3"):
        assert df[df.state.isin(holds[name])].demo.nunique() >= 5
        assert _range_deg(spindle, holds[name]) > 10
    # c-15 confined by the geometry to a few degrees; c-13 crossed at constant θ.
    assert _range_deg(spindle, holds["c-15"]) < 5
    assert _range_deg(spindle, holds["c-13"]) < 0.5
    # e-1: one wide noisy path, θ over some 25° and δ over 0–11 mm or more.
    e1 = spindle.true_q[df.state.isin(holds["e-1"]).to_numpy()]
    assert np.degrees(np.ptp(e1[:, 2])) > 20 and np.ptp(e1[:, 3]) > 0.010
    assert e1[:, 3].min() > -1e-4


@pytest.mark.slow
def test_noise_is_polhemus_like_and_seeded(spindle):
    residual = spindle.demonstrations[["y", "z", "theta", "delta"]].to_numpy() - spindle.true_q
    np.testing.assert_allclose(
        residual.std(axis=0), [0.00076, 0.00076, np.radians(0.15), 0.00076], rtol=0.05
    )
    again = simulate_spindle(seed=0)
    pd.testing.assert_frame_equal(again.demonstrations, spindle.demonstrations)
    other = simulate_spindle(seed=1)
    assert not np.allclose(other.demonstrations["y"], spindle.demonstrations["y"])
    np.testing.assert_array_equal(other.true_q, spindle.true_q)


@pytest.mark.slow
def test_truth_table_matches_the_documented_geometry(spindle):
    # The geometry table of docs/simulator.md, written out by hand (not from the scene).
    angle = np.radians(-120)
    ramp = (np.cos(angle), np.sin(angle))
    expected = {
        "h-3": (0.30, 0.50, -0.011, 0, 1),
        "j-3": (0.30, 0.44, -0.011, 0, 1),
        "b-10": (0.20, 0.0, -0.011, 0, 1),
        "b-8": (-0.12, 0.0, -0.011, 1, 0),
        "g-5": (0.011, 0.05, 0.245, 0, 1),
        "c-13": (0.52 * ramp[0] + 0.26 * ramp[1], 0.586, 0.011, *ramp),
        "d-14": (-0.50, 0.586, -0.011, -1, 0),
        "d-16": (0.21, 0.586, -0.011, 0, 1),
        "c-15": (-0.60, 0.586, 0.011, -1, 0),
        "e-1": (0.586, 0.50, 0.30, 1, 0),
    }
    assert list(spindle.truth.columns) == ["constraint", "b", "c", "d", "e", "f"]
    assert sorted(spindle.truth.constraint) == sorted(expected)
    for row in spindle.truth.itertuples():
        np.testing.assert_allclose(
            [row.b, row.c, row.d, row.e, row.f], expected[row.constraint], atol=1e-12
        )
