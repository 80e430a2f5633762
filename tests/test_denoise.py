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
    truth = spindle.truth.set_index("constraint")
    models = [spindle.task.constraints[n].model for n in names]
    params = [jnp.asarray(truth.loc[n].to_numpy()) for n in names]
    return lambda x: jnp.stack([m.phi(x, p) for m, p in zip(models, params, strict=True)])


def _constrained_errors(spindle, names, q_true, q):
    """Whitened error of ``q`` in the directions the state's true surfaces constrain."""
    noise = spindle.task.noise_sd
    g = np.asarray(jax.vmap(jax.jacfwd(_true_residual(spindle, names)))(jnp.asarray(q_true)))
    out = []
    for rows, e in zip(g * noise, (q - q_true) / noise, strict=True):
        basis, _ = np.linalg.qr(rows.T)  # orthonormal basis of the constrained directions
        out.append(basis.T @ e)
    return np.concatenate(out)


def test_denoised_paths_are_closer_to_the_truth_in_the_constrained_directions(
    spindle, fitted, denoised
):
    demos, _, _, _ = fitted
    _, den = denoised
    assert np.array_equal(demos.frame["t"].to_numpy(), spindle.demonstrations["t"].to_numpy())
    measured, cleaned, unmarked, within = [], [], [], []
    for label in np.unique(demos.state):
        names = spindle.task.states[label]
        if not names:
            continue
        rows = np.flatnonzero(demos.state == label)
        q_true = spindle.true_q[rows]
        measured.append(_constrained_errors(spindle, names, q_true, demos.q[rows]))
        error = _constrained_errors(spindle, names, q_true, den.q[rows]).reshape(len(rows), -1)
        cleaned.append(error.ravel())
        unmarked.append(error[den.status[rows] == "projected"].ravel())
        residual = _true_residual(spindle, names)
        phi_draws = np.asarray(jax.vmap(jax.vmap(residual))(jnp.asarray(den.draws[:, rows])))
        phi = np.asarray(jax.vmap(residual)(jnp.asarray(den.q[rows])))
        within.append((np.abs(phi) <= 2 * np.nanstd(phi_draws, axis=0, ddof=1)).ravel())

    def rms(errors):
        return np.sqrt(np.mean(np.concatenate(errors) ** 2))

    assert 0.97 < rms(measured) < 1.03  # measurements are one noise sd off, by construction
    # Figures of docs/denoising.md (map fit, seed 0): 0.58 over every contact sample, 0.48
    # over those not marked 'far' (the poorly fitted g-5 accounts for most of the rest).
    assert rms(cleaned) < 0.65
    assert rms(unmarked) <= 0.5
    assert np.mean(np.concatenate(within)) >= 0.95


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


def test_a_state_outside_the_posterior_is_an_error(spindle, fitted):
    demos, _, _, loaded = fitted
    names, draws = posterior_draws(loaded.posterior, 5)
    keep = [k for k, n in enumerate(names) if n != "e-1"]
    with pytest.raises(InputError, match="holds constraint 'e-1', which the posterior does not"):
        denoise_configurations(
            spindle.task, demos.q, demos.state, [names[k] for k in keep], draws[:, keep]
        )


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


def test_load_results_returns_task_posterior_and_tables(fitted):
    _, result, _, loaded = fitted
    assert loaded.task.constraints.keys() == result.problem.task.constraints.keys()
    assert loaded.posterior["posterior"].attrs["method"] == "map"
    assert list(loaded.summary.columns[:3]) == ["constraint", "parameter", "method"]
    assert list(loaded.flags.columns) == ["constraint", "status", "reasons", "advice"]


def test_load_results_of_an_incomplete_folder_says_what_is_missing(tmp_path):
    (tmp_path / "summary.csv").write_text("constraint\n")
    with pytest.raises(InputError, match=r"flags\.csv is missing"):
        load_results(tmp_path)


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


def test_cli_denoise_with_a_tls_fit_asks_for_a_posterior(spindle, fitted, tmp_path, capsys):
    _, _, folder, _ = fitted
    tls = tmp_path / "tls"
    data = folder.parent / "demos.csv"
    spindle.demonstrations.to_csv(data, index=False)
    assert (
        main(["fit", str(folder / "task.toml"), str(data), "--out", str(tls), "--method", "tls"])
        == 0
    )
    capsys.readouterr()
    argv = ["denoise", str(folder / "task.toml"), str(data), "--posterior", str(tls)]
    assert main([*argv, "--out", str(tmp_path / "x.csv")]) == 2
    assert "has no posterior.nc (a tls fit has no posterior)" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
