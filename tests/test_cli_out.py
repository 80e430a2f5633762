"""``--out`` of every command: never a user's file lost, one message, exit 2, nothing written."""

import shutil

import pandas as pd
import pytest

from cspace_bayes.cli import main
from cspace_bayes.outputs import MARKER
from cspace_bayes.task import task_to_toml
from tests.test_posterior import small_data


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A user's folder: their task and data (two constraints, 324 samples)."""
    folder = tmp_path_factory.mktemp("project")
    problem = small_data(3)
    (folder / "task.toml").write_text(task_to_toml(problem.task), encoding="utf-8")
    problem.demos.frame.to_csv(folder / "data.csv", index=False)
    return folder


@pytest.fixture(scope="module")
def map_results(project, tmp_path_factory):
    """A map results folder of the project (it has a posterior, for denoise)."""
    out = tmp_path_factory.mktemp("fits") / "map"
    assert main([*_fit(project, out), "--method", "map", "--no-report"]) == 0
    return out


def _fit(project, out):
    return ["fit", str(project / "task.toml"), str(project / "data.csv"), "--out", str(out)]


def _denoise(project, results, out):
    return [
        *("denoise", str(project / "task.toml"), str(project / "data.csv")),
        *("--posterior", str(results), "--out", str(out), "--draws", "5"),
    ]


def _snapshot(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _one_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: --out "), err
    for needle in needles:
        assert needle in err, err
    return err


def test_fit_refuses_a_users_folder_and_keeps_every_file(project, tmp_path, capsys):
    out = tmp_path / "myproject"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    before = _snapshot(tmp_path)
    assert main([*_fit(project, out), "--method", "tls"]) == 2
    _one_error(capsys, str(out), "did not write it", "--force")
    assert _snapshot(tmp_path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["myproject"]


@pytest.mark.slow
def test_fit_force_replaces_a_users_folder(project, tmp_path, capsys):
    out = tmp_path / "myproject"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    assert main([*_fit(project, out), "--method", "tls", "--force"]) == 0
    assert not (out / "notes.txt").exists() and (out / "summary.csv").exists()


def test_fit_replaces_its_own_folder_but_not_a_file_added_to_it(project, tmp_path, capsys):
    out = tmp_path / "R"
    assert main([*_fit(project, out), "--method", "tls"]) == 0
    assert (out / MARKER).exists()
    assert main([*_fit(project, out), "--method", "tls"]) == 0  # a rerun replaces it
    (out / "notes.txt").write_text("my notes")
    capsys.readouterr()
    assert main([*_fit(project, out), "--method", "tls"]) == 2
    _one_error(capsys, "did not write (notes.txt)")
    assert (out / "notes.txt").read_text() == "my notes"


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_fit_never_replaces_a_file(project, tmp_path, capsys, force):
    out = tmp_path / "some_file.txt"
    out.write_text("mine")
    assert main([*_fit(project, out), "--method", "tls", *force]) == 2
    _one_error(capsys, "is a file, not a folder")
    assert out.read_text() == "mine"
    assert [p.name for p in tmp_path.iterdir()] == ["some_file.txt"]  # no hidden copy


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_fit_never_writes_over_the_working_directory(project, monkeypatch, capsys, force):
    monkeypatch.chdir(project)
    before = _snapshot(project)
    for out in (".", str(project), ".."):
        assert main([*_fit(project, out), "--method", "tls", *force]) == 2
        _one_error(capsys, "working directory")
    assert _snapshot(project) == before


def test_fit_never_deletes_its_own_inputs(project, tmp_path, capsys):
    assert main([*_fit(project, project), "--method", "tls", "--force"]) == 2
    _one_error(capsys, "an input of this command")
    assert (project / "task.toml").exists() and (project / "data.csv").exists()


def test_simulate_refuses_a_users_folder(tmp_path, capsys):
    out = tmp_path / "sim"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["simulate", "spindle", "--out", str(out)]) == 2
    _one_error(capsys, "did not write it")
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


@pytest.mark.slow
def test_denoise_refuses_a_users_file_and_never_overwrites_its_input(
    project, map_results, tmp_path, capsys
):
    out = tmp_path / "clean.csv"
    out.write_text("my table")
    assert main(_denoise(project, map_results, out)) == 2
    _one_error(capsys, "did not write it", "--force")
    assert out.read_text() == "my table"
    for force in ([], ["--force"]):
        data = project / "data.csv"
        before = data.read_bytes()
        assert main([*_denoise(project, map_results, data), *force]) == 2
        _one_error(capsys, "an input of this command")
        assert data.read_bytes() == before
    (tmp_path / "folder.csv").mkdir()
    assert main([*_denoise(project, map_results, tmp_path / "folder.csv"), "--force"]) == 2
    _one_error(capsys, "is a folder, not a file")


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_denoise_replaces_its_own_table_and_force_a_users(
    project, map_results, tmp_path, capsys, suffix
):
    out = tmp_path / f"clean{suffix}"
    assert main(_denoise(project, map_results, out)) == 0
    first = pd.read_parquet(out) if suffix == ".parquet" else pd.read_csv(out)
    assert main(_denoise(project, map_results, out)) == 0  # a rerun over its own table
    other = tmp_path / f"other{suffix}"
    first[["demo", "t"]].to_parquet(other) if suffix == ".parquet" else other.write_text("x\n")
    assert main(_denoise(project, map_results, other)) == 2
    capsys.readouterr()
    assert main([*_denoise(project, map_results, other), "--force"]) == 0
    assert "status" in (pd.read_parquet(other) if suffix == ".parquet" else pd.read_csv(other))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, other.name])
    assert main(_denoise(project, map_results, tmp_path / "clean.txt")) == 2
    _one_error(capsys, "name a .csv or .parquet file")


@pytest.mark.slow
def test_report_refuses_a_users_file_and_the_results_files(map_results, tmp_path, capsys):
    out = tmp_path / "page.html"
    out.write_text("<html>my page</html>")
    assert main(["report", str(map_results), "--out", str(out)]) == 2
    _one_error(capsys, "did not write it", "--force")
    assert out.read_text() == "<html>my page</html>"
    summary = map_results / "summary.csv"
    before = summary.read_bytes()
    assert main(["report", str(map_results), "--out", str(summary), "--force"]) == 2
    _one_error(capsys, "an input of this command")
    assert summary.read_bytes() == before
    assert main(["report", str(map_results), "--out", str(out), "--force"]) == 0
    assert "my page" not in out.read_text()


@pytest.mark.slow
def test_report_writes_into_its_results_folder_and_again(map_results, capsys):
    assert main(["report", str(map_results)]) == 0
    assert main(["report", str(map_results)]) == 0  # its own report.html is replaced
    assert (map_results / "report.html").read_text().startswith("<!DOCTYPE html>")


@pytest.mark.slow
def test_denoise_reads_only_the_posterior_of_the_results_folder(
    project, map_results, tmp_path, capsys
):
    # A folder written before demonstrations.csv was kept: denoise needs posterior.nc alone.
    old = tmp_path / "old"
    shutil.copytree(map_results, old)
    (old / "demonstrations.csv").unlink()
    assert main(_denoise(project, old, tmp_path / "clean.csv")) == 0
    assert len(pd.read_csv(tmp_path / "clean.csv")) == len(pd.read_csv(project / "data.csv"))
