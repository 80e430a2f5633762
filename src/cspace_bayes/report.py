"""The HTML report of a fit: what was estimated, how well, and what to demonstrate next.

One self-contained page (inline CSS, figures as embedded PNG; no scripts, no network):

* the estimates in the form of the paper's Table 1 (estimate, sd and 90 % interval
  per parameter, the true value beside it when a ``truth.csv`` is given, and the
  states of each constraint's data set), with each constraint's status;
* the flags: status, reasons and advice, as in ``flags.csv``;
* for each constraint, its data on its surface: the residual φ(q_i; estimate) of
  every sample of its data set against each configuration variable φ depends on,
  the demonstrated range of that variable shaded, and the posterior's 90 % band of
  the surface's offset φ(q; draw) − φ(q; estimate) along a sweep of the variable
  beyond that range (narrow where the data pin the surface, fanning out where
  they do not);
* pair plots (arviz-plots) of (b, c, d) of the constraints that need more
  demonstration, and rank and trace plots of those that did not converge.

:func:`report_html` builds the page from a results folder's contents and the
demonstrations; :func:`write_report` writes it atomically.
"""

from __future__ import annotations

import base64
import datetime
import functools
import html
import io
import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from cspace_bayes.advice import MIN_SPAN
from cspace_bayes.errors import InputError
from cspace_bayes.models import COORDINATE_NAMES, PARAMETER_NAMES
from cspace_bayes.outputs import (
    GENERATOR_TAG,
    check_file_out,
    is_report_file,
    write_file_atomically,
)
from cspace_bayes.problem import Problem
from cspace_bayes.results import FitResult
from cspace_bayes.rows import padded_size

__all__ = ["load_truth", "report_html", "write_report"]

STATUS_COLOUR = {
    "ok": "#1a7f37",
    "needs_more_demonstration": "#b35900",
    "not_converged": "#c62828",
    "check_samples": "#7b1fa2",
    "unchecked": "#6e6e6e",
}
VARIABLES = COORDINATE_NAMES
#: Said in place of the rank and trace plots, which compare chains, for a posterior of one.
ONE_CHAIN_NOTE = (
    "<p class='note'>Rank and trace plots compare chains; this posterior has one chain "
    "(map's Laplace draws), so they are left out. Fit with --method nuts for them.</p>"
)
#: Display unit per length variable: name and factor from the internal unit (metres).
DISPLAY = {"y": ("mm", 1e3), "z": ("mm", 1e3), "delta": ("mm", 1e3)}


def _display(task, name: str) -> tuple[str, float]:
    """The page's unit of a configuration variable and its factor from the internal one:
    mm for lengths, the task file's angle unit for θ (as in the flags and advice)."""
    if name == "theta":
        return ("°" if task.angle_unit == "deg" else "rad"), 1.0 / task.angle_factor
    return DISPLAY[name]


#: The sweep of a residual figure reaches this share of the demonstrated span (or of
#: the advice's smallest span, :data:`cspace_bayes.advice.MIN_SPAN`, whichever is
#: larger) beyond each end of the data.
SWEEP_BEYOND = 1.0
BAND_DRAWS = 200
FIGSIZE = {"pair": (7.0, 5.0), "rank": (10.0, 2.2), "trace": (10.0, 4.0)}
SCATTER_POINTS = 1500


