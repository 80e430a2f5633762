"""The command line end to end: the results files, one clear error, nothing half-written."""

import io
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from cspace_bayes.cli import main
from cspace_bayes.results import FLAG_COLUMNS, SUMMARY_COLUMNS


@pytest.fixture(scope="session")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "S"
    assert main(["simulate", "spindle", "--out", str(out), "--seed", "3"]) == 0
    return out


def tls_fit(simulated, out):
    """The arguments of `cspace-bayes fit ... --method tls` on the simulated task."""
    return [
        *("fit", str(simulated / "task.toml"), str(simulated / "demonstrations.csv")),
        *("--out", str(out), "--method", "tls"),
    ]


@pytest.mark.slow
def test_simulate_writes_task_data_and_truth(simulated):
    assert sorted(p.name for p in simulated.iterdir()) == [
        ".cspace-bayes",
        "demonstrations.csv",
        "task.toml",
        "true_configurations.csv",
        "truth.csv",
    ]
    truth = pd.read_csv(simulated / "truth.csv")
    assert list(truth.columns) == [
        *("constraint", "b", "c", "d", "e", "f"),
        *("kcr_b", "kcr_c", "kcr_d", "kcr_angle"),
    ]
    assert (truth.filter(like="kcr_") > 0).all().all()
    true = pd.read_csv(simulated / "true_configurations.csv")
    assert len(true) == len(pd.read_csv(simulated / "demonstrations.csv"))
    data = pd.read_csv(simulated / "demonstrations.csv")
    assert list(data.columns) == ["demo", "t", "state", "y", "z", "theta", "delta"]


@pytest.mark.slow
def test_fit_tls_writes_summary_and_flags(simulated, tmp_path, capsys):
    out = tmp_path / "R"
    args = [
        "fit",
        str(simulated / "task.toml"),
        str(simulated / "demonstrations.csv"),
        "--out",
        str(out),
        "--method",
        "tls",
    ]
    assert main(args) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert tuple(summary.columns) == SUMMARY_COLUMNS
    assert len(summary) == 10 * 6 and list(summary.parameter[:6]) == [*"bcdef", "angle"]
    assert (summary.method == "tls").all() and summary["mean"].notna().all()
    assert summary["sd"].isna().all()
    rows = summary.set_index(["constraint", "parameter"])["mean"]
    for name in summary.constraint.unique():  # the angle of the estimate's normal
        angle = math.atan2(rows[(name, "f")], rows[(name, "e")])
        assert rows[(name, "angle")] == pytest.approx(angle, abs=1e-12)
    flags = pd.read_csv(out / "flags.csv")
    assert tuple(flags.columns) == FLAG_COLUMNS
    assert flags.reasons.str.startswith("no check ran: method 'tls' gives no uncertainty").all()
    assert (flags.status == "unchecked").all()  # never "ok": no check ran
    printed = capsys.readouterr().out
    assert "b-10" in printed and "tls estimates of 10 constraints" in printed
    # The same seed and data give the same file.
    assert main([*args[:-2], "--out", str(tmp_path / "R2"), "--method", "tls", "--no-report"]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "R2" / "summary.csv"), summary)


@pytest.mark.slow
def test_bad_input_exits_2_with_one_message_and_writes_nothing(simulated, tmp_path, capsys):
    data = pd.read_csv(simulated / "demonstrations.csv", dtype={"state": str})
    data.loc[17, "state"] = "999"
    bad = tmp_path / "bad.csv"
    data.to_csv(bad, index=False)
    out = tmp_path / "R"
    code = main(
        ["fit", str(simulated / "task.toml"), str(bad), "--out", str(out), "--method", "tls"]
    )
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("error: ") and "bad.csv: data row 18 (line 19): state '999'" in err[0]
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [bad]  # no temporary folder left behind


