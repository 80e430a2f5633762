"""The catalogue of random scenes: its guarantees over many seeds, its spread, its files."""

import numpy as np
import pandas as pd
import pytest

from cspace_bayes.catalogue import (
    CONTACT_TOLERANCE,
    MAX_CONSTRAINTS,
    random_scene,
    scene_guarantees,
    simulate_random,
)
from cspace_bayes.cli import main
from cspace_bayes.simulate import Scene

SEEDS = range(30)


@pytest.fixture(scope="module")
def catalogue():
    """30 scenes and their true paths (generation only, no fit: about 30 s, so the tests
    that use them are in the slow tier)."""
    scenes = [random_scene(seed) for seed in SEEDS]
    return scenes, [s.paths for s in scenes]


def _steps(path):
    """The largest move of the spindle's frame between two samples of a demonstration."""
    same = path.frame.demo.to_numpy()[1:] == path.frame.demo.to_numpy()[:-1]
    return np.abs(np.diff(path.q[:, :2], axis=0)).max(axis=1)[same].max()


@pytest.mark.slow
def test_every_scene_keeps_the_guarantees(catalogue):
    for scene, path in zip(*catalogue, strict=True):
        assert scene_guarantees(scene.scene, path.frame, path.q) == [], scene.seed
        assert _steps(path) < 0.05, scene.seed  # continuous paths: under 6 m/s at 120 Hz


def test_the_guarantees_are_checked():
    """Each guarantee, broken on purpose, is reported."""
    scene = Scene(
        vertices={"a": (0.1, 0.0)},
        edges={"1": (0.2, 0.0, 1.0)},
        constraints={"a-1": ("body_vertex_edge", "a", "1")},
        states={"0": (), "1": ("a-1",)},
    )
    q = np.array([[0.0, 0.3, 0.0, 0.0], [0.0, 0.2, 0.0, 0.0], [0.0, 0.2, 0.0, 0.0]])
    frame = pd.DataFrame({"demo": "D1", "state": ["0", "1", "1"]})
    assert scene_guarantees(scene, frame, q) == []
    off = q.copy()
    off[2, 1] += 10 * CONTACT_TOLERANCE
    assert "a-1: |φ| up to" in scene_guarantees(scene, frame, off)[0]
    below = q.copy()
    below[0, 1] = 0.1  # the sample before the contact is on the far side
    assert scene_guarantees(scene, frame, below) == ["a-1 is approached from φ ≤ 0"]
    negative = q.copy()
    negative[:, 3] = -1e-6
    assert scene_guarantees(scene, frame, negative) == ["δ down to -1.00e-06"]
    started = pd.DataFrame({"demo": "D1", "state": ["1", "1", "1"]})
    assert scene_guarantees(scene, started, q[[1, 1, 2]]) == [
        "a-1 is active at a demonstration's start"
    ]
    assert scene_guarantees(scene, frame.assign(state="0"), q) == ["a-1 has no data"]
    turned = q.copy()
    turned[0, 2] = 2.0
    assert scene_guarantees(scene, frame, turned) == ["|θ| up to 115°"]
    away = q + np.array([1.5, 0, 0, 0])
    assert scene_guarantees(scene, frame, away) == ["the spindle's frame 1.50 m from the origin"]


