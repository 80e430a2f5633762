"""The task file: what it means, and one clear error for each kind of bad input."""

import math

import numpy as np
import pytest

from cspace_bayes import InputError, load_task
from cspace_bayes.task import task_to_toml
from tests.helpers import good, write


def test_spec_example_loads(tmp_path):
    task = load_task(write(tmp_path, good()))
    assert task.name == "spindle-insertion"
    assert list(task.constraints) == ["h-3", "b-10", "d-16"]
    assert task.states["27"] == ("b-10", "h-3")
    assert task.states["54"] == ("b-10", "d-16")  # bare keys are labels as text
    assert task.states["2"] == ()
    h3 = task.constraints["h-3"]
    assert (h3.vertex.part, h3.edge.part) == ("body", "environment")
    assert task.constraints["d-16"].vertex.part == "head"
    np.testing.assert_allclose(task.noise_sd, [0.00076, 0.00076, 0.0026, 0.00076])


def test_degrees_are_converted_to_radians(tmp_path):
    task = load_task(write(tmp_path, good("deg")))
    assert task.noise_sd[2] == pytest.approx(math.radians(0.15))
    assert task.tolerance_angle == pytest.approx(math.radians(1.0))


@pytest.mark.parametrize("unit", ["rad", "deg"])
def test_round_trip_through_toml(tmp_path, unit):
    task = load_task(write(tmp_path, good(unit)))
    again = load_task(write(tmp_path, task_to_toml(task), "again.toml"))
    np.testing.assert_allclose(again.noise_sd, task.noise_sd, rtol=1e-15)
    assert again.tolerance_angle == pytest.approx(task.tolerance_angle, rel=1e-15)
    assert again.constraints == task.constraints
    assert again.states == task.states


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        (
            'model = "head_vertex_edge"',
            'model = "head_vertex_edges"',
            r"constraints\.\"d-16\"\.model: unknown model 'head_vertex_edges' "
            r"\(did you mean 'head_vertex_edge'\?\)",
        ),
        (
            '"27" = ["b-10", "h-3"]',
            '"27" = ["b-10", "h-4"]',
            r"states\.\"27\": constraint 'h-4' is not defined in \[constraints\]",
        ),
        (
            'vertex = "d", edge = "16"',
            'vertex = "b", edge = "16"',
            r"vertex 'b' is on the head here but on the body in constraint 'b-10'",
        ),
        ('angle_unit = "rad"', 'angle_unit = "grad"', r"angle_unit: 'grad' is not an angle unit"),
        ("length = 0.002", "length = -0.002", r"tolerance\.length: -0\.002 is not positive"),
        ("y = 0.00076\n", "", r"noise\.y: missing"),
        ("[states]", "[stats]", r"\[states\]: missing table"),
        ('"2"  = []', '"2"  = [3]', r"states\.\"2\": is not a list of constraint names"),
        (', edge = "3" }', " }", r"constraints\.\"h-3\": has no 'edge'"),
        ("[states]", "[likelihood]\nrobust = 1\n\n[states]", r"likelihood\.robust: 1 is not"),
        (
            "[states]",
            '[likelihood]\nnoise_scales = "free"\n\n[states]',
            r"likelihood\.noise_scales: 'free' is not a choice",
        ),
        (
            "[states]",
            "[likelihood]\nrobustness = true\n\n[states]",
            r"likelihood\.robustness: unknown key \(did you mean 'robust'\?\)",
        ),
        (
            "[states]",
            "[prior]\nbodylength_scale = 0.2\n\n[states]",
            r"prior\.bodylength_scale: unknown key \(did you mean 'body_length_scale'\?\); use "
            r"length_scale, body_length_scale",
        ),
        (
            "[states]",
            "[prior]\nhead_length_scale = 0\n\n[states]",
            r"prior\.head_length_scale: 0 is not positive",
        ),
    ],
)
def test_bad_task_files_name_the_key(tmp_path, old, new, expected):
    text = good()
    assert old in text
    path = write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(InputError, match=expected) as info:
        load_task(path)
    assert str(path) in str(info.value)
    assert ";" in str(info.value)  # the problem, then the fix


def test_the_likelihood_keys_default_to_the_plain_model_and_round_trip(tmp_path):
    task = load_task(write(tmp_path, good()))
    assert (task.robust, task.noise_scales) == (False, "fixed")
    assert "[likelihood]" not in task_to_toml(task)  # the defaults are not written
    text = good().replace(
        "[states]", '[likelihood]\nrobust = true\nnoise_scales = "inferred"\n\n[states]'
    )
    task = load_task(write(tmp_path, text))
    assert (task.robust, task.noise_scales) == (True, "inferred")
    again = load_task(write(tmp_path, task_to_toml(task), "again.toml"))
    assert (again.robust, again.noise_scales) == (True, "inferred")


def test_empty_task_file(tmp_path):
    with pytest.raises(InputError, match="the task file is empty"):
        load_task(write(tmp_path, "\n"))


def test_toml_syntax_error(tmp_path):
    with pytest.raises(InputError, match=r"not valid TOML \(.*line 3"):
        load_task(write(tmp_path, 'name = "x"\n\n[noise\ny = 1\n'))


def test_missing_task_file(tmp_path):
    with pytest.raises(InputError, match="cannot read the task file"):
        load_task(tmp_path / "nope.toml")


def test_a_part_may_have_its_own_prior_length_scale_and_it_round_trips(tmp_path):
    task = load_task(write(tmp_path, good()))
    assert task.part_length_scales == () and task.prior_scale("body") == 1.0
    text = good().replace("[states]", "[prior]\nbody_length_scale = 0.2\n\n[states]")
    task = load_task(write(tmp_path, text))
    assert task.length_scale == 1.0 and task.part_length_scales == (("body", 0.2),)
    assert [task.prior_scale(p) for p in ("body", "head", "environment")] == [0.2, 1.0, 1.0]
    # (b, c, d) of each constraint: b from its edge's part, c and d from its vertex's.
    np.testing.assert_array_equal(
        task.prior_scales(["h-3", "d-16"]), [[1.0, 0.2, 0.2], [1.0, 1.0, 1.0]]
    )
    again = load_task(write(tmp_path, task_to_toml(task), "again.toml"))
    assert again.part_length_scales == (("body", 0.2),) and again.length_scale == 1.0
