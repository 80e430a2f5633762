"""Paths through the whole library that no other test takes: a user's own model, the
independent mode, degrees and Parquet files, the head models against the truth, and the
command line's exit codes for argument errors."""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import cspace_bayes as cb
from cspace_bayes.cli import main
from cspace_bayes.models import MODELS, ConstraintModel
from cspace_bayes.simulate import FLOOR_WALL_TRUTH, simulate_floor_wall
from cspace_bayes.task import Constraint, task_to_toml


def _user_phi(q, params):
    """A body vertex on an environment edge, written out by hand (no linear form)."""
    b, c, d, e, f = params
    y, z, theta, _ = q
    x = y + jnp.cos(theta) * c - jnp.sin(theta) * d
    w = z + jnp.sin(theta) * c + jnp.cos(theta) * d
    return e * x + f * w - b


@pytest.fixture
def user_model():
    model = cb.register_model(ConstraintModel("user_vertex_edge", _user_phi, "body", "environment"))
    yield model
    del MODELS[model.name]


def _with_model(task, model):
    constraints = {
        name: Constraint(name, model, c.vertex, c.edge) for name, c in task.constraints.items()
    }
    return dataclasses.replace(task, constraints=constraints)


@pytest.mark.slow
def test_a_user_model_without_a_linear_form_fits_as_the_builtin_and_tls_refuses(user_model):
    sim = simulate_floor_wall(seed=2)
    task = _with_model(sim.task, user_model)
    builtin = cb.build_problem(sim.task, cb.demonstrations_from_frame(sim.demonstrations, sim.task))
    user = cb.build_problem(task, cb.demonstrations_from_frame(sim.demonstrations, task))
    with pytest.raises(cb.InputError, match="has no linear form, so --method tls cannot fit it"):
        cb.fit(user, "tls")
    expected = cb.fit(builtin, "map")
    got = cb.fit(user, "map")  # another start (no FNS without a linear form), the same mode
    np.testing.assert_allclose(got.params, expected.params, atol=1e-7)
    np.testing.assert_allclose(got.sd, expected.sd, rtol=1e-5)
    truth = np.array(list(FLOOR_WALL_TRUTH.values()))
    assert np.all(np.abs(got.params - truth)[:, :3] < 4 * got.sd[:, :3])


@pytest.mark.slow
def test_independent_mode_through_the_command_line_save_load_report_and_denoise(tmp_path, capsys):
    sim = simulate_floor_wall(seed=5)
    (tmp_path / "task.toml").write_text(task_to_toml(sim.task), encoding="utf-8")
    sim.demonstrations.to_csv(tmp_path / "data.csv", index=False)
    args = ["fit", str(tmp_path / "task.toml"), str(tmp_path / "data.csv")]
    out = tmp_path / "R"
    assert main([*args, "--out", str(out), "--method", "map", "--mode", "independent"]) == 0
    results = cb.load_results(out)
    assert results.posterior["posterior"].attrs["sharing"] == "independent"
    summary = results.summary().set_index(["constraint", "parameter"])
    for name, params in FLOOR_WALL_TRUTH.items():
        for p, value in zip("bcd", params[:3], strict=False):
            row = summary.loc[(name, p)]
            assert abs(row["mean"] - value) < 4 * row["sd"], (name, p)
    assert (out / "report.html").read_text(encoding="utf-8").count("<img") >= 2
    denoised = tmp_path / "clean.csv"
    den = ["denoise", *args[1:], "--posterior", str(out), "--out", str(denoised), "--draws", "5"]
    assert main(den) == 0
    assert len(pd.read_csv(denoised)) == len(sim.demonstrations)