def load_truth(path, constraints) -> pd.DataFrame:
    """Read a ``truth.csv`` (``constraint, b, c, d, e, f``) for the constraints fitted.

    Returns the table indexed by constraint. Raises :class:`InputError` naming the
    file when a column is missing, a value is not a number, or a fitted constraint
    has no row.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such truth file; give a CSV with columns constraint, b..f")
    table = pd.read_csv(path, dtype={"constraint": str})
    missing = [c for c in ("constraint", *PARAMETER_NAMES) if c not in table.columns]
    if missing:
        raise InputError(
            f"{path}: column(s) {', '.join(missing)} missing; a truth file has the columns "
            "constraint, b, c, d, e, f (as written by cspace-bayes simulate)"
        )
    values = table[list(PARAMETER_NAMES)].apply(pd.to_numeric, errors="coerce")
    bad = values.isna().any(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(
            f"{path}: data row {row + 1} (line {row + 2}): a value of b..f is not a number; "
            "write every parameter as a number"
        )
    values.index = table["constraint"]
    absent = [name for name in constraints if name not in values.index]
    if absent:
        raise InputError(
            f"{path}: no row for constraint(s) {', '.join(absent)}; add them or leave out --truth"
        )
    return values


def _png(fig) -> str:
    """The figure as an ``<img>`` with an embedded PNG; closes the figure (pyplot's too).

    A figure with a layout engine is laid out as it is drawn, once; any other is cropped
    to what it draws (``bbox_inches="tight"``, which draws it twice).
    """
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    crop = None if fig.get_layout_engine() is not None else "tight"
    fig.savefig(buffer, format="png", dpi=90, bbox_inches=crop)
    plt.close(fig)
    data = base64.b64encode(buffer.getvalue()).decode("ascii")
    return f'<img alt="figure" src="data:image/png;base64,{data}">'


def _estimates(summary: pd.DataFrame, column: str, constraints) -> np.ndarray:
    table = summary.pivot(index="constraint", columns="parameter", values=column)
    return table.reindex(index=list(constraints), columns=list(PARAMETER_NAMES)).to_numpy()


@functools.cache
def _phi_over_q(phi):
    """``(params rows, q rows) -> φ`` for every pair, compiled once per model and shape."""
    import jax

    over_q = jax.vmap(phi, (0, None))
    return jax.jit(jax.vmap(lambda params, q: over_q(q, params), (0, None)))


def _phi_grid(model, q, params):
    """φ for every (params row, q row): shape (len(params), len(q)).

    Both sets of rows are padded to a power of two (:func:`~cspace_bayes.rows.padded_size`),
    so a report compiles a few functions per model, not one per constraint and panel.
    """
    q = np.asarray(q, dtype=np.float64)
    params = np.asarray(params, dtype=np.float64)
    n, m = len(q), len(params)
    if not n or not m:  # nothing to pad from (np.pad's "edge" needs a row)
        return np.zeros((m, n))
    q = np.pad(q, [(0, padded_size(n) - n), (0, 0)], mode="edge")
    params = np.pad(params, [(0, padded_size(m) - m), (0, 0)], mode="edge")
    return np.asarray(_phi_over_q(model.phi)(params, q))[:m, :n]


def residual_figure(problem: Problem, m: int, estimate, draws=None, truth=None, suspect=None):
    """Residuals of constraint ``m``'s data set on its estimated surface, per variable.

    Parameters
    ----------
    problem : Problem
    m : int
        Index into ``problem.constraints``.
    estimate : array_like, shape (5,)
        The constraint's ``(b, c, d, e, f)``.
    draws : array_like, shape (S, 5), optional
        Posterior draws of the same; with them each panel shows the 90 % band of
        φ(q; draw) − φ(q; estimate) along a sweep of the variable, the other
        variables held at the data sample nearest the data's mean.
    truth : array_like, shape (5,), optional
        The true parameters: their offset φ(q; truth) − φ(q; estimate) along the
        same sweep is drawn as a dashed line.
    suspect : array of bool, optional
        Per sample of the data set (in :meth:`Problem.data_set` order), whether a
        robust fit set it aside: every such sample is drawn as a cross.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    model = problem.models[m]
    q = problem.q[problem.data_set(m)]
    estimate = np.asarray(estimate, dtype=np.float64)
    residual = _phi_grid(model, q, estimate[None])[0]
    used = [0, 1, 2, 3] if model.uses_head else [0, 1, 2]  # δ moves only the head
    scale = problem.noise_sd
    centre = q[np.argmin((((q - q.mean(axis=0)) / scale) ** 2).sum(axis=1))]
    shown = np.random.default_rng(0).permutation(len(q))[:SCATTER_POINTS]
    fig = Figure(figsize=(3.2 * len(used), 2.6), layout="tight")
    axes = fig.subplots(1, len(used), sharey=True)
    for ax, j in zip(np.atleast_1d(axes), used, strict=True):
        name = VARIABLES[j]
        unit, factor = _display(problem.task, name)
        lo, hi = q[:, j].min(), q[:, j].max()
        span = max(hi - lo, MIN_SPAN[name])
        ax.axvspan(lo * factor, hi * factor, color="#d8e6f3", zorder=0, label="data range")
        sweep = np.linspace(lo - SWEEP_BEYOND * span, hi + SWEEP_BEYOND * span, 121)
        if name == "theta":
            sweep = np.clip(sweep, -math.pi / 2, math.pi / 2)
        qs = np.tile(centre, (len(sweep), 1))
        qs[:, j] = sweep
        at_estimate = _phi_grid(model, qs, estimate[None])[0]
        if draws is not None:
            offset = _phi_grid(model, qs, np.asarray(draws)) - at_estimate
            band = np.quantile(offset, [0.05, 0.95], axis=0) * 1e3
            ax.fill_between(
                sweep * factor,
                band[0],
                band[1],
                color="#f4a261",
                alpha=0.5,
                lw=0,
                label="posterior 90 % band",
            )
        if truth is not None:
            true_offset = _phi_grid(model, qs, np.asarray(truth)[None])[0] - at_estimate
            ax.plot(sweep * factor, true_offset * 1e3, "--", color="#c62828", lw=1, label="truth")
        ax.scatter(
            q[shown, j] * factor,
            residual[shown] * 1e3,
            s=3,
            color="#1d3557",
            alpha=0.5,
            lw=0,
            label="data",
        )
        if suspect is not None and np.any(suspect):
            ax.scatter(
                q[suspect, j] * factor,
                residual[suspect] * 1e3,
                s=14,
                marker="x",
                color="#7b1fa2",
                lw=0.8,
                label="set aside (samples.csv)",
            )
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set_xlabel(f"{name} ({unit})")
    np.atleast_1d(axes)[0].set_ylabel("φ (mm)")
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{problem.constraints[m]}: data on the estimated C-surface", fontsize=10)
    return fig


def _state_colours(problem: Problem) -> dict[str, str]:
    """One colour per state label, free space first (the timeline's and the geometry's)."""
    labels = sorted(set(problem.demos.state), key=lambda s: (len(problem.task.states[s]), s))
    return {s: f"C{k % 10}" for k, s in enumerate(labels)}


def timeline_figure(problem: Problem):
    """The contact state of every sample over time, one row per demonstration."""
    from matplotlib.figure import Figure

    demos = problem.demos
    names = list(dict.fromkeys(demos.demo))
    colours = _state_colours(problem)
    labels = list(colours)
    fig = Figure(figsize=(9.0, 0.45 * len(names) + 1.4))
    ax = fig.add_subplot()
    for row, name in enumerate(names):
        rows = np.flatnonzero(demos.demo == name)
        t, state = demos.t[rows], demos.state[rows]
        cuts = np.flatnonzero(state[1:] != state[:-1]) + 1
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(rows)], strict=True):
            end = t[b] if b < len(rows) else t[-1] + (t[-1] - t[0]) / max(len(rows) - 1, 1)
            ax.broken_barh([(t[a], end - t[a])], (row - 0.4, 0.8), color=colours[state[a]])
    ax.set_yticks(range(len(names)), names)
    ax.invert_yaxis()
    ax.set_xlabel("t (s)")
    handles = [
        _patch(colours[s], f"{s}: {', '.join(problem.task.states[s]) or 'free'}") for s in labels
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=7)
    return fig


