r"""Calibration over the catalogue: simulate and fit many random scenes, and measure.

For each scene (:func:`cspace_bayes.catalogue.simulate_random`),
:func:`calibrate_scene` fits every constraint and compares the posterior with the
truth, one row per (constraint, parameter), the parameters being ``b, c, d`` and the
normal angle :math:`\alpha = \operatorname{atan2}(f, e)`:

* ``pit``, the probability integral transform: the share of posterior draws below
  the truth (map: draws of its Laplace approximation). Angles are taken relative to
  the truth, wrapped to :math:`(-\pi, \pi]`. Over calibrated posteriors, ``pit`` is
  uniform on [0, 1];
* ``kcr_sd``, the KCR bound at the truth (:func:`cspace_bayes.simulate.truth_with_kcr`);
* ``kcr_class`` of the constraint: ``determined`` where every KCR sd is under half its
  tolerance, ``poor`` where one is over twice its tolerance, ``between`` otherwise.

:func:`run_calibration` fans the scenes out over Dask workers
(:func:`cspace_bayes.cluster.dask_client`) and keeps each finished scene in the
folder, so that a rerun resumes; :func:`summarise` and :func:`plot_calibration` make
the printed table and ``calibration.png``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from cspace_bayes.errors import InputError
from cspace_bayes.posterior_tree import angle_draws

__all__ = [
    "CALIBRATION_COLUMNS",
    "SCENE_COLUMNS",
    "calibrate_scene",
    "calibration_rows",
    "kcr_classes",
    "plot_calibration",
    "run_calibration",
    "summarise",
]

#: The columns of ``calibration.csv``.
CALIBRATION_COLUMNS = (
    "scene",
    "constraint",
    "parameter",
    "truth",
    "mean",
    "sd",
    "q05",
    "q95",
    "kcr_sd",
    "pit",
    "status",
    "kcr_class",
    "r_hat",
    "ess_bulk",
)

#: The columns of ``scenes.csv``: one row per scene, failed fits included.
SCENE_COLUMNS = (
    "seed",
    "method",
    "samples",
    "constraints",
    "seconds",
    "divergences",
    "fit_status",
    "flipped",
    "error",
)

#: KCR classes, from best to worst determined.
KCR_CLASSES = ("determined", "between", "poor")

_SETTINGS = "calibration.toml"
_METHODS = ("map", "nuts")


def kcr_classes(truth: pd.DataFrame, tolerance_length: float, tolerance_angle: float):
    """Per constraint (``truth``'s rows, with ``kcr_b, kcr_c, kcr_d, kcr_angle``): its
    KCR class, ``determined``, ``between`` or ``poor``."""
    ratio = np.column_stack(
        [truth[f"kcr_{p}"] / tolerance_length for p in "bcd"]
        + [truth["kcr_angle"] / tolerance_angle]
    )
    classes = np.where(
        (ratio < 0.5).all(axis=1),
        "determined",
        np.where((ratio > 2).any(axis=1), "poor", "between"),
    )
    return pd.Series(classes, index=truth["constraint"].to_numpy(), name="kcr_class")


def calibration_rows(result, truth: pd.DataFrame) -> pd.DataFrame:
    """Rows of ``calibration.csv`` (without ``scene``) for a map or nuts ``result``.

    ``truth`` has the columns of ``truth.csv`` (``constraint, b, c, d, e, f`` and the
    KCR sds). ``mean, sd, q05, q95, r_hat, ess_bulk`` of b, c, d are the summary's;
    those of the angle come from the draws of ``atan2(f, e)`` (R-hat and ESS with two or
    more chains only).
    """
    import arviz_stats

    task = result.task
    truth = truth.set_index("constraint")
    classes = kcr_classes(truth.reset_index(), task.tolerance_length, task.tolerance_angle)
    summary = result.summary().set_index(["constraint", "parameter"])
    status = result.flags.set_index("constraint")["status"]
    post = result.posterior["posterior"]
    rows = []
    for name in result.constraints:
        true = truth.loc[name]
        draws = {p: post[p].sel(constraint=name).to_numpy() for p in "bcd"}
        base = {"constraint": name, "status": status[name], "kcr_class": classes[name]}
        for p in "bcd":
            cell = summary.loc[(name, p)]
            rows.append(
                {
                    **base,
                    "parameter": p,
                    "truth": true[p],
                    **{k: cell[k] for k in ("mean", "sd", "q05", "q95", "r_hat", "ess_bulk")},
                    "kcr_sd": true[f"kcr_{p}"],
                    "pit": float(np.mean(draws[p] < true[p])),
                }
            )
        alpha = math.atan2(true["f"], true["e"])
        angle = angle_draws(result.posterior, name, alpha)  # unwrapped around the truth
        chains = angle.shape[0] > 1
        rows.append(
            {
                **base,
                "parameter": "angle",
                "truth": alpha,
                "mean": float(angle.mean()),
                "sd": float(angle.std(ddof=1)),
                "q05": float(np.quantile(angle, 0.05)),
                "q95": float(np.quantile(angle, 0.95)),
                "r_hat": float(arviz_stats.rhat(angle)) if chains else np.nan,
                "ess_bulk": float(arviz_stats.ess(angle, method="bulk")) if chains else np.nan,
                "kcr_sd": true["kcr_angle"],
                "pit": float(np.mean(angle < alpha)),
            }
        )
    return pd.DataFrame(rows, columns=list(CALIBRATION_COLUMNS[1:]))


def calibrate_scene(
    seed: int, method: str = "map", constraints=None, options=None, length_scale=None
):
    """Simulate the catalogue's scene ``seed``, fit it, and compare with the truth.

    Runs in a Dask worker (or anywhere). Never raises for a failed simulation or
    fit: its error goes into the scene's row, and its calibration rows are empty.
    Clears JAX's caches before returning, so that a worker's memory does not grow
    with every scene's compiled functions.

    Parameters
    ----------
    seed : int
        The scene (its geometry, demonstrations and noise), and the fit's seed.
    method : {"map", "nuts"}
    constraints : int, optional
        Passed to :func:`~cspace_bayes.catalogue.simulate_random`.
    options : dict, optional
        Further keyword arguments of :func:`cspace_bayes.fit` (chains, draws, ...).
    length_scale : float, optional
        The prior's length scale for every part (metres), in place of the scene task's;
        the KCR bound of ``truth`` takes the same prior.

    Returns
    -------
    rows : pandas.DataFrame
        Its rows of ``calibration.csv``.
    scene : dict
        Its row of ``scenes.csv``.
    """
    import jax

    from cspace_bayes.catalogue import simulate_random
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.errors import FitWarning
    from cspace_bayes.fitting import fit
    from cspace_bayes.problem import build_problem
    from cspace_bayes.simulate import truth_with_kcr

    scene = dict.fromkeys(SCENE_COLUMNS, np.nan)
    scene.update(seed=seed, method=method, fit_status="", flipped="", error="")
    rows = pd.DataFrame(columns=list(CALIBRATION_COLUMNS))
    try:
        sim = simulate_random(seed, constraints)
        if length_scale is not None:
            sim = sim._replace(task=dataclasses.replace(sim.task, length_scale=length_scale))
        truth = truth_with_kcr(sim)
        problem = build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FitWarning)  # the status keeps them
            result = fit(problem, method, seed=seed, **(options or {}))
        scene["seconds"] = time.perf_counter() - start
        scene.update(samples=len(sim.demonstrations), constraints=len(problem.constraints))
        scene["fit_status"] = result.status.code
        if method == "nuts":
            stats = result.posterior["sample_stats"]
            names = [v for v in ("diverging", "loose_diverging") if v in stats]
            scene["divergences"] = int(sum(int(stats[v].sum()) for v in names))
        table = truth.set_index("constraint")
        normal = table.loc[list(result.constraints), ["e", "f"]].to_numpy()
        flipped = np.sum(result.params[:, 3:] * normal, axis=1) < 0
        scene["flipped"] = " ".join(np.array(result.constraints)[flipped])
        rows = calibration_rows(result, truth)
        rows.insert(0, "scene", seed)
    except Exception as err:  # a failed scene is a row of scenes.csv, never a lost run
        scene["error"] = f"{type(err).__name__}: {err}".replace("\n", " ")
    finally:
        jax.clear_caches()
    return rows, scene


def summarise(calibration: pd.DataFrame, scenes: pd.DataFrame) -> pd.DataFrame:
    """The printed table: per KCR class (and ``all``), the 90 % coverage, the RMS of
    (error / KCR sd), the flags' agreement, R-hat, ESS and time.

    Columns: ``kcr_class, constraints, parameters, coverage_90, rms_error_over_kcr,
    median_error_over_kcr, flags_agree, r_hat_over_1_01, ess_under_400``, and per scene
    ``divergent_fits, failed_fits, median_seconds`` on the ``all`` row.
    ``flags_agree`` is the share of constraints flagged ``ok`` (determined) or
    ``needs_more_demonstration`` (poor); empty for ``between``.
    """
    rows = []
    want = {"determined": "ok", "poor": "needs_more_demonstration"}
    for name in (*KCR_CLASSES, "all"):
        part = calibration if name == "all" else calibration[calibration.kcr_class == name]
        if part.empty:
            continue
        covered = (part.q05 <= part.truth) & (part.truth <= part.q95)
        z = (part["mean"] - part.truth) / part.kcr_sd
        per = part.drop_duplicates(["scene", "constraint"])
        agree = (per.status == want[name]).mean() if name in want else np.nan
        rows.append(
            {
                "kcr_class": name,
                "constraints": len(per),
                "parameters": len(part),
                "coverage_90": covered.mean(),
                "rms_error_over_kcr": float(np.sqrt(np.mean(z**2))),
                "median_error_over_kcr": float(np.median(np.abs(z))),
                "flags_agree": agree,
                "r_hat_over_1_01": int((part.r_hat > 1.01).sum()),
                "ess_under_400": int((part.ess_bulk < 400).sum()),
            }
        )
    table = pd.DataFrame(rows, columns=["kcr_class"] if not rows else None)
    if table.empty:
        table = pd.DataFrame({"kcr_class": ["all"]})
    failed = scenes.error.map(lambda e: isinstance(e, str) and e != "").astype(bool)
    table.loc[table.kcr_class == "all", "divergent_fits"] = int((scenes.divergences > 0).sum())
    table.loc[table.kcr_class == "all", "failed_fits"] = int(failed.sum())
    table.loc[table.kcr_class == "all", "median_seconds"] = scenes.seconds[~failed].median()
    return table


def plot_calibration(calibration: pd.DataFrame, path, *, seed: int = 0) -> Path:
    """``calibration.png``: per KCR class, the ECDF of the PIT values minus the uniform
    CDF, with 95 % simultaneous bands (arviz_stats' ``ecdf_pit``, by simulation). Inside
    the band everywhere: calibrated; above it at small PIT (the truth often below the
    draws) or below it at large PIT: biased; a U, an S: too narrow or too wide."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from arviz_stats.ecdf_utils import ecdf_pit

    classes = [c for c in KCR_CLASSES if (calibration.kcr_class == c).any()]
    fig, axes = plt.subplots(1, max(len(classes), 1), figsize=(4.2 * max(len(classes), 1), 3.4))
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, classes, strict=False):
        pit = np.sort(calibration.pit[calibration.kcr_class == name].to_numpy(dtype=float))
        if len(pit) < 2:
            ax.text(0.5, 0.5, "fewer than 2 PIT values", ha="center", transform=ax.transAxes)
            continue
        x, ecdf, lower, upper = ecdf_pit(pit, 0.95, 1000, rng=np.random.default_rng(seed))
        ax.fill_between(x, lower - x, upper - x, step="post", color="0.85", label="95 % band")
        ax.step(x, ecdf - x, where="post", color="C0", label="PIT ECDF − uniform")
        ax.axhline(0, color="0.4", lw=0.6)
        ax.set(title=f"{name} ({len(pit)} parameters)", xlabel="PIT", xlim=(0, 1))
    axes[0].set_ylabel("ECDF difference")
    if classes:
        axes[0].legend(loc="lower left", fontsize=8)
    else:
        axes[0].text(0.5, 0.5, "no scene was fitted", ha="center", transform=axes[0].transAxes)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _write_csv(table: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    table.to_csv(tmp, index=False)
    os.replace(tmp, path)


def _settings_text(method, constraints, options, length_scale=None) -> str:
    lines = [f'method = "{method}"', f"constraints = {constraints if constraints else 0}"]
    if length_scale is not None:  # written only when given: older folders still resume
        lines.append(f"length_scale = {float(length_scale)!r}")
    lines += [f"{key} = {value!r}" for key, value in sorted((options or {}).items())]
    return "# the settings of this calibration; a rerun with the same ones resumes it\n" + (
        "\n".join(lines) + "\n"
    )


def _resumable(out: Path, settings: str, force: bool) -> bool:
    """Whether ``out`` holds a calibration with these settings to resume (nothing is
    written); raises where ``out`` may not be written, or holds other settings."""
    from cspace_bayes.outputs import check_folder_out

    out = check_folder_out(out, "calibration", force=force)
    settings_file = out / _SETTINGS
    if not (settings_file.is_file() and (out / "scenes").is_dir()):
        return False
    if settings_file.read_text(encoding="utf-8") == settings:
        return True
    if not force:
        old = tomllib.loads(settings_file.read_text(encoding="utf-8"))
        raise InputError(
            f"--out {out}: holds a calibration with other settings ({old}); rerun with "
            "those to resume it, give another --out, or add --force to start it again"
        )
    return False


def _start(out: Path, settings: str) -> None:
    """A new calibration folder at ``out`` (checked by :func:`_resumable` first)."""
    from cspace_bayes.outputs import write_folder_atomically

    def write(folder):
        (folder / _SETTINGS).write_text(settings, encoding="utf-8")
        (folder / "scenes").mkdir()

    write_folder_atomically(out, "calibration", write, force=True)


def _load(out: Path, seed: int):
    """The saved rows and scene row of ``seed``, or None when it has not finished."""
    scene_file = out / "scenes" / f"{seed}.scene.csv"
    if not scene_file.is_file():
        return None
    rows = pd.read_csv(out / "scenes" / f"{seed}.csv", dtype={"constraint": str})
    scene = pd.read_csv(scene_file, dtype={"error": str, "flipped": str, "fit_status": str})
    return rows, scene.iloc[0].to_dict()


def _save(out: Path, seed: int, rows: pd.DataFrame, scene: dict) -> None:
    _write_csv(rows.reindex(columns=list(CALIBRATION_COLUMNS)), out / "scenes" / f"{seed}.csv")
    _write_csv(
        pd.DataFrame([scene], columns=list(SCENE_COLUMNS)), out / "scenes" / f"{seed}.scene.csv"
    )


class _Progress:
    """Scenes done, failed and left: a bar on a terminal, a line per scene otherwise."""

    def __init__(self, total, done, failed):
        self.total, self.done, self.failed = total, done, failed
        self.bar = None
        if sys.stderr.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=done + failed, unit="scene", file=sys.stderr)
            self._postfix()

    def _postfix(self):
        left = self.total - self.done - self.failed
        if self.bar is not None:
            self.bar.set_postfix(done=self.done, failed=self.failed, left=left)

    def update(self, scene):
        if isinstance(scene["error"], str) and scene["error"]:
            self.failed += 1
        else:
            self.done += 1
        left = self.total - self.done - self.failed
        if self.bar is not None:
            self.bar.update(1)
            self._postfix()
        else:
            what = f"failed ({scene['error']})" if scene["error"] else f"{scene['seconds']:.1f} s"
            print(
                f"scene {scene['seed']}: {what}; {self.done} done, {self.failed} failed, "
                f"{left} left",
                file=sys.stderr,
                flush=True,
            )

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_calibration(
    out,
    scenes: int,
    *,
    first_seed: int = 0,
    method: str = "map",
    scheduler: str | None = None,
    workers: int = 2,
    constraints: int | None = None,
    length_scale: float | None = None,
    options: dict | None = None,
    force: bool = False,
):
    """Simulate and fit the catalogue's scenes ``first_seed … first_seed + scenes − 1``
    on Dask workers, and write ``calibration.csv``, ``scenes.csv`` and
    ``calibration.png`` into the folder ``out``.

    ``length_scale`` replaces the scenes' prior length scale (:func:`calibrate_scene`).
    Each finished scene is kept in ``out/scenes/`` as it arrives; a rerun with the same
    ``out`` and settings fits only the scenes not yet there (failed ones included:
    delete their two files to fit them again).

    Returns
    -------
    calibration, scenes, summary : pandas.DataFrame
        The two tables written, and :func:`summarise`'s.
    """
    from cspace_bayes.cluster import dask_client

    if method not in _METHODS:
        raise InputError(f"method {method!r} is not one of {', '.join(_METHODS)}")
    out = Path(out)
    seeds = list(range(first_seed, first_seed + scenes))
    settings = _settings_text(method, constraints, options, length_scale)
    resume = _resumable(out, settings, force)
    saved = {seed: _load(out, seed) if resume else None for seed in seeds}
    todo = [seed for seed in seeds if saved[seed] is None]
    failed = sum(
        1
        for s in saved.values()
        if s is not None and isinstance(s[1]["error"], str) and s[1]["error"]
    )
    progress = _Progress(len(seeds), len(seeds) - len(todo) - failed, failed)
    if todo:
        from dask.distributed import as_completed

        with dask_client(scheduler, workers) as client:  # an unreachable one: nothing written
            if not resume:
                _start(out, settings)
            futures = {
                client.submit(
                    calibrate_scene,
                    seed,
                    method,
                    constraints,
                    options,
                    length_scale,
                    key=f"scene-{seed}",
                    pure=False,
                ): seed
                for seed in todo
            }
            for future in as_completed(futures):
                seed = futures[future]
                try:
                    rows, scene = future.result()
                except Exception as err:  # the worker died: the scene is a failed row
                    rows = pd.DataFrame(columns=list(CALIBRATION_COLUMNS))
                    scene = dict.fromkeys(SCENE_COLUMNS, np.nan)
                    scene.update(seed=seed, method=method, fit_status="", flipped="")
                    scene["error"] = f"{type(err).__name__}: {err}".replace("\n", " ")
                _save(out, seed, rows, scene)
                saved[seed] = (rows, scene)
                progress.update(scene)
    progress.close()
    parts = [saved[s][0] for s in seeds if len(saved[s][0])]
    calibration = (
        pd.concat(parts, ignore_index=True)
        if parts
        else pd.DataFrame(columns=list(CALIBRATION_COLUMNS))
    )
    scene_table = pd.DataFrame([saved[s][1] for s in seeds], columns=list(SCENE_COLUMNS))
    _write_csv(calibration, out / "calibration.csv")
    _write_csv(scene_table, out / "scenes.csv")
    plot_calibration(calibration, out / "calibration.png")
    return calibration, scene_table, summarise(calibration, scene_table)
