"""validate: what parses but looks mistaken is found, in one sentence each; and the
errors the data checks add (repeated samples)."""

import dataclasses

import numpy as np
import pytest

from cspace_bayes.cli import main
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.errors import InputError
from cspace_bayes.simulate import simulate_floor_wall
from cspace_bayes.task import Constraint, task_to_toml
from cspace_bayes.validation import noise_from_data, validate


@pytest.fixture(scope="module")
def sim():
    return simulate_floor_wall(seed=3)


def findings(task, frame):
    return validate(task, demonstrations_from_frame(frame, task))


def test_clean_data_raise_nothing(sim):
    assert findings(sim.task, sim.demonstrations) == []


def test_the_noise_seen_in_the_data_is_the_simulated_noise(sim):
    demos = demonstrations_from_frame(sim.demonstrations, sim.task)
    np.testing.assert_allclose(noise_from_data(demos)[:3], sim.task.noise_sd[:3], rtol=0.25)


def test_millimetres_are_suspected(sim):
    frame = sim.demonstrations.assign(y=1000 * sim.demonstrations.y)
    (found,) = [f for f in findings(sim.task, frame) if f.startswith("y spans")]
    assert "millimetres" in found


def test_degrees_read_as_radians_are_suspected(sim):
    frame = sim.demonstrations.assign(theta=6 * sim.demonstrations.theta)
    found = findings(sim.task, frame)
    assert any("more than a half turn" in f and 'angle_unit = "deg"' in f for f in found)


def test_radians_read_as_degrees_are_suspected(sim):
    task = dataclasses.replace(sim.task, angle_unit="deg")
    found = findings(task, sim.demonstrations)
    assert any('angle_unit = "rad"' in f for f in found)


def test_noise_larger_than_the_data_or_misstated(sim):
    noise = sim.task.noise_sd.copy()
    noise[0] = 1.0  # more than y's whole spread
    found = findings(dataclasses.replace(sim.task, noise_sd=noise), sim.demonstrations)
    assert any(f.startswith("the task's noise sd of y, 1 m, is larger") for f in found)
    noise = sim.task.noise_sd / 3  # understated threefold
    found = findings(dataclasses.replace(sim.task, noise_sd=noise), sim.demonstrations)
    understated = [f for f in found if "too narrow" in f]
    assert {f.split()[3] for f in understated} == {"y", "z", "theta", "delta"}
    ratios = [float(f.split(" times")[0].rsplit(" ", 1)[1]) for f in understated]
    assert all(2.4 < r < 3.6 for r in ratios), ratios


def test_unused_unfitted_and_unapproached_constraints(sim):
    task = sim.task
    extra = Constraint("b-99", task.constraints["b-10"].model, *task.constraints["b-10"][2:])
    states = {**task.states, "77": ("b-10", "b-8")}  # b-8 also here, but no sample is
    task = dataclasses.replace(task, constraints={**task.constraints, "b-99": extra}, states=states)
    found = findings(task, sim.demonstrations)
    assert any(f.startswith("no state uses constraint(s) b-99") for f in found)
    # Without the free-space samples before each contact, no contact is approached.
    contact = sim.demonstrations[sim.demonstrations.state != "2"]
    found = findings(sim.task, contact)
    assert sum("is never approached" in f for f in found) == 1  # b-10 starts D1; b-8 follows it
    split = contact.assign(demo=np.where(contact.state == "9", "D2", "D1"))
    found = findings(sim.task, split)
    assert sorted(f.split()[1] for f in found if "never approached" in f) == ["b-10", "b-8"]


