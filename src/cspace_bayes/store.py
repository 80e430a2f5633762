"""Results folders: written whole or not at all, and read back.

:func:`save_results` writes into a temporary folder beside ``out`` and renames
it into place only once every file is complete; an existing ``out`` is replaced
only then, and only when it is a results folder of ours
(:mod:`cspace_bayes.outputs`). :func:`load_results` reads a folder back for
another program.

A folder holds ``summary.csv``, ``flags.csv``, ``task.toml`` and
``demonstrations.csv`` (the task and the samples as fitted, so that a report or
another program needs nothing else), for ``map`` and ``nuts`` ``posterior.nc``,
and, when written by ``cspace-bayes fit``, ``report.html``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from cspace_bayes.data import load_demonstrations
from cspace_bayes.errors import InputError
from cspace_bayes.outputs import write_folder_atomically
from cspace_bayes.problem import build_problem
from cspace_bayes.results import FitResult
from cspace_bayes.task import load_task, task_to_toml

__all__ = [
    "load_posterior",
    "load_results",
    "save_results",
    "write_results",
]


def write_results(result: FitResult, folder) -> None:
    """Write ``summary.csv``, ``flags.csv``, ``task.toml``, ``demonstrations.csv``, where the
    result has them ``samples.csv`` and ``noise_scales.csv``, and, for a posterior,
    ``posterior.nc`` into the existing ``folder`` (not atomic: see :func:`save_results`)."""
    folder = Path(folder)
    result.summary().to_csv(folder / "summary.csv", index=False)
    if result.flags is None:
        raise ValueError(
            "the result has no flags table; results of cspace_bayes.fit have one, or set it "
            "with dataclasses.replace(result, flags=cspace_bayes.check(result))"
        )
    result.flags.to_csv(folder / "flags.csv", index=False)
    (folder / "task.toml").write_text(task_to_toml(result.problem.task), encoding="utf-8")
    result.problem.demos.frame.to_csv(folder / "demonstrations.csv", index=False)
    if result.samples is not None:
        result.samples.to_csv(folder / "samples.csv", index=False)
    if result.noise is not None:
        result.noise.to_csv(folder / "noise_scales.csv", index=False)
    if result.posterior is not None:
        result.posterior.to_netcdf(folder / "posterior.nc", engine="h5netcdf")


def save_results(result: FitResult, out, *, force: bool = False) -> Path:
    """Write the results folder ``out`` (:func:`write_results`), whole or not at all.

    ``out`` must be new, empty or a results folder of ours; ``force`` replaces any
    other folder (:func:`cspace_bayes.outputs.check_folder_out` says which are
    refused even then).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import cspace_bayes as cb
    >>> from cspace_bayes.simulate import example_problem
    >>> folder = pathlib.Path(tempfile.mkdtemp()) / "R"
    >>> out = cb.save_results(cb.fit(example_problem(), "tls"), folder)
    >>> sorted(p.name for p in out.iterdir())
    ['.cspace-bayes', 'demonstrations.csv', 'flags.csv', 'summary.csv', 'task.toml']
    """
    return write_folder_atomically(
        out, "results", lambda folder: write_results(result, folder), force=force
    )


def _results_folder(folder) -> Path:
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such results folder; give the --out folder of a fit")
    return folder


def load_posterior(folder):
    """The DataTree of a results folder's ``posterior.nc``, loaded into memory, or ``None``
    where it has none (a ``tls`` fit). Only that file is read (denoising needs no more).

    Raises
    ------
    InputError
        When the folder does not exist.
    """
    import xarray as xr

    path = _results_folder(folder) / "posterior.nc"
    if not path.exists():
        return None
    with xr.open_datatree(path, engine="h5netcdf") as tree:
        return tree.load()


def load_results(folder) -> FitResult:
    """Read a results folder written by ``cspace-bayes fit`` (or :func:`save_results`).

    Returns
    -------
    FitResult
        The fit as the folder describes it (:meth:`FitResult.from_tables`): the
        problem rebuilt from the folder's task and demonstrations, the estimates and
        the flags from its tables, and ``posterior`` the DataTree of ``posterior.nc``
        loaded into memory (``None`` for ``tls``, which has no posterior).

    Raises
    ------
    InputError
        When the folder or one of its files is missing.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import cspace_bayes as cb
    >>> from cspace_bayes.simulate import example_problem
    >>> folder = pathlib.Path(tempfile.mkdtemp()) / "R"
    >>> out = cb.save_results(cb.fit(example_problem(), "tls"), folder)
    >>> result = cb.load_results(out)
    >>> result.method, result.posterior is None, result.constraints  # tls has no posterior
    ('tls', True, ('b-10', 'b-8'))
    """
    folder = _results_folder(folder)
    for name in ("summary.csv", "flags.csv", "task.toml"):
        if not (folder / name).exists():
            raise InputError(
                f"{folder}: {name} is missing, so this is not a complete results folder; "
                "run cspace-bayes fit again with --out pointing here"
            )
    if not (folder / "demonstrations.csv").exists():
        raise InputError(
            f"{folder}: the results folder has no demonstrations.csv (older folders lack it); "
            "run cspace-bayes fit again to write it"
        )
    task = load_task(folder / "task.toml")
    problem = build_problem(task, load_demonstrations(folder / "demonstrations.csv", task))
    posterior = load_posterior(folder)
    summary = pd.read_csv(folder / "summary.csv")
    flags = pd.read_csv(folder / "flags.csv", keep_default_na=False)
    try:
        result = FitResult.from_tables(problem, summary, flags, posterior)
    except InputError as err:
        raise InputError(f"{folder}: {err}") from None
    extra = {}
    if (folder / "samples.csv").exists():
        extra["samples"] = pd.read_csv(
            folder / "samples.csv", dtype={"demo": str, "state": str, "suggested_state": str}
        ).fillna({"suggested_state": ""})
    if (folder / "noise_scales.csv").exists():
        extra["noise"] = pd.read_csv(folder / "noise_scales.csv")
    return dataclasses.replace(result, **extra) if extra else result