#: The models whose contact point :func:`contact_points` knows (a user's model is left
#: out of the geometry figure, with a sentence).
GEOMETRY_MODELS = ("body_vertex_edge", "body_edge_vertex", "head_vertex_edge", "head_edge_vertex")
PART_TITLES = {
    "environment": "environment (world frame)",
    "body": "body (its frame)",
    "head": "head (its frame)",
}


def contact_points(model, q, params) -> np.ndarray:
    r"""Each configuration's contact point (n, 2) in the frame of the constraint's edge,
    for the built-in models: where the vertex is when the sample is in contact, so that
    :math:`n \cdot p - b = \phi` (zero on the surface).

    A vertex on the body or head meets an edge in the world at
    :math:`A + R(\theta)(c', d)` (:math:`c' = c - \delta` on the head); a vertex in the
    world meets an edge on the body at :math:`R(\theta)^\top((c, d) - A)`, on the head
    that plus :math:`(\delta, 0)`.
    """
    q = np.asarray(q, dtype=np.float64)
    y, z, theta, delta = q.T
    c, d = float(params[1]), float(params[2])
    cos, sin = np.cos(theta), np.sin(theta)
    if model.edge_part == "environment":
        cx = c - delta if model.vertex_part == "head" else np.full_like(y, c)
        return np.column_stack([y + cos * cx - sin * d, z + sin * cx + cos * d])
    dy, dz = c - y, d - z
    points = np.column_stack([cos * dy + sin * dz, -sin * dy + cos * dz])
    if model.edge_part == "head":
        points[:, 0] += delta
    return points


