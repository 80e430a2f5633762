"""Calibration over the catalogue: its rows, classes, summary and figure; calibrate on
local Dask workers, its resumption, and its bad input."""

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from cspace_bayes import cluster
from cspace_bayes.calibration import (
    CALIBRATION_COLUMNS,
    SCENE_COLUMNS,
    calibration_rows,
    kcr_classes,
    plot_calibration,
    run_calibration,
    summarise,
)
from cspace_bayes.cli import main
from cspace_bayes.errors import FitWarning
from cspace_bayes.simulate import simulate_floor_wall, truth_with_kcr


def test_kcr_classes_follow_the_tolerances():
    truth = pd.DataFrame(
        {
            "constraint": ["good", "edge", "bad", "bad-angle"],
            "kcr_b": [0.0009, 0.0011, 0.001, 0.001],
            "kcr_c": [0.0001, 0.0001, 0.0041, 0.0001],
            "kcr_d": [0.0001, 0.0001, 0.0001, 0.0001],
            "kcr_angle": [0.001, 0.001, 0.001, 0.05],
        }
    )
    classes = kcr_classes(truth, 0.002, 0.02)
    assert classes.to_dict() == {
        "good": "determined",
        "edge": "between",  # b's sd is over half the tolerance
        "bad": "poor",  # c's is over twice
        "bad-angle": "poor",
    }


@pytest.fixture(scope="module")
def floor_wall():
    import cspace_bayes as cb

    sim = simulate_floor_wall(seed=1)
    problem = cb.build_problem(sim.task, cb.demonstrations_from_frame(sim.demonstrations, sim.task))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        result = cb.fit(problem, "map")
    return result, truth_with_kcr(sim)


def test_calibration_rows_compare_the_posterior_with_the_truth(floor_wall):
    result, truth = floor_wall
    rows = calibration_rows(result, truth)
    assert list(rows.columns) == list(CALIBRATION_COLUMNS[1:])
    assert rows.groupby("constraint").parameter.apply(list).to_dict() == {
        "b-10": ["b", "c", "d", "angle"],
        "b-8": ["b", "c", "d", "angle"],
    }
    table = truth.set_index("constraint")
    post = result.posterior["posterior"]
    for _, row in rows.iterrows():
        name, p = row.constraint, row.parameter
        if p == "angle":
            true = math.atan2(table.loc[name, "f"], table.loc[name, "e"])
            draws = np.arctan2(post.f.sel(constraint=name), post.e.sel(constraint=name))
            below = np.angle(np.exp(1j * (draws.to_numpy() - true))) < 0
            assert row.kcr_sd == table.loc[name, "kcr_angle"]
        else:
            true = table.loc[name, p]
            below = post[p].sel(constraint=name).to_numpy() < true
            assert row["mean"] == result.estimates().loc[name, p]
            assert row.kcr_sd == table.loc[name, f"kcr_{p}"]
        assert row.truth == pytest.approx(true)
        assert row.pit == pytest.approx(below.mean())
        assert row.q05 < row["mean"] < row.q95
    assert set(rows.status) <= {"ok", "needs_more_demonstration"}
    assert rows.r_hat.isna().all()  # one chain of Laplace draws: no R-hat
    # The map fit of this scene is near the truth, in its own sds and the bound's.
    z = (rows["mean"] - rows.truth) / rows.sd
    assert np.abs(z).max() < 4
    assert (rows.sd / rows.kcr_sd).between(0.5, 2).all()


def test_the_angle_is_taken_relative_to_the_truth_across_pi(floor_wall):
    """A truth whose normal points at ±π: draws on both sides of the cut are near it."""
    result, truth = floor_wall
    turned = truth.copy()
    k = turned.constraint == "b-8"
    est = result.estimates().loc["b-8"]
    angle = math.atan2(est.f, est.e)
    # The truth at π from the estimate's angle, and the draws turned by π with it.
    post = result.posterior["posterior"]
    for p in "ef":
        post[p].loc[{"constraint": "b-8"}] = -post[p].sel(constraint="b-8")
    try:
        turned.loc[k, "e"], turned.loc[k, "f"] = (
            math.cos(angle + math.pi),
            math.sin(angle + math.pi),
        )
        rows = calibration_rows(result, turned).set_index(["constraint", "parameter"])
        row = rows.loc[("b-8", "angle")]
        assert abs(row["mean"] - row.truth) < 0.01  # not 2π apart
        assert 0.05 < row.pit < 0.95
    finally:
        for p in "ef":
            post[p].loc[{"constraint": "b-8"}] = -post[p].sel(constraint="b-8")


