"""Writing outputs: a folder or file that cspace_bayes did not write is never lost."""

import os

import pytest

from cspace_bayes.errors import InputError
from cspace_bayes.outputs import (
    MARKER,
    check_file_out,
    check_folder_out,
    write_file_atomically,
    write_folder_atomically,
)


def _write_summary(folder):
    (folder / "summary.csv").write_text("new")


def _listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_a_new_folder_is_written_with_the_marker(tmp_path):
    out = write_folder_atomically(tmp_path / "a" / "R", "results", _write_summary)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "summary.csv"]
    assert (out / MARKER).read_text().startswith('kind = "results"')


def test_a_folder_of_ours_is_replaced(tmp_path):
    out = write_folder_atomically(tmp_path / "R", "results", lambda f: (f / "flags.csv").touch())
    write_folder_atomically(out, "results", _write_summary)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "summary.csv"]
    assert _listing(tmp_path) == ["R", f"R/{MARKER}", "R/summary.csv"]  # nothing left beside


def test_an_empty_folder_is_used(tmp_path):
    (tmp_path / "R").mkdir()
    write_folder_atomically(tmp_path / "R", "results", _write_summary)
    assert (tmp_path / "R" / "summary.csv").read_text() == "new"


def test_a_users_folder_is_refused_whole_and_untouched(tmp_path):
    out = tmp_path / "myproject"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    before = _listing(tmp_path)
    with pytest.raises(InputError, match=r"did not write it .*--force") as err:
        write_folder_atomically(out, "results", _write_summary)
    assert str(out) in str(err.value) and "nothing was written" in str(err.value)
    assert _listing(tmp_path) == before
    assert (out / "notes.txt").read_text() == "mine"


def test_a_users_file_inside_a_folder_of_ours_is_refused(tmp_path):
    out = write_folder_atomically(tmp_path / "R", "results", _write_summary)
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"did not write \(notes\.txt\)"):
        write_folder_atomically(out, "results", _write_summary)
    assert (out / "notes.txt").read_text() == "mine"


def test_force_replaces_a_users_folder(tmp_path):
    out = tmp_path / "myproject"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    write_folder_atomically(out, "results", _write_summary, force=True)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "summary.csv"]


def test_a_folder_of_ours_may_hold_folders_of_ours(tmp_path):
    sim = write_folder_atomically(
        tmp_path / "ex", "simulation", lambda f: (f / "truth.csv").touch()
    )
    write_folder_atomically(sim / "results", "results", _write_summary)
    check_folder_out(sim, "simulation")  # the simulated folder with its results: ours
    (sim / "results" / "mine.txt").write_text("mine")
    with pytest.raises(InputError, match=r"results/mine\.txt"):
        check_folder_out(sim, "simulation")


def test_a_marker_of_an_unknown_kind_is_no_marker(tmp_path):
    out = tmp_path / "R"
    out.mkdir()
    (out / MARKER).write_text('kind = "something else"\n')
    (out / "summary.csv").write_text("old")
    with pytest.raises(InputError, match=r"no \.cspace-bayes marker"):
        check_folder_out(out, "results")


@pytest.mark.parametrize("force", [False, True])
def test_a_file_in_place_of_the_folder_is_refused_even_with_force(tmp_path, force):
    out = tmp_path / "some_file.txt"
    out.write_text("mine")
    with pytest.raises(InputError, match="is a file, not a folder"):
        write_folder_atomically(out, "results", _write_summary, force=force)
    assert out.read_text() == "mine"
    assert _listing(tmp_path) == ["some_file.txt"]  # no hidden copies beside it


@pytest.mark.parametrize("force", [False, True])
def test_the_working_directory_and_its_parents_are_refused(tmp_path, monkeypatch, force):
    work = tmp_path / "work"
    work.mkdir()
    (work / "data.csv").write_text("mine")
    monkeypatch.chdir(work)
    for out in (".", str(work), "..", str(tmp_path)):
        with pytest.raises(InputError, match="working directory"):
            write_folder_atomically(out, "results", _write_summary, force=force)
    assert _listing(tmp_path) == ["work", "work/data.csv"]