def geometry_figure(result: FitResult, n_draws: int = 40):
    """The fitted features, each in its part's frame: the environment's edges and
    vertices with the demonstrated paths of the reference point (y, z) coloured by
    state, and the body's and head's in their own frames. Each edge is drawn over the
    stretch its contacts used; the posterior's draws (where there are any) give thin
    lines and dots around the estimate. In mm. Returns the figure and the constraints
    left out (user models)."""
    from matplotlib.figure import Figure

    problem = result.problem
    task = problem.task
    names = list(problem.constraints)
    post = None if result.posterior is None else result.posterior["posterior"]
    rng = np.random.default_rng(0)
    shown = [m for m, n in enumerate(names) if task.constraints[n].model.name in GEOMETRY_MODELS]
    left_out = [names[m] for m in range(len(names)) if m not in shown]
    parts = ["environment"] + [
        p
        for p in ("body", "head")
        if any(p in (problem.models[m].vertex_part, problem.models[m].edge_part) for m in shown)
    ]
    fig = Figure(figsize=(4.2 * len(parts), 4.4))
    axes = dict(zip(parts, np.atleast_1d(fig.subplots(1, len(parts))), strict=True))
    world = axes["environment"]
    colours = _state_colours(problem)
    q = problem.q
    # What sets each panel's limits: the estimates and the paths, not the draws (those
    # of a poorly determined feature can be metres off; they are cut at the frame).
    extent = {part: [] for part in parts}
    extent["environment"].append(q[:, :2])
    for label, colour in colours.items():
        rows = problem.demos.state == label
        world.plot(1e3 * q[rows, 0], 1e3 * q[rows, 1], ".", ms=1.5, color=colour, alpha=0.5)
    drawn = set()
    for m in shown:
        model, spec = problem.models[m], task.constraints[names[m]]
        params = result.params[m]
        draws = None
        if post is not None:
            every = np.stack(
                [post[p].sel(constraint=names[m]).to_numpy().ravel() for p in "bcdef"], 1
            )
            draws = every[rng.choice(len(every), min(n_draws, len(every)), replace=False)]
        vertex_key = (model.vertex_part, spec.vertex.name, "vertex")
        if result.sharing == "independent" or vertex_key not in drawn:
            drawn.add(vertex_key)
            ax = axes[model.vertex_part]
            if draws is not None:
                ax.plot(1e3 * draws[:, 1], 1e3 * draws[:, 2], ".", ms=2, color="0.4", alpha=0.3)
            ax.plot(1e3 * params[1], 1e3 * params[2], "o", ms=5, color="k")
            extent[model.vertex_part].append(params[None, 1:3])
            ax.annotate(
                spec.vertex.name,
                1e3 * params[1:3],
                fontsize=7,
                xytext=(3, 3),
                textcoords="offset points",
            )
        edge_key = (model.edge_part, spec.edge.name, "edge")
        if result.sharing == "independent" or edge_key not in drawn:
            drawn.add(edge_key)
            ax = axes[model.edge_part]
            rows = [
                k
                for k in range(len(names))
                if task.constraints[names[k]].edge.name == spec.edge.name
                and problem.models[k].edge_part == model.edge_part
                and k in shown
            ]
            points = np.concatenate(
                [
                    contact_points(problem.models[k], q[problem.data_set(k)], result.params[k])
                    for k in rows
                ]
            )
            n = params[3:5]
            along = points @ np.array([-n[1], n[0]])
            span = max(float(np.ptp(along)), 1e-3)
            s = np.array([along.min() - 0.15 * span, along.max() + 0.15 * span])
            for line, style in [
                *(
                    (d, {"color": "C1", "lw": 0.5, "alpha": 0.3})
                    for d in (draws if draws is not None else [])
                ),
                (params, {"color": "k", "lw": 1.5, "gid": "estimate"}),
            ]:
                b, e, f = line[0], line[3], line[4]
                ends = b * np.array([e, f])[None, :] + s[:, None] * np.array([-f, e])[None, :]
                ax.plot(1e3 * ends[:, 0], 1e3 * ends[:, 1], **style)
            extent[model.edge_part].append(params[0] * n + s[:, None] * np.array([-n[1], n[0]]))
            end = 1e3 * (params[0] * n + s[1] * np.array([-n[1], n[0]]))
            ax.annotate(
                f"edge {spec.edge.name}",
                end,
                fontsize=7,
                xytext=(3, -8),
                textcoords="offset points",
            )
    for part, ax in axes.items():
        points = 1e3 * np.concatenate(extent[part]) if extent[part] else np.zeros((1, 2))
        lo, hi = points.min(axis=0), points.max(axis=0)
        pad = 0.15 * max(float(np.max(hi - lo)), 20.0)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_title(PART_TITLES[part], fontsize=9)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("y (mm)" if part == "environment" else "x (mm)")
        ax.set_ylabel("z (mm)" if part == "environment" else "y (mm)")
    return fig, left_out