def test_a_constraint_only_held_with_another_is_named(sim):
    """The trammel case: b-8's samples all labelled with b-10 too (state 28)."""
    frame = sim.demonstrations.assign(state=sim.demonstrations.state.replace({"9": "28"}))
    found = [f for f in findings(sim.task, frame) if "only ever held together" in f]
    assert found == [
        "constraint b-8 is only ever held together with other contacts (state 28 with b-10): "
        "where they form a mechanism (as a block's two corners on a floor and a wall do), no "
        "motion within those states determines it; demonstrate b-8 alone too, in a state of "
        "its own"
    ]
    demos = demonstrations_from_frame(frame, sim.task)
    found = [f for f in validate(sim.task, demos, mechanisms=True) if "only ever held" in f]
    # Vertex b on the floor and the wall at once sits in their corner: the block can only
    # turn about it, which leaves the wall's angle free.
    assert found == [
        "constraint b-8 is only ever held together with other contacts (state 28 with b-10), "
        "and they form a mechanism (as a block's two corners on a floor and a wall do; "
        "checked at random geometry): no motion within those states determines it; "
        "demonstrate b-8 alone too, in a state of its own"
    ]
    assert not any("only ever held" in f for f in findings(sim.task, sim.demonstrations))


def test_a_constraint_without_samples_is_named(sim):
    frame = sim.demonstrations[sim.demonstrations.state != "9"]
    found = findings(sim.task, frame)
    assert any(f.startswith("constraint b-8 has no samples") for f in found)


def test_repeated_samples_are_an_error(sim):
    frame = sim.demonstrations
    frame = frame.iloc[[0, 1, 2, 2, 3]].reset_index(drop=True)
    with pytest.raises(
        InputError, match=r"data row 4 .*has a sample at t = 0.0166667 already \(data row 3"
    ):
        demonstrations_from_frame(frame, sim.task, "d.csv")


def test_validate_and_fit_print_the_findings(sim, tmp_path, capsys):
    (tmp_path / "task.toml").write_text(task_to_toml(sim.task))
    frame = sim.demonstrations.assign(y=1000 * sim.demonstrations.y)
    frame.to_csv(tmp_path / "d.csv", index=False)
    files = [str(tmp_path / "task.toml"), str(tmp_path / "d.csv")]
    assert main(["validate", *files]) == 0
    out, err = capsys.readouterr()
    assert err.startswith(f"warning: {files[1]}: y spans")
    assert "warning(s) above" in out and "324 samples" in out
    assert main(["fit", *files, "--out", str(tmp_path / "r"), "--method", "tls"]) == 0
    assert "warning: " in capsys.readouterr().err
    sim.demonstrations.to_csv(tmp_path / "d.csv", index=False)
    assert main(["validate", *files]) == 0
    assert "nothing looks mistaken" in capsys.readouterr().out


def test_the_sign_rule_of_each_normal_is_in_the_flags_and_a_fallback_is_warned(
    sim, tmp_path, capsys
):
    """With its free-space samples, each contact is oriented by its approach; without
    them the angle rule decides, and flags.csv and the command line say so."""
    import pandas as pd

    from cspace_bayes.diagnostics import SIGN_RULES

    (tmp_path / "task.toml").write_text(task_to_toml(sim.task))
    sim.demonstrations.to_csv(tmp_path / "d.csv", index=False)
    files = [str(tmp_path / "task.toml"), str(tmp_path / "d.csv")]
    assert main(["fit", *files, "--out", str(tmp_path / "a"), "--method", "tls"]) == 0
    assert "angle rule" not in capsys.readouterr().err
    flags = pd.read_csv(tmp_path / "a" / "flags.csv")
    assert flags.reasons.str.endswith(SIGN_RULES["approach"]).all()
    contact = sim.demonstrations[sim.demonstrations.state != "2"]
    contact.assign(demo=np.where(contact.state == "9", "D2", "D1")).to_csv(
        tmp_path / "d.csv", index=False
    )
    assert main(["fit", *files, "--out", str(tmp_path / "b"), "--method", "tls"]) == 0
    err = capsys.readouterr().err
    assert "warning: the normal's sign of b-10, b-8 follows the angle rule" in err
    flags = pd.read_csv(tmp_path / "b" / "flags.csv")
    assert flags.reasons.str.endswith(SIGN_RULES["angle"]).all()