def test_the_home_folder_is_refused(tmp_path, monkeypatch):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="home folder"):
        check_folder_out(home, "results", force=True)


def test_a_symbolic_link_is_refused(tmp_path):
    target = tmp_path / "target"
    target.mkdir()
    (tmp_path / "link").symlink_to(target)
    with pytest.raises(InputError, match="symbolic link"):
        check_folder_out(tmp_path / "link", "results", force=True)


def test_a_folder_holding_an_input_is_refused_even_with_force(tmp_path):
    out = tmp_path / "myproject"
    out.mkdir()
    (out / "task.toml").write_text("mine")
    with pytest.raises(InputError, match=r"task\.toml, an input of this command"):
        check_folder_out(out, "results", force=True, inputs=[out / "task.toml"])


def test_a_failing_write_leaves_the_old_folder_and_nothing_else(tmp_path):
    out = write_folder_atomically(tmp_path / "R", "results", _write_summary)

    def broken(folder):
        (folder / "summary.csv").write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_folder_atomically(out, "results", broken)
    assert (out / "summary.csv").read_text() == "new"
    assert _listing(tmp_path) == ["R", f"R/{MARKER}", "R/summary.csv"]


def test_the_written_folder_has_the_usual_mode(tmp_path):
    umask = os.umask(0)
    os.umask(umask)
    out = write_folder_atomically(tmp_path / "R", "results", _write_summary)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask


def _ours(path):
    return path.read_text().startswith("ours")


def test_a_file_is_written_new_or_over_one_of_ours(tmp_path):
    out = tmp_path / "r.html"
    check_file_out(out, ours=_ours)
    write_file_atomically(out, lambda p: p.write_text("ours 1"))
    check_file_out(out, ours=_ours)
    write_file_atomically(out, lambda p: p.write_text("ours 2"))
    assert out.read_text() == "ours 2"
    assert _listing(tmp_path) == ["r.html"]


def test_a_users_file_is_refused_unless_forced(tmp_path):
    out = tmp_path / "r.html"
    out.write_text("mine")
    with pytest.raises(InputError, match=r"did not write it; .*--force"):
        check_file_out(out, ours=_ours)
    assert check_file_out(out, ours=_ours, force=True) == out


@pytest.mark.parametrize("force", [False, True])
def test_an_input_or_a_folder_is_never_overwritten(tmp_path, force):
    data = tmp_path / "data.csv"
    data.write_text("ours, but an input")
    with pytest.raises(InputError, match="an input of this command"):
        check_file_out(data, ours=lambda p: True, force=force, inputs=[data])
    with pytest.raises(InputError, match="is a folder, not a file"):
        check_file_out(tmp_path, ours=lambda p: True, force=force)


def test_reports_and_denoised_tables_of_ours_inside_a_folder_of_ours_are_ours(tmp_path):
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    from cspace_bayes.outputs import GENERATOR_TAG, PARQUET_GENERATOR

    sim = write_folder_atomically(
        tmp_path / "ex", "simulation", lambda f: (f / "truth.csv").touch()
    )
    columns = ["demo", "t", "y_denoised", "y_denoised_sd", "distance", "draws", "status"]
    pd.DataFrame(columns=columns).to_csv(sim / "denoised.csv", index=False)
    (sim / "page.html").write_text(f"<html><head>{GENERATOR_TAG}</head></html>")
    table = pa.table({"t": [0.0]})
    pq.write_table(table.replace_schema_metadata(PARQUET_GENERATOR), sim / "denoised.parquet")
    check_folder_out(sim, "simulation")  # the Quick start's example after denoise: ours
    pq.write_table(table, sim / "mine.parquet")
    pd.DataFrame({"y": [1.0]}).to_csv(sim / "mine.csv", index=False)
    (sim / "mine.html").write_text("<html>mine</html>")
    with pytest.raises(InputError, match=r"mine\.csv, mine\.html, mine\.parquet"):
        check_folder_out(sim, "simulation")