def _geometry_section(result: FitResult) -> str:
    fig, left_out = geometry_figure(result)
    note = (
        "<p class='note'>The estimated features, each in its part's frame (mm): edges in "
        "black over the stretch their contacts used, vertices as black dots; thin orange "
        "lines and grey dots are draws from the posterior, so their spread is the "
        "uncertainty. The environment's panel also has the demonstrated paths of the "
        "reference point (y, z), coloured by state as in the timeline above."
    )
    if result.posterior is None:
        note += " This fit has no posterior (method tls), so no draws are shown."
    if left_out:
        note += (
            f" Left out: {html.escape(', '.join(left_out))}, whose models are not built in, "
            "so where their contact lies is not known here."
        )
    return f"{note}</p>{_png(fig)}"


def _patch(colour, label):
    from matplotlib.patches import Patch

    return Patch(color=colour, label=label)


STATE_FIT_NOTE = (
    "<p class='note'>How well each state is explained is computed during the fit and not "
    "kept in a results folder; where a state is misfit, flags.csv's reasons say so.</p>"
)


def _state_fit_section(result: FitResult) -> str:
    """The per-state misfit table: mean squared Mahalanobis distance per constraint
    (1 when the noise explains the data), its chi-squared p-value, misfit or not."""
    fit = result.state_fit
    if fit is None:
        return STATE_FIT_NOTE
    names = result.constraints
    rows = []
    for k in range(len(fit.state)):
        cons = ", ".join(names[c] for c in fit.constraints[k]) or "free"
        verdict = "<b>misfit</b>" if fit.misfit[k] else "explained"
        rows.append(
            f"<tr><td>{html.escape(str(fit.state[k]))}</td><td>{html.escape(cons)}</td>"
            f"<td>{int(fit.samples[k])}</td><td>{fit.mean_d2[k]:.2f}</td>"
            f"<td>{fit.p_value[k]:.2g}</td><td>{verdict}</td></tr>"
        )
    return (
        "<p class='note'>Per state: the mean squared Mahalanobis distance of its samples to "
        "its surfaces at the mode, per constraint (about 1 when the task's noise explains "
        "the data), and the chi-squared p-value of their sum.</p><table class='states'>"
        "<tr><th>state</th><th>constraints</th><th>samples</th><th>mean D²</th>"
        "<th>p-value</th><th></th></tr>" + "".join(rows) + "</table>"
    )


