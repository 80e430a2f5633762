"""Noise removal against the simulator's true paths, mislabelled samples, files and errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
import xarray as xr

from cspace_bayes.cli import main
from cspace_bayes.denoise import denoise, denoise_configurations, path_draws, posterior_draws
from cspace_bayes.errors import InputError
from cspace_bayes.evaluation import denoising_accuracy, true_residual
from cspace_bayes.store import load_results, save_results


@pytest.fixture(scope="module")
def fitted(spindle_map, tmp_path_factory):
    """A map fit of the simulated task, saved and loaded back (Laplace draws as posterior)."""
    demos, result = spindle_map
    folder = save_results(result, tmp_path_factory.mktemp("fit") / "results")
    return demos, result, folder, load_results(folder)


@pytest.fixture(scope="module")
def denoised(fitted):
    demos, _, _, loaded = fitted
    return denoise(loaded.task, demos, loaded.posterior)


def _true_residual(spindle, names):
    return true_residual(spindle.task, spindle.truth, names)


@pytest.mark.slow
def test_denoised_paths_are_closer_to_the_truth_in_the_constrained_directions(
    spindle, fitted, denoised, spindle_flags
):
    demos, _, _, _ = fitted
    _, den = denoised
    assert np.array_equal(demos.frame["t"].to_numpy(), spindle.demonstrations["t"].to_numpy())
    table = denoising_accuracy(spindle.task, spindle.truth, demos, spindle.true_q, den)
    pooled = table.set_index("state")
    # Measurements are one noise sd off in the constrained directions, by construction.
    assert 0.97 < pooled.loc["all", "measured"] < 1.03
    # Where the surfaces are well determined, denoising removes nearly all of the noise
    # (0.03-0.08 measured, docs/denoising.md).
    for label in ("8", "21", "24", "27", "55"):
        assert pooled.loc[label, "denoised"] < 0.1
    # Over every sample not marked far, most of it. Measured 0.21, 0.27 and 0.16 (map fit,
    # seed 0) with main at three commits whose arithmetic differs only by rounding: the map
    # mode of the constraints the data do not determine (g-5; vertex c of c-13 and c-15)
    # lies where Newton stopped in their long valleys, and that point moves (docs/model.md).
    assert pooled.loc["unmarked", "denoised"] < 0.35
    assert pooled.loc["all", "within_2sd"] >= 0.9
    # Samples marked far (none in this run, 240 in one of those three) may only be in states
    # holding a constraint that the checks flag; there the measurement is kept.
    flagged = set(spindle_flags.loc[spindle_flags["status"] != "ok", "constraint"])
    for _, row in table[(table["far"] > 0) & ~table["state"].isin(["all", "unmarked"])].iterrows():
        assert flagged & set(row["constraints"].split(", ")), row["state"]


@pytest.mark.slow
def test_free_space_passes_through_and_every_sample_is_kept(spindle, fitted, denoised):
    demos, _, _, _ = fitted
    table, den = denoised
    assert len(table) == len(demos)
    free = den.status == "free"
    assert free.sum() == np.sum([not spindle.task.states[s] for s in demos.state])
    np.testing.assert_array_equal(den.q[free], demos.q[free])
    assert np.all(den.sd[free] == 0) and np.all(den.distance[free] == 0)
    contact = ~free
    assert np.all(den.sd[contact][:, :2] > 0)
    assert set(table.columns[:7]) == {"demo", "t", "state", "y", "z", "theta", "delta"}
    for name in ("y", "z", "theta", "delta"):
        assert f"{name}_denoised" in table and f"{name}_denoised_sd" in table
    assert {"distance", "draws", "status"} <= set(table.columns)
    assert np.isfinite(table.filter(like="_denoised").to_numpy()).all()


@pytest.mark.slow
def test_mislabelled_samples_are_marked_and_the_rest_unaffected(spindle, fitted):
    demos, _, _, loaded = fitted
    names, draws = posterior_draws(loaded.posterior, 20)
    # Samples of state 8 {b-10} relabelled as its neighbour 27 {b-10, h-3}, where the
    # true h-3 is more than 2 cm from holding.
    rows = np.flatnonzero(demos.state == "8")
    h3 = _true_residual(spindle, ["h-3"])
    gap = np.abs(np.asarray(jax.vmap(h3)(jnp.asarray(spindle.true_q[rows]))))[:, 0]
    rows = rows[gap > 0.02][::50][:6]
    assert len(rows) == 6
    states = demos.state.copy()
    states[rows] = "27"
    clean = denoise_configurations(spindle.task, demos.q, demos.state, names, draws)
    wrong = denoise_configurations(spindle.task, demos.q, states, names, draws)
    assert np.all(wrong.status[rows] == "far")
    others = np.setdiff1d(np.arange(len(demos)), rows)
    np.testing.assert_array_equal(wrong.status[others], clean.status[others])
    np.testing.assert_allclose(wrong.q[others], clean.q[others], rtol=0, atol=1e-12)


@pytest.mark.slow
def test_path_of_one_demonstration_per_draw(fitted, denoised):
    demos, _, _, _ = fitted
    _, den = denoised
    path = path_draws(demos, den, "D2")
    assert path.dims == ("draw", "t", "coordinate")
    assert path.sizes["t"] == np.sum(demos.demo == "D2")
    assert list(path.coordinate.values) == ["y", "z", "theta", "delta"]
    np.testing.assert_allclose(
        np.nanmean(path.values, axis=0), den.q[demos.demo == "D2"], rtol=0, atol=1e-12
    )
    with pytest.raises(InputError, match="no demonstration named 'D9'"):
        path_draws(demos, den, "D9")


@pytest.mark.slow
def test_a_state_outside_the_posterior_is_an_error(spindle, fitted):
    demos, _, _, loaded = fitted
    names, draws = posterior_draws(loaded.posterior, 5)
    keep = [k for k, n in enumerate(names) if n != "e-1"]
    with pytest.raises(InputError, match="holds constraint 'e-1', which the posterior does not"):
        denoise_configurations(
            spindle.task, demos.q, demos.state, [names[k] for k in keep], draws[:, keep]
        )


@pytest.mark.slow
def test_netcdf_alone_rebuilds_every_constraint(fitted):
    _, result, folder, _ = fitted
    with xr.open_dataset(folder / "posterior.nc", group="posterior", engine="h5netcdf") as post:
        assert post["b"].dims == ("chain", "draw", "constraint")
        assert list(post.constraint.values) == list(result.constraints)
        e, f = post["e"].to_numpy(), post["f"].to_numpy()
        np.testing.assert_allclose(e**2 + f**2, 1.0, rtol=0, atol=1e-12)
        # map's stored draws are Laplace draws around its mode (the summary's mean).
        mean = post["b"].mean(("chain", "draw")).to_numpy()
    np.testing.assert_allclose(mean, result.params[:, 0], rtol=0, atol=0.15 * result.sd[:, 0].max())


@pytest.mark.slow
def test_load_results_returns_task_posterior_and_tables(fitted):
    _, result, _, loaded = fitted
    assert loaded.task.constraints.keys() == result.problem.task.constraints.keys()
    assert loaded.posterior["posterior"].attrs["method"] == "map"
    assert list(loaded.summary().columns[:3]) == ["constraint", "parameter", "method"]
    pd.testing.assert_frame_equal(loaded.summary(), result.summary())
    assert loaded.sharing == "joint" and loaded.method == "map"
    assert list(loaded.flags.columns) == ["constraint", "status", "reasons", "advice"]


def test_load_results_of_an_incomplete_folder_says_what_is_missing(tmp_path):
    (tmp_path / "summary.csv").write_text("constraint\n")
    with pytest.raises(InputError, match=r"flags\.csv is missing"):
        load_results(tmp_path)


@pytest.mark.slow
def test_cli_denoise_writes_the_table_and_reports_far_samples(spindle, fitted, tmp_path, capsys):
    _, _, folder, _ = fitted
    data = spindle.demonstrations.copy()
    task = folder / "task.toml"
    data.to_csv(tmp_path / "demos.csv", index=False)
    out = tmp_path / "clean.csv"
    argv = ["denoise", str(task), str(tmp_path / "demos.csv"), "--posterior", str(folder)]
    assert main([*argv, "--out", str(out), "--draws", "10"]) == 0
    printed = capsys.readouterr().out
    table = pd.read_csv(out, dtype={"state": str})
    assert len(table) == len(data)
    counts = table.status.value_counts()
    assert f"{counts.get('projected', 0)} projected" in printed
    assert f"{counts.get('far', 0)} moved more than 5 noise sds" in printed

    assert main([*argv, "--out", str(tmp_path / "clean.txt")]) == 2
    assert "name a .csv or .parquet file" in capsys.readouterr().err
    assert not (tmp_path / "clean.txt").exists()


@pytest.mark.slow
def test_cli_denoise_with_a_tls_fit_asks_for_a_posterior(spindle, fitted, tmp_path, capsys):
    _, _, folder, _ = fitted
    tls = tmp_path / "tls"
    data = folder.parent / "demos.csv"
    spindle.demonstrations.to_csv(data, index=False)
    args = ["fit", str(folder / "task.toml"), str(data), "--out", str(tls), "--method", "tls"]
    assert main([*args, "--no-report"]) == 0  # (no report needed here)
    capsys.readouterr()
    argv = ["denoise", str(folder / "task.toml"), str(data), "--posterior", str(tls)]
    assert main([*argv, "--out", str(tmp_path / "x.csv")]) == 2
    assert "has no posterior.nc (a tls fit has no posterior)" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.slow
def test_a_sample_whose_surfaces_do_not_meet_is_failed_and_kept(spindle):
    names = tuple(spindle.truth.constraint)
    params = np.array(spindle.truth.set_index("constraint").loc[list(names)], dtype=float)
    params[names.index("g-5")] = [5.0, 0.05, 0.245, 0.0, 1.0]  # 5 m away: no intersection
    q = np.array([[0.1, 0.4, 0.1, 0.0], [0.0, 0.2, 0.0, 0.0]])
    den = denoise_configurations(
        spindle.task, q, np.array(["29", "2"]), names, np.stack([params] * 3)
    )
    assert list(den.status) == ["failed", "free"]
    assert list(den.converged) == [0, 3]
    np.testing.assert_array_equal(den.q, q)  # the measurement is kept
    assert np.isnan(den.sd[0]).all() and (den.sd[1] == 0).all()
