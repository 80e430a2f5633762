r"""Noise removal: demonstrated configurations carried onto the modelled C-space.

For a sample in a contact state, the denoised configuration is the point of the
intersection :math:`M` of the state's C-surfaces nearest to the measurement
:math:`q` in the metric of the noise :math:`\Sigma`,

.. math::

    \hat q(p) = \arg\min_{x \in M(p)} (x - q)^\top \Sigma^{-1} (x - q),

found by :func:`cspace_bayes.projection.project` (iterated linearised constrained
least squares, JAX derivatives, batched over samples). Done for each of a set of
posterior draws :math:`p_s` of the parameters, it gives the denoised configuration's mean and
sd per coordinate: the model's uncertainty carried onto the path.

Every sample is kept. Its ``status`` is

* ``free``: a free-space sample, passed through unchanged (sd 0);
* ``projected``: moved onto its state's surfaces;
* ``far``: projected, but the Mahalanobis distance moved
  :math:`\sqrt{(\bar{\hat q} - q)^\top \Sigma^{-1} (\bar{\hat q} - q)}` exceeds
  ``max_distance`` noise sds, a sign of a mislabelled state or of a poor surface;
* ``failed``: the projection reached the surfaces for fewer than half of the
  draws (:data:`MIN_CONVERGED`); the denoised columns then hold the
  measurement and the sds are NaN. Otherwise mean and sd are over the draws
  whose projection converged (the ``draws`` column counts them);
* ``suspect``: a sample that the robust fit did not explain by its label (a
  ``p_outlier`` of at least 0.5 in the fit's ``samples.csv``: mislabelled or a
  glitch, :mod:`cspace_bayes.robust`), passed through unprojected (sds NaN, no
  draws) unless asked for: projected onto its label's surfaces it would move
  along a wrong state.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from cspace_bayes.data import Demonstrations, demonstrations_from_frame
from cspace_bayes.errors import InputError
from cspace_bayes.models import COORDINATE_NAMES, PARAMETER_NAMES
from cspace_bayes.outputs import (
    PARQUET_GENERATOR,
    check_file_out,
    is_denoised_file,
    write_file_atomically,
)
from cspace_bayes.projection import project
from cspace_bayes.sample_results import set_aside_samples
from cspace_bayes.surfaces import MAX_SLOTS, slot_residual
from cspace_bayes.task import Task

__all__ = [
    "COORDINATES",
    "MAX_DISTANCE",
    "STATUSES",
    "Denoised",
    "check_denoised_out",
    "denoise",
    "denoise_configurations",
    "denoised_table",
    "path_draws",
    "posterior_draws",
    "write_denoised",
]

COORDINATES = COORDINATE_NAMES
STATUSES = ("free", "projected", "far", "failed", "suspect")
#: Default limit on the Mahalanobis distance moved, in noise sds. At the truth
#: the squared distance of a k-constraint sample is χ² with k degrees of freedom:
#: beyond 5 sds is a chance of about 2e-5 for k = 3.
MAX_DISTANCE = 5.0
#: A projection has reached the surfaces when every |φ| is below this share of
#: the smallest positional noise sd (φ is a length for the contact models).
CONVERGED = 1e-6
#: A sample is ``failed`` when fewer than this share of the draws reach its
#: surfaces (for a poorly determined pair of surfaces some draws may not meet
#: near the measurement); otherwise its mean and sd are over the draws that do.
MIN_CONVERGED = 0.5
#: Linearised steps per projection: from a measurement a few noise sds off the
#: surfaces the solve converges quadratically, to rounding in about four steps.
PROJECTION_ITERATIONS = 8
#: Posterior draws used by default (evenly spaced through the chains).
DEFAULT_DRAWS = 100


def posterior_draws(posterior, n_draws: int | None = DEFAULT_DRAWS):
    """Every constraint's ``(b, c, d, e, f)`` per draw from a posterior.

    Parameters
    ----------
    posterior : xarray.DataTree or xarray.Dataset
        A DataTree with a ``posterior`` group (as in ``posterior.nc``), or that
        group itself: variables ``b c d e f`` with dims ``(chain, draw, constraint)``.
    n_draws : int or None
        Keep this many draws, evenly spaced through the stacked chains; ``None``
        keeps them all.

    Returns
    -------
    names : tuple of str
        The constraint coordinate.
    draws : numpy.ndarray, shape (S, m, 5)
    """
    group = posterior
    if "posterior" in getattr(posterior, "children", {}):
        group = posterior["posterior"]
    dataset = group.to_dataset() if hasattr(group, "to_dataset") else group
    stacked = [
        dataset[p].stack(sample=("chain", "draw")).transpose("sample", "constraint").to_numpy()
        for p in PARAMETER_NAMES
    ]
    draws = np.stack(stacked, axis=-1).astype(np.float64)
    if n_draws is not None and n_draws < draws.shape[0]:
        keep = np.linspace(0, draws.shape[0] - 1, n_draws).round().astype(int)
        draws = draws[keep]
    names = tuple(str(c) for c in dataset["constraint"].to_numpy())
    return names, draws


@dataclass(frozen=True)
class Denoised:
    """Denoised configurations of a set of samples.

    Attributes
    ----------
    q : numpy.ndarray, shape (n, 4)
        Mean over the draws of the projected ``(y, z, theta, delta)``, theta in radians.
    sd : numpy.ndarray, shape (n, 4)
        Their sd over the draws (0 for free space, NaN where the projection failed).
    distance : numpy.ndarray, shape (n,)
        Mahalanobis distance from the measurement to ``q``, in noise sds.
    status : numpy.ndarray of str, shape (n,)
        One of :data:`STATUSES` per sample.
    draws : numpy.ndarray, shape (S, n, 4)
        The projection for every posterior draw (NaN where that draw's projection
        did not reach the surfaces; the measurement for free space).
    converged : numpy.ndarray of int, shape (n,)
        How many draws reached the surfaces.
    """

    q: np.ndarray
    sd: np.ndarray
    distance: np.ndarray
    status: np.ndarray
    draws: np.ndarray
    converged: np.ndarray

    def counts(self) -> dict[str, int]:
        """How many samples have each status."""
        return {s: int(np.sum(self.status == s)) for s in STATUSES}


def _slots(task: Task, states, names):
    """Per sample: model index, constraint index and mask of each slot (n, MAX_SLOTS)."""
    index = {n: k for k, n in enumerate(names)}
    models = tuple(dict.fromkeys(task.constraints[n].model for n in names))
    phis = tuple(m.phi for m in models)
    n = len(states)
    model_slot = np.zeros((n, MAX_SLOTS), dtype=np.int32)
    constraint_slot = np.zeros((n, MAX_SLOTS), dtype=np.int64)
    mask = np.zeros((n, MAX_SLOTS))
    for label in np.unique(states):
        held = task.states[label]
        missing = [c for c in held if c not in index]
        if missing:
            raise InputError(
                f"state {label!r} holds constraint {missing[0]!r}, which the posterior does not "
                f"estimate (it has {', '.join(names)}); fit a posterior on data that include "
                "this state"
            )
        rows = states == label
        for j, c in enumerate(held):
            model_slot[rows, j] = models.index(task.constraints[c].model)
            constraint_slot[rows, j] = index[c]
            mask[rows, j] = 1.0
    return phis, model_slot, constraint_slot, mask


@functools.partial(jax.jit, static_argnums=(0, 6))
def _project_draws(phis, q, draws, constraint_slot, model_slot, mask, iterations, metric):
    """Projections (S, n, 4) and residuals (S, n, K) of every sample for every draw."""

    def one(q, params, model_index, mask):
        def residual(x):
            return slot_residual(phis, x, params, model_index, mask)

        return project(residual, q, metric, mask, iterations)

    def per_draw(params):
        return jax.vmap(one)(q, params[constraint_slot], model_slot, mask)

    return jax.lax.map(per_draw, draws)


def denoise_configurations(
    task: Task,
    q: np.ndarray,
    states,
    names,
    draws: np.ndarray,
    *,
    max_distance: float = MAX_DISTANCE,
    suspect: np.ndarray | None = None,
) -> Denoised:
    """Project configurations onto their states' C-surfaces, once per posterior draw.

    Parameters
    ----------
    task : Task
        Gives the states' constraints and the noise Σ (the projection's metric).
    q : numpy.ndarray, shape (n, 4)
        Measured ``(y, z, theta, delta)``, theta in radians.
    states : array of str, shape (n,)
        Each sample's state label (a key of ``task.states``).
    names : sequence of str
        The constraints of ``draws``.
    draws : numpy.ndarray, shape (S, m, 5)
        ``(b, c, d, e, f)`` per draw and constraint (see :func:`posterior_draws`).
    max_distance : float
        Samples moved further than this many noise sds are marked ``far``.
    suspect : array of bool, shape (n,), optional
        Samples to pass through unprojected, as ``suspect`` (see the module's text).

    Returns
    -------
    Denoised
    """
    q = np.asarray(q, dtype=np.float64)
    states = np.asarray(states, dtype=str)
    draws = np.asarray(draws, dtype=np.float64)
    if draws.ndim != 3 or draws.shape[1:] != (len(names), 5):
        raise ValueError(f"draws must have shape (S, {len(names)}, 5), not {draws.shape}")
    unknown = sorted(set(states) - set(task.states))
    if unknown:
        raise InputError(
            f"state {unknown[0]!r} is not defined in the task's [states]; add it or correct "
            "the label"
        )
    phis, model_slot, constraint_slot, mask = _slots(task, states, names)
    noise_sd = task.metric_noise_sd
    n, s = len(q), len(draws)
    out = np.broadcast_to(q, (s, n, 4)).copy()
    held = np.zeros(n, dtype=bool) if suspect is None else np.asarray(suspect, dtype=bool)
    held = held & mask.any(axis=1)  # free space explains any sample
    mask[held] = 0.0  # not projected
    contact = mask.any(axis=1)
    used = np.full(n, s)
    if contact.any():
        projected, residual = _project_draws(
            phis,
            jnp.asarray(q[contact]),
            jnp.asarray(draws),
            jnp.asarray(constraint_slot[contact]),
            jnp.asarray(model_slot[contact]),
            jnp.asarray(mask[contact]),
            PROJECTION_ITERATIONS,
            jnp.diag(jnp.asarray(noise_sd**2)),
        )
        projected, residual = np.asarray(projected), np.asarray(residual)
        tolerance = CONVERGED * noise_sd[:2].min()
        ok = np.all(np.isfinite(projected), axis=2) & np.all(np.abs(residual) <= tolerance, axis=2)
        out[:, contact] = np.where(ok[..., None], projected, np.nan)
        used[contact] = ok.sum(axis=0)
    failed = contact & (used < MIN_CONVERGED * s)
    filled = np.where(failed[None, :, None], 0.0, out)  # failed samples are set below
    with warnings.catch_warnings():
        # A sample with a single converged draw has no sd (NaN), which is what it reports.
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(filled, axis=0)
        sd = np.nanstd(filled, axis=0, ddof=1) if s > 1 else np.zeros_like(mean)
    mean[~contact], sd[~contact] = q[~contact], 0.0
    mean[failed], sd[failed] = q[failed], np.nan
    distance = np.sqrt(np.sum(((mean - q) / noise_sd) ** 2, axis=1))
    status = np.where(contact, "projected", "free").astype("<U9")
    status[contact & (distance > max_distance)] = "far"
    status[failed] = "failed"
    status[held] = "suspect"
    sd[held], distance[held], used[held] = np.nan, np.nan, 0
    out[:, held] = np.nan
    return Denoised(q=mean, sd=sd, distance=distance, status=status, draws=out, converged=used)


def denoise(
    task: Task,
    data,
    posterior,
    *,
    n_draws: int | None = DEFAULT_DRAWS,
    max_distance: float = MAX_DISTANCE,
    samples: pd.DataFrame | None = None,
) -> tuple[pd.DataFrame, Denoised]:
    """Denoise demonstrations with a posterior; the table of ``cspace-bayes denoise``.

    Parameters
    ----------
    task : Task
    data : Demonstrations or pandas.DataFrame
        The samples (a frame is checked as :func:`~cspace_bayes.data.load_demonstrations` does).
    posterior : xarray.DataTree or xarray.Dataset
        See :func:`posterior_draws`.
    n_draws : int or None
        Posterior draws to project with.
    max_distance : float
        See :func:`denoise_configurations`.
    samples : pandas.DataFrame, optional
        A robust fit's ``samples.csv`` table (:attr:`FitResult.samples`): its rows with
        a ``p_outlier`` of at least 0.5, matched by ``demo`` and ``t``, are ``suspect``.

    Returns
    -------
    table : pandas.DataFrame
        The input columns, then ``y_denoised, z_denoised, theta_denoised,
        delta_denoised``, their ``..._sd`` columns (data units: theta in the
        task's angle unit), ``distance`` (noise sds moved), ``draws`` (how many
        posterior draws reached the surfaces) and ``status``.
    denoised : Denoised
        The arrays behind it, with every draw's projection.

    Examples
    --------
    >>> import cspace_bayes as cb
    >>> from cspace_bayes.simulate import example_problem, simulate
    >>> sim = simulate("floor-wall")
    >>> result = cb.fit(example_problem(), "map")
    >>> table, _ = cb.denoise(sim.task, sim.demonstrations, result.posterior, n_draws=5)
    >>> table.status.value_counts().to_dict()
    {'projected': 300, 'free': 24}
    """
    demos = data if isinstance(data, Demonstrations) else demonstrations_from_frame(data, task)
    names, draws = posterior_draws(posterior, n_draws)
    result = denoise_configurations(
        task,
        demos.q,
        demos.state,
        names,
        draws,
        max_distance=max_distance,
        suspect=None if samples is None else set_aside_samples(demos, samples),
    )
    return denoised_table(task, demos, result), result


def denoised_table(task: Task, demos: Demonstrations, result: Denoised) -> pd.DataFrame:
    """The input rows with the denoised columns of :func:`denoise` appended."""
    table = demos.frame.reset_index(drop=True).copy()
    unit = np.array([1.0, 1.0, 1.0 / task.angle_factor, 1.0])
    coords = COORDINATES if demos.has_delta else COORDINATES[:3]
    for j, name in enumerate(coords):
        table[f"{name}_denoised"] = result.q[:, j] * unit[j]
    for j, name in enumerate(coords):
        table[f"{name}_denoised_sd"] = result.sd[:, j] * unit[j]
    table["distance"] = result.distance
    table["draws"] = result.converged
    table["status"] = result.status
    return table


def path_draws(demos: Demonstrations, result: Denoised, demo: str):
    """One demonstration's denoised path for every draw, for a planner.

    Returns
    -------
    xarray.DataArray
        Dims ``(draw, t, coordinate)``; coordinates ``t`` (seconds), ``coordinate``
        (``y z theta delta``, theta in radians) and ``status`` along ``t``.
    """
    import xarray as xr

    rows = np.flatnonzero(demos.demo == str(demo))
    if rows.size == 0:
        raise InputError(
            f"{demos.source}: no demonstration named {demo!r} (there are "
            f"{', '.join(sorted(set(demos.demo)))}); use one of those names"
        )
    return xr.DataArray(
        result.draws[:, rows],
        dims=("draw", "t", "coordinate"),
        coords={
            "t": demos.t[rows],
            "coordinate": list(COORDINATES),
            "status": ("t", result.status[rows]),
        },
        name=f"denoised path of demonstration {demo}",
    )


def check_denoised_out(out, *, force: bool = False, inputs=()) -> Path:
    """Refuse an ``--out`` table that :func:`write_denoised` may not write.

    It must end in ``.csv`` or ``.parquet``, be new or a table of ours
    (:func:`is_denoised_file`) unless ``force``, and never be one of ``inputs``
    or a folder (:func:`~cspace_bayes.outputs.check_file_out`).

    Raises
    ------
    InputError
        Naming ``out``, what is wrong and what to do instead.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise InputError(
            f"--out {out}: unknown output type {suffix!r}; name a .csv or .parquet file"
        )
    return check_file_out(out, ours=is_denoised_file, force=force, inputs=inputs)


def write_denoised(table: pd.DataFrame, out, *, force: bool = False, inputs=()) -> Path:
    """Write a :func:`denoise` table to ``out`` (``.csv`` or ``.parquet``), atomically.

    ``out`` is checked first by :func:`check_denoised_out`. Parquet files carry a
    generator tag in their schema's metadata, by which a rerun knows them as ours.
    """
    out = check_denoised_out(out, force=force, inputs=inputs)

    def write(path):
        if out.suffix.lower() == ".csv":
            table.to_csv(path, index=False, float_format="%.9g")
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        arrow = pa.Table.from_pandas(table, preserve_index=False)
        metadata = {**(arrow.schema.metadata or {}), **PARQUET_GENERATOR}
        pq.write_table(arrow.replace_schema_metadata(metadata), path)

    return write_file_atomically(out, write)