def _table(rows):
    columns = ["scene", "constraint", "parameter", "truth", "mean", "sd", "q05", "q95"]
    columns += ["kcr_sd", "pit", "status", "kcr_class", "r_hat", "ess_bulk"]
    return pd.DataFrame(rows, columns=columns)


def test_summarise_counts_what_it_says():
    calibration = _table(
        [
            (1, "a", "b", 0.0, 0.1, 0.1, -0.1, 0.3, 0.1, 0.2, "ok", "determined", 1.0, 900),
            (1, "a", "c", 0.0, 0.2, 0.1, 0.1, 0.3, 0.1, 0.0, "ok", "determined", 1.02, 300),
            (1, "b", "b", 1.0, 1.0, 0.1, 0.9, 1.1, 0.1, 0.5, "ok", "poor", 1.0, 900),
            (
                2,
                "a",
                "b",
                0.0,
                -0.1,
                0.1,
                -0.2,
                0.0,
                0.1,
                0.8,
                "not_converged",
                "determined",
                1.1,
                50,
            ),
        ]
    )
    scenes = pd.DataFrame(
        {
            "seed": [1, 2, 3],
            "seconds": [10.0, 30.0, np.nan],
            "divergences": [0, 3, np.nan],
            "error": ["", "", "RuntimeError: boom"],
        }
    )
    table = summarise(calibration, scenes).set_index("kcr_class")
    determined = table.loc["determined"]
    assert determined.constraints == 2 and determined.parameters == 3
    assert determined.coverage_90 == pytest.approx(2 / 3)
    assert determined.rms_error_over_kcr == pytest.approx(math.sqrt((1 + 4 + 1) / 3))
    assert determined.flags_agree == pytest.approx(0.5)
    assert determined.r_hat_over_1_01 == 2 and determined.ess_under_400 == 2
    assert table.loc["poor", "flags_agree"] == 0.0  # poor, but flagged ok
    everything = table.loc["all"]
    assert everything.divergent_fits == 1 and everything.failed_fits == 1
    assert everything.median_seconds == 20.0
    assert "between" not in table.index


def test_the_figure_has_a_panel_per_class(tmp_path):
    rng = np.random.default_rng(0)
    calibration = _table(
        [
            (s, "a", "b", 0, 0, 1, -1, 1, 1, rng.uniform(), "ok", c, np.nan, np.nan)
            for s in range(40)
            for c in ("determined", "poor")
        ]
    )
    path = plot_calibration(calibration, tmp_path / "calibration.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.png"]
    plot_calibration(calibration.iloc[:0], tmp_path / "empty.png")  # no scene: still a figure
    assert (tmp_path / "empty.png").stat().st_size > 1000