def _arviz_figure(kind: str, posterior, name: str):
    """An arviz-plots figure of constraint ``name``: ``pair``, ``rank`` or ``trace``."""
    import arviz_plots as azp

    coords = {"constraint": name}
    with warnings.catch_warnings():
        # arviz-plots 1.3 calls xarray's deprecated Dataset.to_array inside plot_rank.
        warnings.filterwarnings(
            "ignore", message=".*to_array is deprecated", category=FutureWarning
        )
        if kind == "pair":
            plot = azp.plot_pair(
                posterior,
                var_names=["b", "c", "d"],
                coords=coords,
                backend="matplotlib",
                visuals={"divergence": False},
            )
        elif kind == "rank":
            plot = azp.plot_rank(
                posterior, var_names=list(PARAMETER_NAMES), coords=coords, backend="matplotlib"
            )
        else:
            plot = azp.plot_trace(
                posterior, var_names=list(PARAMETER_NAMES), coords=coords, backend="matplotlib"
            )
    fig = plot.get_viz("figure")
    fig.set_size_inches(*FIGSIZE[kind])
    fig.suptitle(f"{name}: {kind} plot", fontsize=10)
    return fig


def _cell(value, sd, lo, hi, true) -> str:
    if not np.isfinite(value):
        return ""
    parts = [f"<b>{value:.4f}</b>"]
    if np.isfinite(sd):
        parts.append(f"± {sd:.2g}")
    if np.isfinite(lo) and np.isfinite(hi):
        parts.append(f'<span class="ci">[{lo:.4f}, {hi:.4f}]</span>')
    if true is not None:
        inside = not (np.isfinite(lo) and np.isfinite(hi)) or lo <= true <= hi
        css = "true" if inside else "true miss"
        parts.append(f'<span class="{css}">true {true:.4f}</span>')
    return "<br>".join(parts)


def _badge(status: str) -> str:
    colour = STATUS_COLOUR.get(status, "#555")
    return f'<span class="badge" style="background:{colour}">{html.escape(status)}</span>'


def _table_one(result: FitResult, truth) -> str:
    problem = result.problem
    summary = result.summary()
    names = problem.constraints
    est = _estimates(summary, "mean", names)
    sd = _estimates(summary, "sd", names)
    lo = _estimates(summary, "q05", names)
    hi = _estimates(summary, "q95", names)
    status = result.flags.set_index("constraint")["status"]
    head = "".join(f"<th>{p}</th>" for p in PARAMETER_NAMES)
    rows = []
    for m, name in enumerate(names):
        true = [None] * 5 if truth is None else truth.loc[name].to_numpy()
        cells = "".join(
            f"<td>{_cell(est[m, k], sd[m, k], lo[m, k], hi[m, k], true[k])}</td>" for k in range(5)
        )
        states = ", ".join(problem.states_of(m))
        n = len(problem.data_set(m))
        rows.append(
            f'<tr><td><a href="#c-{html.escape(name)}">{html.escape(name)}</a></td>'
            f"<td>{_badge(status.get(name, ''))}</td>{cells}"
            f"<td>{html.escape(states)}<br><span class='ci'>{n} samples</span></td></tr>"
        )
    return (
        "<table class='t1'><thead><tr><th>constraint</th><th>status</th>"
        f"{head}<th>states in data set</th></tr></thead><tbody>{''.join(rows)}</tbody></table>"
    )


