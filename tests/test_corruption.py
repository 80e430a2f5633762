"""The simulators' defects: label lag at transitions, glitches, misstated noise."""

import numpy as np
import pandas as pd
import pytest

from cspace_bayes.cli import main
from cspace_bayes.corruption import GLITCH, MAX_LAG, corrupt
from cspace_bayes.simulate import simulate_floor_wall


@pytest.fixture(scope="module")
def sim():
    return simulate_floor_wall(seed=2)


def test_nothing_asked_changes_nothing(sim):
    out = corrupt(sim)
    pd.testing.assert_frame_equal(out.sim.demonstrations, sim.demonstrations)
    assert (out.corrupted == "").all()


def test_label_lag_carries_the_previous_label_into_the_next_state(sim):
    out = corrupt(sim, mislabel=1.0, seed=5)
    given = out.sim.demonstrations.state.to_numpy()
    wrong = given != out.true_state
    assert (out.corrupted[wrong] == "label").all() and (out.corrupted[~wrong] == "").all()
    # Every transition lags by 1-3 samples, each carrying the label before it.
    changes = np.flatnonzero(out.true_state[1:] != out.true_state[:-1]) + 1
    for i in changes:
        lag = 0
        while i + lag < len(given) and wrong[i + lag]:
            assert given[i + lag] == out.true_state[i - 1]
            lag += 1
        assert 1 <= lag <= MAX_LAG
    np.testing.assert_array_equal(out.sim.demonstrations.y, sim.demonstrations.y)


def test_glitches_are_large_and_as_many_as_asked(sim):
    out = corrupt(sim, outliers=0.2, seed=1)
    hit = out.corrupted == "glitch"
    assert 0.12 < hit.mean() < 0.28
    error = (
        out.sim.demonstrations[["y", "z", "theta"]].to_numpy()
        - sim.demonstrations[["y", "z", "theta"]].to_numpy()
    )
    assert np.all(np.abs(error[hit]) >= 0.5 * np.array(GLITCH[:3]) - 1e-12)
    assert np.all(np.abs(error[hit]) <= np.array(GLITCH[:3]) + 1e-12)
    assert np.all(error[~hit] == 0)


def test_the_noise_is_scaled_but_the_task_keeps_its_figure(sim):
    out = corrupt(sim, noise_scale=1.5)
    before = sim.demonstrations[["y", "z", "theta", "delta"]].to_numpy() - sim.true_q
    after = out.sim.demonstrations[["y", "z", "theta", "delta"]].to_numpy() - sim.true_q
    np.testing.assert_allclose(after, 1.5 * before, atol=1e-15)
    np.testing.assert_array_equal(out.sim.task.noise_sd, sim.task.noise_sd)


def test_bad_shares_are_refused(sim):
    with pytest.raises(ValueError, match=r"mislabel must be a share from 0 to 1, not 1\.5"):
        corrupt(sim, mislabel=1.5)
    with pytest.raises(ValueError, match="noise_scale must be positive"):
        corrupt(sim, noise_scale=0)


def test_simulate_writes_the_true_labels_beside_the_corrupted_ones(tmp_path, capsys):
    out = tmp_path / "s"
    args = ["simulate", "random", "--seed", "3", "--constraints", "2", "--out", str(out)]
    args += ["--mislabel", "1", "--outliers", "0.01", "--noise-scale", "1.5"]
    assert main(args) == 0
    data = pd.read_csv(out / "demonstrations.csv", dtype={"state": str})
    true = pd.read_csv(out / "true_configurations.csv", dtype={"state": str, "corrupted": str})
    assert "corrupted" in true.columns
    lagged = (data.state != true.state).to_numpy()
    assert lagged.any()
    assert true.corrupted.fillna("").str.contains("label")[lagged].all()
    assert true.corrupted.fillna("").str.contains("glitch").any()


def test_simulate_refuses_a_share_above_one(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["simulate", "spindle", "--out", "x", "--outliers", "2"])
    assert stop.value.code == 2
    assert "--outliers: 2 is not a share from 0 to 1" in capsys.readouterr().err