@pytest.mark.slow
def test_existing_results_are_replaced_only_when_complete(simulated, tmp_path, monkeypatch):
    out = tmp_path / "R"
    assert main([*tls_fit(simulated, out), "--no-report"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    import cspace_bayes.report as report

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    # The failure comes inside the folder's write (the report is its last file), after
    # summary.csv and the rest are in the temporary folder.
    monkeypatch.setattr(report, "report_html", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        main(tls_fit(simulated, out))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]  # no temporary folder left
    monkeypatch.undo()
    assert main(tls_fit(simulated, out)) == 0
    assert (out / "report.html").exists() and (out / "summary.csv").exists()
    # The temporary folder and files were private; what lands has the usual modes.
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask
    assert (out / "report.html").stat().st_mode & 0o777 == 0o666 & ~umask


@pytest.mark.slow
def test_console_script_runs(simulated, tmp_path):
    exe = shutil.which("cspace-bayes", path=str(__import__("pathlib").Path(sys.executable).parent))
    assert exe is not None
    missing = subprocess.run(
        [
            exe,
            "fit",
            str(tmp_path / "nope.toml"),
            str(simulated / "x.csv"),
            "--out",
            str(tmp_path / "R"),
        ],
        capture_output=True,
        text=True,
    )
    assert missing.returncode == 2
    assert "nope.toml: cannot read the task file" in missing.stderr
    assert not np.any([p.name == "R" for p in tmp_path.iterdir()])


@pytest.mark.slow
def test_fit_map_fills_sd_and_interval(simulated, tmp_path):
    out = tmp_path / "R"
    args = ["fit", str(simulated / "task.toml"), str(simulated / "demonstrations.csv")]
    # The report of a map fit is tested in test_report.py and test_small_scene.py.
    assert main([*args, "--out", str(out), "--method", "map", "--no-report"]) == 0
    assert not (out / "report.html").exists()
    summary = pd.read_csv(out / "summary.csv")
    assert (summary.method == "map").all()
    assert summary[["mean", "sd", "q05", "q95"]].notna().all().all()
    assert summary[["r_hat", "ess_bulk", "ess_tail"]].isna().all().all()
    # e and f intervals stay on the circle; the angle's holds the estimate.
    ef = summary[summary.parameter.isin(["e", "f"])]
    assert ef.q05.between(-1, 1).all() and ef.q95.between(-1, 1).all()
    angle = summary[summary.parameter == "angle"]
    assert (angle.q05 < angle["mean"]).all() and (angle["mean"] < angle.q95).all()
    assert (angle.q95 - angle.q05 < 2 * math.pi).all()
    # map stores draws of its Laplace approximation as the posterior (for denoising).
    with xr.open_datatree(out / "posterior.nc", engine="h5netcdf") as tree:
        assert tree["posterior"].attrs["method"] == "map"
        assert tree["posterior"].sizes == {"chain": 1, "draw": 1000, "constraint": 10}
    truth = pd.read_csv(simulated / "truth.csv").set_index("constraint")
    # Every constraint but the loose ones (g-5, c-13, c-15, whose posterior is a curved
    # tube that the Laplace sds do not describe: docs/model.md) within 4 Laplace sds.
    rows = summary.set_index(["constraint", "parameter"])
    checked = 0
    for name in truth.index:
        own = rows.loc[name]
        if own.loc[["b", "c", "d"], "sd"].max() > 0.05:
            continue
        for p in "bcd":
            assert abs(own.loc[p, "mean"] - truth.loc[name, p]) < 4 * own.loc[p, "sd"], (name, p)
        checked += 1
    assert checked == 7


@pytest.mark.slow
def test_fit_nuts_writes_a_posterior(tmp_path, capsys):
    from cspace_bayes.task import task_to_toml
    from tests.test_posterior import small_data

    problem = small_data(3)
    (tmp_path / "task.toml").write_text(task_to_toml(problem.task))
    problem.demos.frame.to_csv(tmp_path / "data.csv", index=False)
    out = tmp_path / "R"
    args = ["fit", str(tmp_path / "task.toml"), str(tmp_path / "data.csv"), "--out", str(out)]
    assert main([*args, "--chains", "2", "--draws", "200", "--warmup", "200", "--seed", "1"]) == 0
    err = capsys.readouterr().err  # said at the start: it takes minutes
    assert err.startswith(
        f"fitting 2 constraints to {len(problem.demos)} samples with nuts (2 chains of 200 "
        "warm-up and 200 draws): this usually takes several minutes"
    )
    import arviz as az

    posterior = az.from_netcdf(out / "posterior.nc").posterior
    assert posterior["d"].dims == ("chain", "draw", "constraint")
    assert posterior.sizes == {"chain": 2, "draw": 200, "constraint": 2}
    summary = pd.read_csv(out / "summary.csv")
    assert summary[["q05", "q95", "r_hat", "ess_bulk", "ess_tail"]].notna().all().all()
    assert (summary.q05 < summary["mean"]).all() and (summary["mean"] < summary.q95).all()

    # The netCDF file alone, read with xarray by a separate script, gives the summary's means.
    script = Path(__file__).resolve().parents[1] / "examples" / "posterior_means_with_xarray.py"
    printed = subprocess.run(
        [sys.executable, str(script), str(out / "posterior.nc")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    means = pd.read_csv(io.StringIO(printed))
    summary = summary[summary.parameter != "angle"].reset_index(drop=True)
    pd.testing.assert_frame_equal(
        means[["constraint", "parameter"]], summary[["constraint", "parameter"]]
    )
    np.testing.assert_allclose(means["mean"], summary["mean"], rtol=1e-12, atol=1e-15)