def _flags_section(flags: pd.DataFrame) -> str:
    items = []
    for _, row in flags.iterrows():
        reasons = "".join(f"<li>{html.escape(r)}</li>" for r in str(row.reasons).split("; ") if r)
        advice = (
            f"<p class='advice'><b>What to demonstrate:</b> {html.escape(str(row.advice))}</p>"
            if row.advice
            else ""
        )
        items.append(
            f"<div class='flag'><h3>{html.escape(row.constraint)} {_badge(row.status)}</h3>"
            f"<ul>{reasons}</ul>{advice}</div>"
        )
    return "".join(items)


def report_html(result: FitResult, truth: pd.DataFrame | None = None) -> str:
    """The report page of a fit.

    Parameters
    ----------
    result : FitResult
        A fit (with its flags), or a results folder read by
        :func:`cspace_bayes.store.load_results`.
    truth : pandas.DataFrame, optional
        True ``b..f`` indexed by constraint (:func:`load_truth`), shown beside the
        estimates.

    Returns
    -------
    str
        A complete HTML document with no external resources.
    """
    from cspace_bayes.denoise import posterior_draws
    from cspace_bayes.sample_results import set_aside_samples

    problem = result.problem
    names = problem.constraints
    flags = result.flags.set_index("constraint")
    method = result.method
    est = result.params
    draws = None
    if result.posterior is not None:
        post_names, all_draws = posterior_draws(result.posterior, BAND_DRAWS)
        draws = all_draws[:, [post_names.index(n) for n in names]]

    set_aside = None
    if result.samples is not None and result.samples.p_outlier.notna().any():
        set_aside = set_aside_samples(problem.demos, result.samples)  # matched by demo and t
    figures = []
    for m, name in enumerate(names):
        status = flags.loc[name, "status"]
        band = None if draws is None else draws[:, m]
        true = None if truth is None else truth.loc[name].to_numpy()
        suspect = None if set_aside is None else set_aside[problem.data_set(m)]
        parts = [_png(residual_figure(problem, m, est[m], band, true, suspect))]
        if result.posterior is not None and status == "needs_more_demonstration":
            parts.append(_png(_arviz_figure("pair", result.posterior, name)))
        if result.posterior is not None and status == "not_converged":
            if result.posterior["posterior"].sizes["chain"] >= 2:
                parts.append(_png(_arviz_figure("rank", result.posterior, name)))
                parts.append(_png(_arviz_figure("trace", result.posterior, name)))
            else:
                parts.append(ONE_CHAIN_NOTE)
        figures.append(
            f"<section id='c-{html.escape(name)}'><h3>{html.escape(name)} {_badge(status)}</h3>"
            + "".join(parts)
            + "</section>"
        )

    counts = flags["status"].value_counts()
    overview = ", ".join(
        f"{counts.get(s, 0)} {s}" for s in STATUS_COLOUR if counts.get(s, 0) or s != "unchecked"
    )
    run = ""
    if result.posterior is not None:
        attrs = dict(result.posterior["posterior"].attrs)
        run = ", ".join(f"{k} {attrs[k]}" for k in ("sharing", "approximation") if k in attrs)
        if "sample_stats" in result.posterior.children:
            stats = result.posterior["sample_stats"]
            if "diverging" in stats:
                run += f"; {int(stats['diverging'].sum())} divergent transitions"
            if "loose_diverging" in stats:
                run += (
                    f" and {int(stats['loose_diverging'].sum())} in the block of "
                    f"{attrs.get('loose_features', '')}"
                )
    truth_note = (
        "True values from the truth file are shown under each estimate, in red when "
        "outside the 90 % interval."
        if truth is not None
        else "No truth file was given (cspace-bayes report --truth FILE adds one)."
    )
    task = problem.task
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
{GENERATOR_TAG}
<title>cspace_bayes report: {html.escape(task.name)}</title>
<style>{_CSS}</style></head><body>
<h1>C-space estimates: {html.escape(task.name)}</h1>
<p class="meta">method {html.escape(method)}{"; " + html.escape(run) if run else ""};
{len(problem.q)} samples in {len(set(problem.demos.demo))} demonstrations;
tolerances {task.tolerance_length * 1e3:g} mm and
{task.tolerance_angle / task.angle_factor:g} {_display(task, "theta")[0]};
written {when}.</p>
<p class="note">Units on this page: lengths in mm and angles in the task file's unit
({html.escape(task.angle_unit)}) in the flags, the advice and the figures; the table of
estimates in metres, as the paper's Table 1 (e and f have no unit).</p>
<p class="overview"><b>{len(names)} constraints:</b> {html.escape(overview)}.</p>
<h2>Estimates (in the form of the paper's Table 1)</h2>
<p class="note">Lengths in metres. Each cell: estimate, ± standard deviation (two
significant digits), 90 % interval.
{truth_note}</p>
{_table_one(result, truth)}
<h2>Flags and what to demonstrate next</h2>
{_flags_section(result.flags)}
<h2>Contact states over time</h2>
{_png(timeline_figure(problem))}
<h2>The fitted geometry</h2>
{_geometry_section(result)}
<h2>How well each state's data are explained</h2>
{_state_fit_section(result)}
<h2>Each constraint's data on its surface</h2>
<p class="note">Residual φ of every sample of the constraint's data set at the estimate
(dots), against each configuration variable; the demonstrated range is shaded blue.
The orange band is the posterior's 90 % band of the surface's offset along a sweep of that
variable (other variables at the data sample nearest the data's mean): narrow where the
demonstrations pin the surface, widening where they do not. With a truth file, the dashed
red line is the true surface's offset. Constraints that need more
demonstration also show a pair plot of (b, c, d); those that did not converge show rank
and trace plots.</p>
{"".join(figures)}
</body></html>
"""


def write_report(result: FitResult, out, truth=None, *, force=False, inputs=()) -> Path:
    """Write :func:`report_html` to ``out`` atomically; returns the path.

    ``out`` must be new or a report of ours (:func:`is_report_file`); ``force``
    overwrites another file. It is never one of ``inputs``, nor a folder.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import cspace_bayes as cb
    >>> from cspace_bayes.simulate import example_problem
    >>> result = cb.fit(example_problem(), "tls")
    >>> page = cb.write_report(result, pathlib.Path(tempfile.mkdtemp()) / "r.html")
    >>> page.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    True
    """
    check_file_out(out, ours=is_report_file, force=force, inputs=inputs)
    page = report_html(result, truth)
    return write_file_atomically(out, lambda tmp: Path(tmp).write_text(page, encoding="utf-8"))


_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em; color: #222; max-width: 1400px; }
h1 { font-size: 1.5em; } h2 { margin-top: 1.6em; border-bottom: 1px solid #ccc; }
.meta, .note { color: #555; font-size: 0.9em; }
table.t1 { border-collapse: collapse; font-size: 0.82em; }
table.t1 th, table.t1 td { border: 1px solid #ccc; padding: 4px 6px; vertical-align: top; }
table.t1 th { background: #f2f2f2; }
.ci { color: #666; } .true { color: #1a5fb4; } .miss { color: #c62828; font-weight: bold; }
.badge { white-space: nowrap; color: white; border-radius: 3px; padding: 1px 6px;
  font-size: 0.8em; }
.flag { margin-bottom: 0.8em; } .flag h3 { margin-bottom: 0.2em; font-size: 1em; }
.flag ul { margin: 0.2em 0; font-size: 0.9em; }
.advice { background: #fff4e5; padding: 4px 8px; font-size: 0.9em; }
section img { max-width: 100%; display: block; margin: 0.4em 0; }
"""