@pytest.mark.slow
def test_degrees_and_parquet_end_to_end(tmp_path, capsys):
    sim = simulate_floor_wall(seed=6)
    task = dataclasses.replace(sim.task, angle_unit="deg")  # angles inside stay radians
    (tmp_path / "task.toml").write_text(task_to_toml(task), encoding="utf-8")
    data = sim.demonstrations.copy()
    data["theta"] = np.degrees(data["theta"])
    data.to_parquet(tmp_path / "data.parquet", index=False)
    args = ["fit", str(tmp_path / "task.toml"), str(tmp_path / "data.parquet")]
    out = tmp_path / "R"
    assert main([*args, "--out", str(out), "--method", "map"]) == 0
    summary = pd.read_csv(out / "summary.csv").set_index(["constraint", "parameter"])
    for name, params in FLOOR_WALL_TRUTH.items():  # the same geometry, read in degrees
        for p, value in zip("bcd", params[:3], strict=False):
            row = summary.loc[(name, p)]
            assert abs(row["mean"] - value) < 4 * row["sd"], (name, p)
    clean = tmp_path / "clean.parquet"
    den = ["denoise", *args[1:], "--posterior", str(out), "--out", str(clean), "--draws", "5"]
    assert main(den) == 0
    table = pd.read_parquet(clean)
    moved = table[table.status == "projected"]
    # theta_denoised is in the task's unit (degrees): within a few noise sds of theta.
    noise_deg = math.degrees(sim.task.noise_sd[2])
    assert np.all(np.abs(moved.theta_denoised - moved.theta) < 6 * noise_deg)
    assert main(["report", str(out), "--out", str(tmp_path / "page.html")]) == 0
    assert " deg" in (out / "flags.csv").read_text()  # theta's range in the task's unit


@pytest.mark.slow
def test_every_constraint_of_the_spindle_head_models_too_is_within_4_sds_of_the_truth(
    spindle, spindle_map
):
    # All but the loose ones (g-5, c-13, c-15: their posterior is a curved tube, where the
    # Laplace sds are known to fail, docs/model.md), whose sds of b, c, d reach 0.1 m.
    _, result = spindle_map
    truth = spindle.truth.set_index("constraint")
    checked = []
    for m, name in enumerate(result.constraints):
        if result.sd[m, :3].max() > 0.05:
            continue
        z = (result.params[m, :3] - truth.loc[name, ["b", "c", "d"]].to_numpy()) / result.sd[m, :3]
        assert np.all(np.abs(z) < 4), (name, z)
        checked.append(name)
    models = {result.problem.task.constraints[n].model.name for n in checked}
    assert {"head_vertex_edge", "head_edge_vertex", "body_vertex_edge"} <= models, checked
    assert len(checked) == 7, checked


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        ([], "the following arguments are required: command"),
        (["fit"], "the following arguments are required"),
        (["fit", "t.toml", "d.csv", "--out", "R", "--method", "ols"], "invalid choice: 'ols'"),
        (["fit", "t.toml", "d.csv", "--out", "R", "--chains", "0"], "0 is not positive"),
        (["fit", "t.toml", "d.csv", "--out", "R", "--draws", "many"], "'many' is not a whole"),
        (["simulate", "moon", "--out", "R"], "invalid choice: 'moon'"),
        (["nonsense"], "invalid choice: 'nonsense'"),
    ],
)
def test_argument_errors_exit_2_with_a_message(argv, needle, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert needle in err, err
    assert list(tmp_path.iterdir()) == []


def test_version_and_help_with_every_default(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"cspace-bayes {version('cspace-bayes')}"
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for default in ("(default: nuts)", "(default: joint)", "(default: 4)", "(default: 1000)"):
        assert default in text, default
    assert "(default: None)" not in text and "(default: False)" not in text


def test_the_printed_table_has_sds_intervals_and_statuses(tmp_path, capsys):
    sim = simulate_floor_wall(seed=8)
    (tmp_path / "task.toml").write_text(task_to_toml(sim.task), encoding="utf-8")
    sim.demonstrations.to_csv(tmp_path / "data.csv", index=False)
    args = ["fit", str(tmp_path / "task.toml"), str(tmp_path / "data.csv")]
    assert main([*args, "--out", str(tmp_path / "R"), "--method", "map", "--no-report"]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = lines[1].split()
    assert header == ["constraint", "parameter", "mean", "sd", "q05", "q95", "status"]
    rows = [line.split() for line in lines[2:14]]
    assert [row[0] for row in rows[::6]] == ["b-10", "b-8"]
    assert [row[0] for row in rows[5:6]] == ["angle"]  # the normal's angle, radians
    first = rows[0]  # b-10's b: mean, sd and interval around it, then the status
    mean, sd, q05, q95 = map(float, first[2:6])
    assert sd > 0 and q05 < mean < q95 and first[6] == "needs_more_demonstration"