@pytest.mark.slow
def test_calibrate_on_two_local_workers_and_resume(tmp_path, capsys, monkeypatch):
    out = tmp_path / "cal"
    args = ["calibrate", "--scenes", "2", "--first-seed", "5", "--method", "map"]
    args += ["--constraints", "1", "--workers", "2", "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr()
    assert "wrote" in printed.out and "coverage_90" in printed.out
    assert printed.err.count("scene ") == 2 and "0 left" in printed.err
    assert {p.name for p in out.iterdir()} >= {"calibration.csv", "scenes.csv", "calibration.png"}
    scenes = pd.read_csv(out / "scenes.csv", dtype={"error": str})
    assert list(scenes.columns) == list(SCENE_COLUMNS)
    assert scenes.seed.tolist() == [5, 6] and scenes.error.isna().all()
    assert (scenes.constraints == 1).all() and (scenes.seconds > 0).all()
    calibration = pd.read_csv(out / "calibration.csv")
    assert list(calibration.columns) == list(CALIBRATION_COLUMNS)
    assert len(calibration) == 2 * 4 and calibration.pit.between(0, 1).all()
    before = (out / "calibration.csv").read_bytes()

    # A rerun resumes: nothing is fitted again (no cluster is even started).
    def no_cluster(*_, **__):
        raise AssertionError("a finished scene was fitted again")

    monkeypatch.setattr(cluster, "dask_client", no_cluster)
    assert main(args) == 0
    assert (out / "calibration.csv").read_bytes() == before
    # Other settings in the same folder are refused, and nothing is changed.
    capsys.readouterr()
    assert main([*args[:6], "nuts", *args[7:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a calibration with other settings" in err
    assert (out / "calibration.csv").read_bytes() == before


def test_a_failed_scene_is_a_row_not_a_lost_run(tmp_path, monkeypatch):
    """A scene whose simulation or fit raises is kept as a failed row of scenes.csv."""
    from cspace_bayes import calibration

    def broken(seed, *_):
        if seed == 1:
            raise RuntimeError("no scene here")
        return original(seed, *_)

    original = calibration.calibrate_scene

    class Immediate:  # a stand-in for Dask: runs each task at once, in this process
        def submit(self, fn, *args, **_):
            from concurrent.futures import Future

            future = Future()
            try:
                future.set_result(fn(*args))
            except Exception as err:  # as a worker that died would
                future.set_exception(err)
            return future

    import contextlib

    monkeypatch.setattr(cluster, "dask_client", lambda *_: contextlib.nullcontext(Immediate()))
    monkeypatch.setattr(calibration, "calibrate_scene", broken)
    monkeypatch.setattr("dask.distributed.as_completed", lambda futures: list(futures))
    _, scenes, _ = run_calibration(tmp_path / "c", 1, first_seed=1, method="map")
    assert scenes.seed.tolist() == [1]
    assert scenes.error.tolist() == ["RuntimeError: no scene here"]
    assert (tmp_path / "c" / "calibration.png").exists()


def test_an_unreachable_scheduler_is_one_clear_message(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cluster, "SCHEDULER_TIMEOUT", 1)
    out = tmp_path / "cal"
    args = ["calibrate", "--scenes", "1", "--method", "map", "--out", str(out)]
    assert main([*args, "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("error: --scheduler tcp://127.0.0.1:9: no Dask scheduler answered")
    assert not out.exists()  # nothing half-written


def test_a_users_folder_is_not_a_calibration_out(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["calibrate", "--scenes", "1", "--method", "map", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err and "--force" in err
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_calibrate_refuses_bad_numbers(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["calibrate", "--scenes", "0", "--out", "x"])
    assert stop.value.code == 2
    assert "--scenes: 0 is not positive" in capsys.readouterr().err


def test_calibrate_passes_fit_settings_that_differ_from_fits_defaults():
    from cspace_bayes.cli import _fit_options, _parser

    def options(*extra):
        return _fit_options(
            _parser().parse_args(["calibrate", "--scenes", "1", "--out", "x", *extra])
        )

    assert options() is None  # nuts with fit's defaults
    assert options("--draws", "300", "--chains", "4") == {"draws": 300}
    assert options("--method", "map", "--draws", "300") is None  # map has no such settings
    assert options("--method", "map", "--profile") == {"profile": True}


def test_an_interrupted_command_says_so_without_a_traceback(monkeypatch, capsys, tmp_path):
    from cspace_bayes import calibration

    def interrupted(*_, **__):
        raise KeyboardInterrupt

    monkeypatch.setattr(calibration, "run_calibration", interrupted)
    assert main(["calibrate", "--scenes", "1", "--out", str(tmp_path / "c")]) == 130
    assert capsys.readouterr().err == (
        "interrupted (calibrate keeps the scenes finished: rerun it to resume)\n"
    )


def test_a_calibration_may_set_the_priors_length_scale(monkeypatch):
    """--length-scale L: every scene is fitted, and its KCR bound taken, with prior scale L
    (a prior sensitivity run); the settings say so, and without it they are as before."""
    import importlib

    import cspace_bayes.catalogue
    import cspace_bayes.fitting
    from cspace_bayes import calibration

    # The module (the package's name ``simulate`` is the function).
    simulate_module = importlib.import_module("cspace_bayes.simulate")

    seen = []

    def bound(sim):
        seen.append(("kcr", sim.task.length_scale))
        return sim.truth

    def no_fit(problem, *_, **__):
        seen.append(("fit", problem.task.length_scale))
        raise RuntimeError("stopped here")

    scene = simulate_floor_wall(0)  # a stand-in for the catalogue's scene, made in 1 s
    monkeypatch.setattr(cspace_bayes.catalogue, "simulate_random", lambda *_: scene)
    monkeypatch.setattr(simulate_module, "truth_with_kcr", bound)
    monkeypatch.setattr(cspace_bayes.fitting, "fit", no_fit)
    _, row = calibration.calibrate_scene(3, "map", 1, None, length_scale=0.25)
    assert seen == [("kcr", 0.25), ("fit", 0.25)] and row["error"] == "RuntimeError: stopped here"
    calibration.calibrate_scene(3, "map", 1)
    assert seen[2:] == [("kcr", 1.0), ("fit", 1.0)]
    assert "length_scale = 0.25\n" in calibration._settings_text("map", 1, None, 0.25)
    assert "length_scale" not in calibration._settings_text("map", 1, None)


def test_calibrate_refuses_a_length_scale_that_is_not_positive(tmp_path, capsys):
    args = ["calibrate", "--scenes", "1", "--length-scale", "0", "--out", str(tmp_path / "c")]
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    assert "--length-scale: 0 is not positive" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
