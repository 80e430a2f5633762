"""Accuracy of denoised configurations against a known truth (for the simulator and benchmarks).

The error that noise removal can remove is the part of ``q − q̄`` in the directions
the state's true surfaces constrain: whitened by the noise sd, ``e = (q − q̄) / σ``,
projected onto the span of the rows of ``G σ`` (G = ∂φ/∂q of the true surfaces at
``q̄``). A measurement has one noise sd there per constraint; a perfect projection
onto the true surfaces would have none.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

__all__ = ["constrained_errors", "denoising_accuracy", "true_residual"]


def true_residual(task, truth: pd.DataFrame, names):
    """``r(q)``: the φ of constraints ``names`` with their true parameters (``truth.csv``)."""
    table = truth.set_index("constraint")
    models = [task.constraints[n].model for n in names]
    params = [jnp.asarray(table.loc[n, list("bcdef")].to_numpy(dtype=float)) for n in names]
    return lambda x: jnp.stack([m.phi(x, p) for m, p in zip(models, params, strict=True)])


def _constrained_basis(task, truth, names, q_true) -> np.ndarray:
    """An orthonormal basis (n, 4, k) of each sample's constrained directions, whitened."""
    noise = np.asarray(task.noise_sd, dtype=float)
    jacobian = jax.jit(jax.vmap(jax.jacfwd(true_residual(task, truth, names))))
    g = np.asarray(jacobian(jnp.asarray(q_true)))  # (n, k, 4)
    basis, _ = np.linalg.qr(np.swapaxes(g * noise, 1, 2))  # QR over the stack
    return basis


def _whitened_along(task, basis, q_true, q) -> np.ndarray:
    noise = np.asarray(task.noise_sd, dtype=float)
    return np.einsum("nik,ni->nk", basis, (np.asarray(q) - q_true) / noise)


def constrained_errors(task, truth, names, q_true, q) -> np.ndarray:
    """Whitened errors (n, k) of ``q`` in the directions the true surfaces constrain."""
    return _whitened_along(task, _constrained_basis(task, truth, names, q_true), q_true, q)


def denoising_accuracy(task, truth, demos, true_q, denoised) -> pd.DataFrame:
    """Per contact state: RMS constrained error of the measured and denoised samples.

    Also ``within_2sd``: the share of (sample, constraint) pairs whose true φ at the
    denoised point is within two sds of φ over the draws' projections. A last row
    ``all`` pools every contact sample; ``unmarked`` pools those with status
    ``projected``.
    """
    rows, pooled = [], {"m": [], "d": [], "u": [], "w": []}
    for label in np.unique(demos.state):
        names = task.states[label]
        if not names:
            continue
        idx = np.flatnonzero(demos.state == label)
        basis = _constrained_basis(task, truth, names, true_q[idx])
        measured = _whitened_along(task, basis, true_q[idx], demos.q[idx])
        cleaned = _whitened_along(task, basis, true_q[idx], denoised.q[idx])
        # φ at every draw's projection and at the denoised point, in one compiled call.
        points = np.concatenate([denoised.draws[:, idx], denoised.q[None, idx]])
        residual = jax.jit(jax.vmap(jax.vmap(true_residual(task, truth, names))))
        values = np.asarray(residual(jnp.asarray(points)))
        phi_draws, phi = values[:-1], values[-1]
        within = np.abs(phi) <= 2 * np.nanstd(phi_draws, axis=0, ddof=1)
        unmarked = cleaned[denoised.status[idx] == "projected"]
        for key, value in zip("mduw", (measured, cleaned, unmarked, within), strict=True):
            pooled[key].append(np.ravel(value))
        rows.append(
            {
                "state": label,
                "constraints": ", ".join(names),
                "samples": len(idx),
                "measured": np.sqrt(np.mean(measured**2)),
                "denoised": np.sqrt(np.mean(cleaned**2)),
                "within_2sd": float(np.mean(within)),
                "far": int(np.sum(denoised.status[idx] == "far")),
            }
        )

    def rms(key):
        values = np.concatenate(pooled[key])
        return float(np.sqrt(np.mean(values**2))) if values.size else np.nan

    contact = sum(r["samples"] for r in rows)
    counts = {"all": contact, "unmarked": int(np.sum(denoised.status == "projected"))}
    for name, key in (("all", "d"), ("unmarked", "u")):
        rows.append(
            {
                "state": name,
                "constraints": "",
                "samples": counts[name],
                "measured": rms("m"),
                "denoised": rms(key),
                "within_2sd": float(np.mean(np.concatenate(pooled["w"]))),
                "far": int(np.sum(denoised.status == "far")),
            }
        )
    return pd.DataFrame(rows)