@pytest.mark.slow
def test_the_catalogue_spans_what_it_promises(catalogue):
    scenes, paths = catalogue
    counts = [len(s.scene.constraints) for s in scenes]
    assert min(counts) >= 4 and max(counts) <= MAX_CONSTRAINTS and len(set(counts)) >= 8
    models = {m for s in scenes for m, _, _ in s.scene.constraints.values()}
    assert models == set(_BUILT_IN)
    sizes = {len(v) for s in scenes for v in s.scene.states.values()}
    assert sizes == {0, 1, 2, 3}
    demos = [len(s.demonstrations) for s in scenes]
    assert min(demos) >= 2 and max(demos) <= 8
    coverages = {c for s in scenes for c in s.coverage.values()}
    assert coverages == {"wide", "narrow", "passing", "theta_constant", "confined"}
    lengths = [s.length for s in scenes]
    assert 0.2 <= min(lengths) and max(lengths) <= 0.8
    noise = np.array([s.noise_sd for s in scenes])
    assert 0.0002 <= noise[:, [0, 1, 3]].min() and noise[:, [0, 1, 3]].max() <= 0.002
    assert np.radians(0.05) <= noise[:, 2].min() and noise[:, 2].max() <= np.radians(0.5)
    shared = 0
    for s in scenes:
        features = [f for _, v, e in s.scene.constraints.values() for f in (v, e)]
        shared += len(features) > len(set(features))
    assert shared >= 21  # most scenes share a feature between constraints (25 of 30)
    # Contact transitions: some demonstration goes from one contact state to another.
    transitions = 0
    for path in paths:
        states = path.frame.state.to_numpy()
        change = (states[1:] != states[:-1]) & (states[1:] != "0") & (states[:-1] != "0")
        transitions += change.any()
    assert transitions >= 21  # 27 of 30


_BUILT_IN = ("body_vertex_edge", "body_edge_vertex", "head_vertex_edge", "head_edge_vertex")


@pytest.mark.slow
def test_theta_constant_coverage_holds_theta(catalogue):
    scenes, paths = catalogue
    seen = 0
    for scene, path in zip(scenes, paths, strict=True):
        for name, pattern in scene.coverage.items():
            if pattern != "theta_constant":
                continue
            labels = [k for k, v in scene.scene.states.items() if name in v]
            theta = path.q[path.frame.state.isin(labels).to_numpy(), 2]
            # Held while sliding; a state entered later (another constraint) may turn it.
            seen += np.ptp(theta) < np.radians(2.0)
    assert seen >= 18  # 26 of 26 on seeds 0-29


def test_a_seed_gives_one_scene():
    a, b = simulate_random(7, constraints=3), simulate_random(7, constraints=3)
    pd.testing.assert_frame_equal(a.demonstrations, b.demonstrations)
    pd.testing.assert_frame_equal(a.truth, b.truth)
    c = simulate_random(8, constraints=3)
    assert not a.truth[["b", "c", "d"]].equals(c.truth[["b", "c", "d"]])


def test_constraints_out_of_range_are_refused():
    with pytest.raises(ValueError, match="constraints must be 1 to 12, not 13"):
        random_scene(0, constraints=13)


def test_simulate_random_writes_the_four_files(tmp_path, capsys):
    out = tmp_path / "scene"
    assert main(["simulate", "random", "--seed", "3", "--constraints", "2", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        ".cspace-bayes",
        "demonstrations.csv",
        "task.toml",
        "true_configurations.csv",
        "truth.csv",
    ]
    truth = pd.read_csv(out / "truth.csv")
    assert list(truth.columns)[:10] == [
        *("constraint", "b", "c", "d", "e", "f"),
        *("kcr_b", "kcr_c", "kcr_d", "kcr_angle"),
    ]
    assert len(truth) == 2 and (truth[["kcr_b", "kcr_c", "kcr_d", "kcr_angle"]] > 0).all().all()
    data = pd.read_csv(out / "demonstrations.csv", dtype={"state": str})
    true = pd.read_csv(out / "true_configurations.csv", dtype={"state": str})
    assert list(true.columns) == list(data.columns)
    pd.testing.assert_frame_equal(true[["demo", "t", "state"]], data[["demo", "t", "state"]])
    sim = simulate_random(3, constraints=2)
    np.testing.assert_allclose(true[["y", "z", "theta", "delta"]].to_numpy(), sim.true_q)
    # The task's noise is the scene's, and the data's errors have that size.
    error = data[["y", "z", "theta", "delta"]].to_numpy() - sim.true_q
    np.testing.assert_allclose(error.std(axis=0), sim.task.noise_sd, rtol=0.15)
    assert "true_configurations.csv" in capsys.readouterr().out


def test_constraints_is_for_random_scenes_only(tmp_path, capsys):
    args = ["simulate", "spindle", "--constraints", "3", "--out", str(tmp_path / "s")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--constraints applies to simulate random only" in err
    assert not (tmp_path / "s").exists()
