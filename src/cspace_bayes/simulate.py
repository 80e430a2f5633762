r"""A simulated planar spindle insertion in the spirit of the paper.

Frames and models are those of :mod:`cspace_bayes.models`.

The scene (metres; see ``docs/simulator.md`` for a figure):

* the **spindle body** is a bar along its own x axis from the rear end (x = 0)
  to the front (x = 0.50), half-thickness 0.011; its vertices are ``b`` (rear,
  underside), ``j`` and ``h`` (underside, x = 0.44 and 0.50); its top side is the
  edge ``g``;
* the **spindle head** continues the bar to x = 0.586 at δ = 0 and slides back
  by δ when compressed; its vertices are ``c`` (top) and ``d`` (underside) of
  its end face, which is the edge ``e``;
* the **left support** has a floor ``10`` (z = 0.20), a back wall ``8``
  (y = −0.12) and a lip vertex ``5`` at (0.05, 0.245);
* the **right support** has a top ``3`` (z = 0.30) with its corner vertex ``1``
  at (0.50, 0.30), a face ``14`` (y = 0.50), a guide ramp ``13`` above its
  recess mouth, and a recess with floor ``16`` (z = 0.21) and back wall ``15``
  (y = 0.60).

Edges are infinite lines and only the features in contact are modelled, as in
the paper's regression models: the simulator guarantees that every true
configuration lies on the C-surfaces of its state (to 1e-9), and that each
contact is approached from the side where φ > 0, not that features out of
contact never interpenetrate.

Each demonstration is a sequence of states; in each, a smooth desired motion
(waypoints plus a demonstrator's wiggle) is carried onto the state's C-surfaces
by :func:`cspace_bayes.projection.project`; the last 0.2 s before a contact is
made approach the new C-surface from φ = +6 mm down to φ ≈ 0. Measurements add
Polhemus-like Gaussian noise: 0.76 mm on y, z and δ, 0.15° on θ.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from cspace_bayes.models import COORDINATE_NAMES, MODELS, PARAMETER_NAMES
from cspace_bayes.projection import PROJECTION_ITERATIONS, project
from cspace_bayes.surfaces import MAX_SLOTS, slot_residual
from cspace_bayes.task import Constraint, Feature, Task

__all__ = [
    "SCENES",
    "SPINDLE_SCENE",
    "Scene",
    "Segment",
    "SimulatedTask",
    "TruePaths",
    "example_problem",
    "floor_wall_task",
    "measure",
    "scene_task",
    "simulate",
    "simulate_floor_wall",
    "simulate_spindle",
    "true_paths",
    "truth_with_kcr",
]

RATE_HZ = 120.0
NOISE_SD = (0.00076, 0.00076, math.radians(0.15), 0.00076)

#: Height (m of φ) from which a contact is approached, and over how many samples (0.2 s).
APPROACH_HEIGHT = 0.006
APPROACH_SAMPLES = 24

#: Metric of the simulator's projection: δ (spring compression) moves about 30× less than
#: y, z, θ, so a desired compression is kept where the surfaces allow.
_METRIC = np.diag([1.0, 1.0, 1.0, 0.001])


def _unit(angle_deg):
    a = math.radians(angle_deg)
    return (math.cos(a), math.sin(a))


class Scene(NamedTuple):
    """Features and constraints of a simulated task.

    ``vertices`` maps a vertex name to ``(c, d)`` in its part's frame, ``edges``
    an edge name to ``(b, e, f)`` with the outward unit normal; ``constraints``
    maps a constraint name to ``(model, vertex, edge)``; ``states`` maps labels
    to constraint names.
    """

    vertices: dict
    edges: dict
    constraints: dict
    states: dict

    def params(self, name: str) -> np.ndarray:
        """True ``(b, c, d, e, f)`` of constraint ``name``."""
        _, vertex, edge = self.constraints[name]
        b, e, f = self.edges[edge]
        c, d = self.vertices[vertex]
        return np.array([b, c, d, e, f], dtype=np.float64)


def _edge_through(point, normal):
    return (normal[0] * point[0] + normal[1] * point[1], normal[0], normal[1])


SPINDLE_SCENE = Scene(
    vertices={
        "b": (0.0, -0.011),
        "j": (0.44, -0.011),
        "h": (0.50, -0.011),
        "c": (0.586, 0.011),
        "d": (0.586, -0.011),
        "5": (0.05, 0.245),
        "1": (0.50, 0.30),
    },
    edges={
        "g": (0.011, 0.0, 1.0),
        "e": (0.586, 1.0, 0.0),
        "10": (0.20, 0.0, 1.0),
        "8": (-0.12, 1.0, 0.0),
        "3": (0.30, 0.0, 1.0),
        "13": _edge_through((0.52, 0.26), _unit(-120.0)),
        "14": (-0.50, -1.0, 0.0),
        "16": (0.21, 0.0, 1.0),
        "15": (-0.60, -1.0, 0.0),
    },
    constraints={
        "h-3": ("body_vertex_edge", "h", "3"),
        "j-3": ("body_vertex_edge", "j", "3"),
        "b-10": ("body_vertex_edge", "b", "10"),
        "b-8": ("body_vertex_edge", "b", "8"),
        "g-5": ("body_edge_vertex", "5", "g"),
        "c-13": ("head_vertex_edge", "c", "13"),
        "d-14": ("head_vertex_edge", "d", "14"),
        "d-16": ("head_vertex_edge", "d", "16"),
        "c-15": ("head_vertex_edge", "c", "15"),
        "e-1": ("head_edge_vertex", "1", "e"),
    },
    states={
        "2": (),
        "21": ("h-3",),
        "27": ("b-10", "h-3"),
        "24": ("h-3", "b-8"),
        "8": ("b-10",),
        "29": ("b-10", "g-5"),
        "66": ("j-3",),
        "61": ("b-10", "j-3"),
        "20": ("c-13",),
        "33": ("d-14",),
        "76": ("b-10", "d-14"),
        "4": ("e-1",),
        "74": ("b-10", "e-1"),
        "55": ("d-16",),
        "54": ("b-10", "d-16"),
        "47": ("d-16", "c-15"),
        "1": ("b-10", "d-16", "c-15"),
    },
)


class Segment(NamedTuple):
    """A stretch of one demonstration in one state.

    ``to`` is the desired configuration at its end, ``(y, z, θ in degrees, δ)``;
    ``None`` in a place keeps that coordinate's start value. ``wiggle`` is the
    amplitude of the demonstrator's sideways motion per coordinate (same units),
    ``cycles`` how many times it swings. ``hold_theta`` keeps θ where the desired
    motion puts it as the path is carried onto the state's C-surfaces (a demonstrator who
    slides the part without turning it).
    """

    state: str
    seconds: float
    to: tuple
    wiggle: tuple = (0.0, 0.0, 0.0, 0.0)
    cycles: float = 1.0
    hold_theta: bool = False  # carried onto the surfaces by moving y, z (and δ), not θ


_START = (0.10, 0.40, 5.0, 0.0)

# The final insertion, shared by most demonstrations: head onto the recess floor with the
# rear lifted (55), against the back wall (47, confined near θ = 0 by the geometry), rear
# down: fully assembled (1), where only the head's compression δ still moves.
_INSERT = [
    Segment("2", 0.5, (0.01, 0.29, -6.0, 0.0)),
    Segment("55", 1.2, (0.01, None, -2.0, 0.004), (0.0, 0.0, -12.0, 0.0), 0.5),
    Segment("47", 0.8, (None, None, 0.5, 0.006), (0.0, 0.0, 0.8, 0.002)),
    Segment("1", 1.0, (None, None, None, 0.009), (0.0, 0.0, 0.0, 0.002), 1.5),
]

# The six demonstrations, with the coverage patterns of the paper's Table 1:
# b-10 and h-3 visited widely in every demonstration (h-3 rocked on the support's top
# with the rear lifted, θ down to −28°; b-10 with the nose lifted, θ up to 45°: a body
# vertex on a horizontal edge separates b from d only through the spread of cos θ);
# j-3 made in passing (D5);
# c-15 confined by the geometry to θ within a few degrees of 0; c-13 crossed in a
# straight line at constant θ (D1); e-1 a wide noisy path (D4, θ 10°–40°, δ 0–12 mm).
DEMONSTRATIONS = {
    "D1": [
        Segment("2", 0.6, (0.10, 0.26, 5.0, 0.0)),
        Segment("21", 1.5, (0.06, 0.52, -25.0, 0.0), (0.01, 0.0, 0.0, 0.0)),
        Segment("21", 1.5, (0.06, 0.26, 7.0, 0.0)),
        Segment("27", 0.8, (0.04, None, None, 0.0), (0.01, 0.0, 0.0, 0.0)),
        Segment("8", 1.2, (0.02, None, 20.0, 0.0), (0.0, 0.0, 16.0, 0.0)),
        Segment("2", 0.5, (-0.09, 0.28, 0.0, 0.0)),
        Segment("20", 1.0, (-0.04, 0.246, 0.0, 0.0)),
        Segment("2", 0.4, (0.0, 0.29, -6.0, 0.0)),
        Segment("55", 1.2, (0.01, None, -1.0, 0.004), (0.0, 0.0, -12.0, 0.0), 0.5),
        Segment("54", 0.8, (0.015, None, None, 0.006), (0.0, 0.0, 0.0, 0.002)),
        Segment("1", 1.0, (None, None, None, 0.010), (0.0, 0.0, 0.0, 0.002), 1.5),
    ],
    "D2": [
        Segment("2", 0.5, (0.02, 0.27, 3.0, 0.0)),
        Segment("21", 1.5, (-0.05, 0.53, -26.0, 0.0), (0.01, 0.0, 0.0, 0.0)),
        Segment("21", 1.2, (-0.05, 0.26, 5.0, 0.0)),
        Segment("24", 1.0, (None, None, 8.0, 0.0), (0.0, 0.0, 3.0, 0.0), 1.5),
        Segment("21", 0.6, (0.04, 0.26, 10.0, 0.0)),
        Segment("27", 0.8, (0.06, None, None, 0.0), (0.01, 0.0, 0.0, 0.0)),
        Segment("8", 1.2, (0.0, None, 20.0, 0.0), (0.0, 0.0, 12.0, 0.0)),
        Segment("29", 1.0, (0.0, None, 28.0, 0.0), (0.0, 0.0, 2.0, 0.0), 1.5),
        Segment("8", 0.6, (0.02, None, 8.0, 0.0)),
        *_INSERT,
    ],
    "D3": [
        Segment("2", 0.5, (0.10, 0.27, 0.0, 0.0)),
        Segment("21", 1.5, (0.05, 0.55, -28.0, 0.0), (0.01, 0.0, 0.0, 0.0)),
        Segment("21", 1.5, (0.05, 0.26, 6.0, 0.0)),
        Segment("27", 0.8, (0.07, None, None, 0.0), (0.01, 0.0, 0.0, 0.0)),
        Segment("8", 1.5, (0.02, None, 3.0, 0.0), (0.0, 0.0, 36.0, 0.0), 0.5),
        Segment("54", 1.0, (0.015, None, None, 0.004), (0.0, 0.0, 0.0, 0.002)),
        Segment("1", 1.0, (None, None, None, 0.011), (0.0, 0.0, 0.0, 0.002), 1.5),
    ],
    "D4": [
        Segment("2", 0.5, (0.08, 0.27, 0.0, 0.0)),
        Segment("21", 1.0, (0.06, 0.26, 8.0, 0.0), (0.01, 0.0, 4.0, 0.0)),
        Segment("27", 0.6, (0.05, None, None, 0.0)),
        Segment("8", 1.5, (-0.05, None, 6.0, 0.0), (0.0, 0.0, 36.0, 0.0), 0.5),
        Segment("76", 0.8, (None, None, 10.0, 0.0), (0.0, 0.0, 2.0, 0.0)),
        Segment("33", 0.6, (None, 0.26, 6.0, 0.0), (0.0, 0.01, 2.0, 0.0)),
        Segment("2", 0.4, (-0.10, 0.20, 20.0, 0.0)),
        Segment("4", 2.0, (-0.09, 0.17, 30.0, 0.008), (0.02, 0.02, 10.0, 0.004), 2.5),
        Segment("74", 1.2, (-0.08, None, 25.0, 0.005), (0.0, 0.0, 6.0, 0.004), 1.5),
        *_INSERT,
    ],
    "D5": [
        Segment("2", 0.6, (0.12, 0.26, 11.0, 0.0)),
        Segment("66", 0.35, (0.12, 0.22, 12.5, 0.0)),
        Segment("61", 0.3, (0.11, None, None, 0.0)),
        Segment("8", 1.2, (0.04, None, 16.0, 0.0), (0.0, 0.0, 16.0, 0.0)),
        *_INSERT,
    ],
    "D6": [
        Segment("2", 0.5, (0.09, 0.27, 3.0, 0.0)),
        Segment("21", 1.5, (0.06, 0.50, -22.0, 0.0), (0.01, 0.0, 0.0, 0.0)),
        Segment("21", 1.5, (0.06, 0.26, 9.0, 0.0)),
        Segment("27", 0.8, (0.04, None, None, 0.0), (0.01, 0.0, 0.0, 0.0)),
        Segment("8", 1.2, (0.0, None, 20.0, 0.0), (0.0, 0.0, 12.0, 0.0)),
        Segment("29", 1.0, (0.005, None, 24.0, 0.0), (0.0, 0.0, 3.0, 0.0), 1.5),
        Segment("8", 0.6, (0.02, None, 8.0, 0.0)),
        *_INSERT,
    ],
}


class SimulatedTask(NamedTuple):
    """A simulated demonstration set with its ground truth.

    Attributes
    ----------
    task : Task
    demonstrations : pandas.DataFrame
        Measured samples, the columns of a demonstrations file (angles in radians).
    truth : pandas.DataFrame
        One row per constraint: ``constraint, b, c, d, e, f``.
    true_q : numpy.ndarray, shape (n, 4)
        The noise-free configurations, in the row order of ``demonstrations``.
    """

    task: Task
    demonstrations: pd.DataFrame
    truth: pd.DataFrame
    true_q: np.ndarray


def scene_task(
    scene: Scene, name: str, source: str | None = None, length_scale: float | None = None
) -> Task:
    """The task file content of a scene: Polhemus-like noise, 2 mm and 1° tolerances.

    ``source`` (what error messages name) defaults to ``<simulated NAME>``.
    """
    constraints = {}
    for constraint, (model_name, vertex, edge) in scene.constraints.items():
        model = MODELS[model_name]
        constraints[constraint] = Constraint(
            constraint,
            model,
            Feature(model.vertex_part, "vertex", vertex),
            Feature(model.edge_part, "edge", edge),
        )
    extra = {} if length_scale is None else {"length_scale": length_scale}
    return Task(
        name=name,
        angle_unit="rad",
        noise_sd=np.array(NOISE_SD),
        tolerance_length=0.002,
        tolerance_angle=math.radians(1.0),
        constraints=constraints,
        states={k: tuple(v) for k, v in scene.states.items()},
        source=f"<simulated {name}>" if source is None else source,
        **extra,
    )


def spindle_task(scene: Scene = SPINDLE_SCENE) -> Task:
    """The task file content of the spindle scene (:func:`scene_task`)."""
    return scene_task(scene, "spindle-insertion", "<simulated spindle>")


_PHIS = tuple(model.phi for model in MODELS.values())
_MODEL_INDEX = {name: k for k, name in enumerate(MODELS)}


#: Steps of the projection for padded paths (the catalogue's), whose scenes are checked
#: to 1e-9 and drawn again where a step count falls short.
_PADDED_ITERATIONS = 12

#: The row counts that padded paths are rounded up to (longer ones go in chunks of the
#: last): few shapes, so few compilations, and at most twice the rows projected.
_PADDED_ROWS = (32, 64, 128, 256, 512, 1024, 2048)

#: The projection's metric where a segment holds θ: θ moves 10⁴ times less than y and z.
_HOLD_THETA_METRIC = np.diag([1.0, 1.0, 1e-4, 0.001])


@functools.cache
def _slot_projector(iterations: int = PROJECTION_ITERATIONS):
    """A compiled ``(metric, q_desired, params, model_index, mask, targets) -> q``: each
    row carried onto ``{φ_k = target_k}`` (padded slots) in the diagonal metric
    ``metric`` (4,), in ``iterations`` steps; one compilation per row count, whatever
    the metric."""

    def one(metric, q, p, k, m, target):
        def residual(x):
            return slot_residual(_PHIS, x, p, k, m) - target * m

        x, _ = project(residual, q, jnp.diag(metric), m, iterations)
        return x

    return jax.jit(jax.vmap(one, (None, 0, 0, 0, 0, 0)))


def _project_segment(
    scene, names, q_desired, targets, *, hold_theta=False, pad=False, delta_weight=None
):
    """Project a segment's desired path onto the named C-surfaces at the given φ targets.

    ``pad`` rounds the number of rows up to one of :data:`_PADDED_ROWS` (repeating the
    last), or to a multiple of the largest, so that paths of many lengths share a few
    compiled projections, and no path is padded to more than twice its rows (each row
    is projected on its own: padding changes no row).
    ``delta_weight`` replaces the metric's weight of δ (0.001: how readily the projection
    moves δ; 0 holds δ where the other coordinates can meet the surfaces).
    """
    n = len(q_desired)
    if not names:
        return np.array(q_desired)
    # One slot for one constraint (most segments: four times less work per row), else all.
    slots = 1 if len(names) == 1 else MAX_SLOTS
    params = np.zeros((slots, 5))
    model_index = np.zeros(slots, dtype=np.int32)
    mask = np.zeros(slots)
    for k, name in enumerate(names):
        params[k] = scene.params(name)
        model_index[k] = _MODEL_INDEX[scene.constraints[name][0]]
        mask[k] = 1.0
    padded = np.zeros((n, slots))
    padded[:, : len(names)] = targets
    rows = n
    if pad:
        rows = next((r for r in _PADDED_ROWS if n <= r), None)
        rows = rows or -(-n // _PADDED_ROWS[-1]) * _PADDED_ROWS[-1]
        q_desired = np.concatenate([q_desired, np.repeat(q_desired[-1:], rows - n, axis=0)])
        padded = np.concatenate([padded, np.repeat(padded[-1:], rows - n, axis=0)])
    metric = np.diag(_HOLD_THETA_METRIC if hold_theta else _METRIC).copy()
    if delta_weight is not None:
        metric[3] = delta_weight
    # Padded (the catalogue's) paths take fewer steps; their scenes check the result.
    projector = _slot_projector(_PADDED_ITERATIONS if pad else PROJECTION_ITERATIONS)
    chunk = _PADDED_ROWS[-1] if pad and rows > _PADDED_ROWS[-1] else rows
    # NumPy arrays in, one transfer each (eager jnp operations would each be dispatched).
    shared = (
        np.ascontiguousarray(np.broadcast_to(params, (chunk, slots, 5))),
        np.ascontiguousarray(np.broadcast_to(model_index, (chunk, slots))),
        np.ascontiguousarray(np.broadcast_to(mask, (chunk, slots))),
    )
    out = [
        projector(metric, q_desired[start : start + chunk], *shared, padded[start : start + chunk])
        for start in range(0, rows, chunk)
    ]
    return np.concatenate([np.array(o) for o in out])[:n]


def _uses_head(scene: Scene, name: str) -> bool:
    return MODELS[scene.constraints[name][0]].uses_head


@functools.cache
def _phi_of(model_name):
    """φ of a model over rows of configurations, compiled once per model."""
    return jax.jit(jax.vmap(MODELS[model_name].phi, (0, None)))


def _phi_along(scene, name, q):
    return np.asarray(_phi_of(scene.constraints[name][0])(jnp.asarray(q), scene.params(name)))


def _desired_path(start, segment, n):
    end = np.array(
        [
            start[k] if v is None else (math.radians(v) if k == 2 else v)
            for k, v in enumerate(segment.to)
        ]
    )
    s = np.arange(1, n + 1) / n
    ramp = 0.5 - 0.5 * np.cos(np.pi * s)  # smooth start and stop
    wiggle = np.array(segment.wiggle, dtype=np.float64)
    wiggle[2] = math.radians(wiggle[2])
    swing = np.sin(2 * np.pi * segment.cycles * s)[:, None] * wiggle
    path = start + ramp[:, None] * (end - start) + swing
    path[:, 3] = np.maximum(path[:, 3], 0.0)  # the head compresses, never stretches
    return path


def _true_path(
    scene: Scene, segments, start=None, pad=False, delta_weight=None
) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free configurations and state labels of one demonstration from ``start``
    (``(y, z, θ in radians, δ)``; the spindle's start if not given); ``pad`` and
    ``delta_weight`` as :func:`_project_segment`'s. Where ``delta_weight`` is given, an
    approach made with no head contact holds δ (the head cannot compress before it
    touches)."""
    if start is None:
        start = (*_START[:2], math.radians(_START[2]), _START[3])
    q = np.array(start, dtype=np.float64)
    paths, labels = [], []
    for k, segment in enumerate(segments):
        n = round(segment.seconds * RATE_HZ)
        names = scene.states[segment.state]
        desired = _desired_path(q, segment, n)
        options = {"hold_theta": segment.hold_theta, "pad": pad, "delta_weight": delta_weight}
        path = _project_segment(scene, names, desired, np.zeros((n, len(names))), **options)
        following = scene.states[segments[k + 1].state] if k + 1 < len(segments) else names
        new = [c for c in following if c not in names]
        if new:  # approach the next contact from φ > 0 over the last samples
            m = min(APPROACH_SAMPLES, n)
            height = APPROACH_HEIGHT * np.arange(m, 0, -1) / m
            blend = (np.arange(1, m + 1) / m)[:, None]  # from the free path to the approach
            now = np.column_stack([_phi_along(scene, c, path[-m:]) for c in new])
            now = np.maximum(now, height[:, None])  # never from inside the new surface
            targets = np.column_stack(
                [np.zeros((m, len(names))), (1 - blend) * now + blend * height[:, None]]
            )
            if delta_weight is not None and not any(_uses_head(scene, c) for c in names):
                # The head is not yet in contact, so its compression stays as it is.
                options["delta_weight"] = 0.0
            path[-m:] = _project_segment(scene, [*names, *new], path[-m:], targets, **options)
        paths.append(path)
        labels += [segment.state] * n
        q = path[-1]
    return np.concatenate(paths), np.array(labels)


class TruePaths(NamedTuple):
    """Noise-free demonstrations: the part of a simulation that does not depend on the seed."""

    frame: pd.DataFrame  # demo, t, state
    q: np.ndarray  # (n, 4)


def true_paths(
    scene: Scene = SPINDLE_SCENE,
    demonstrations=None,
    *,
    starts=None,
    pad: bool = False,
    delta_weight: float | None = None,
) -> TruePaths:
    """The noise-free configurations and states of every demonstration (a few seconds).

    ``starts`` maps a demonstration to its first configuration ``(y, z, θ in radians,
    δ)`` (the spindle's start where absent); ``pad`` shares compiled projections between
    segments of different lengths (the catalogue's many scenes); ``delta_weight``
    replaces how readily the projection moves δ (the spindle's 0.001).
    """
    demonstrations = DEMONSTRATIONS if demonstrations is None else demonstrations
    starts = {} if starts is None else starts
    frames, qs = [], []
    for demo, segments in demonstrations.items():
        q, labels = _true_path(scene, segments, starts.get(demo), pad, delta_weight)
        frames.append(
            pd.DataFrame({"demo": demo, "t": np.arange(len(q)) / RATE_HZ, "state": labels})
        )
        qs.append(q)
    return TruePaths(pd.concat(frames, ignore_index=True), np.concatenate(qs))


def measure(paths: TruePaths, seed: int, scene: Scene = SPINDLE_SCENE) -> SimulatedTask:
    """Add Polhemus-like measurement noise (seeded) to noise-free paths."""
    rng = np.random.default_rng(seed)
    measured = paths.q + rng.normal(size=paths.q.shape) * np.array(NOISE_SD)
    demonstrations = paths.frame.copy()
    for k, column in enumerate(COORDINATE_NAMES):
        demonstrations[column] = measured[:, k]
    truth = pd.DataFrame(
        [scene.params(name) for name in scene.constraints], columns=list(PARAMETER_NAMES)
    )
    truth.insert(0, "constraint", list(scene.constraints))
    return SimulatedTask(spindle_task(scene), demonstrations, truth, paths.q)


SCENES = ("spindle", "floor-wall")
"""The scenes :func:`simulate` knows."""

#: The floor-wall scene: a body vertex b at (0.1, -0.011) on a floor at height 0.2 (edge
#: 10), then the same vertex against a wall at y = -0.12 (edge 8).
FLOOR_WALL_SCENE = Scene(
    vertices={"b": (0.1, -0.011)},
    edges={"10": (0.2, 0.0, 1.0), "8": (-0.12, 1.0, 0.0)},
    constraints={"b-10": ("body_vertex_edge", "b", "10"), "b-8": ("body_vertex_edge", "b", "8")},
    states={"2": [], "8": ["b-10"], "9": ["b-8"], "28": ["b-10", "b-8"]},
)
#: Its constraints' true (b, c, d, e, f).
FLOOR_WALL_TRUTH = {
    name: tuple(FLOOR_WALL_SCENE.params(name)) for name in FLOOR_WALL_SCENE.constraints
}


def floor_wall_task(length_scale: float = 1.0) -> Task:
    """The task of the floor-wall scene: one body vertex ``b`` on edges ``10`` and ``8``."""
    return scene_task(FLOOR_WALL_SCENE, "floor-wall", length_scale=length_scale)


def simulate_floor_wall(seed: int = 0, n: int = 150, noise: bool = True) -> SimulatedTask:
    """A small scene for examples and tests: the vertex slides on the floor, then on the
    wall, each after 12 approach samples from free space, with θ swept over −20°…35°
    (every parameter is determined). ``n`` samples per contact; ``noise`` off gives the
    true configurations as the measurements."""
    rng = np.random.default_rng(seed)
    model = MODELS["body_vertex_edge"]
    theta = np.radians(np.linspace(-20, 35, n)) + 0.02 * np.sin(np.arange(n) / 7)

    def solve(params, q, coordinate):  # φ is affine in y and z: one Newton step is exact
        params = jnp.asarray(params)
        phi = jax.vmap(model.phi, (0, None))(q, params)
        slope = jax.vmap(jax.grad(model.phi), (0, None))(q, params)[:, coordinate]
        q = q.copy()
        q[:, coordinate] -= np.asarray(phi / slope)
        return q

    floor, wall = FLOOR_WALL_TRUTH["b-10"], FLOOR_WALL_TRUTH["b-8"]
    zeros = np.zeros(n)
    on_floor = solve(floor, np.column_stack([np.linspace(0, 0.1, n), zeros, theta, zeros]), 1)
    on_wall = solve(wall, np.column_stack([zeros, np.linspace(0.3, 0.4, n), theta, zeros]), 0)
    approach_floor = on_floor[:12] + np.array([0, 0.004, 0, 0])  # above the floor: φ > 0
    approach_wall = on_wall[:12] + np.array([0.004, 0, 0, 0])
    true_q = np.r_[approach_floor, on_floor, approach_wall, on_wall]
    states = ["2"] * 12 + ["8"] * n + ["2"] * 12 + ["9"] * n
    q = true_q + rng.normal(size=true_q.shape) * np.array(NOISE_SD) if noise else true_q.copy()
    frame = pd.DataFrame({"demo": "D1", "t": np.arange(len(q)) / RATE_HZ, "state": states})
    for k, c in enumerate(COORDINATE_NAMES):
        frame[c] = q[:, k]
    truth = pd.DataFrame(
        [(name, *params) for name, params in FLOOR_WALL_TRUTH.items()],
        columns=["constraint", "b", "c", "d", "e", "f"],
    )
    return SimulatedTask(floor_wall_task(), frame, truth, true_q)


def simulate(scene: str = "spindle", *, seed: int = 0) -> SimulatedTask:
    """Simulate a named scene: its task, noisy demonstrations and ground truth.

    Parameters
    ----------
    scene : {"spindle", "floor-wall"}
        ``"spindle"`` is the paper's spindle insertion (:func:`simulate_spindle`);
        ``"floor-wall"`` a small scene of two constraints (:func:`simulate_floor_wall`).
        The catalogue's random scenes are
        :func:`cspace_bayes.catalogue.simulate_random`'s.
    seed : int
        Seed of the measurement noise.

    Returns
    -------
    SimulatedTask
        ``.task``, ``.demonstrations`` (a DataFrame of the data file's columns) and
        ``.truth`` (``constraint, b, c, d, e, f``).

    Examples
    --------
    >>> sim = simulate("floor-wall", seed=0)  # "spindle" takes about 10 s
    >>> sorted(sim.task.constraints), len(sim.demonstrations)
    (['b-10', 'b-8'], 324)
    >>> sim.truth.set_index("constraint").loc["b-8", ["b", "e", "f"]].tolist()
    [-0.12, 1.0, 0.0]
    """
    if scene not in SCENES:
        from cspace_bayes.errors import InputError

        raise InputError(f"scene {scene!r} is unknown; use one of {', '.join(SCENES)}")
    if scene == "floor-wall":
        return simulate_floor_wall(seed=seed)
    return simulate_spindle(seed=seed)


def simulate_spindle(seed: int = 0, scene: Scene = SPINDLE_SCENE, demonstrations=None):
    """Simulate the six spindle-insertion demonstrations with measurement noise.

    Parameters
    ----------
    seed : int
        Seed of the measurement noise (the true paths do not depend on it).
    scene : Scene
    demonstrations : dict of str to list of Segment, optional
        Defaults to the six built-in demonstrations.

    Returns
    -------
    SimulatedTask
    """
    return measure(true_paths(scene, demonstrations), seed, scene)


def truth_with_kcr(sim: SimulatedTask) -> pd.DataFrame:
    """``sim.truth`` with the KCR sds at the truth: ``kcr_b, kcr_c, kcr_d, kcr_angle``.

    The bound (:func:`cspace_bayes.kcr.kcr_bound`) is that of the joint model (shared
    features, every state's constraints together) at the true parameters and the true
    configurations, with the task's noise and prior length scale; ``kcr_angle`` is the
    sd of the normal angle atan2(f, e) in radians. A constraint without data gets empty
    cells.
    """
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.kcr import kcr_bound
    from cspace_bayes.posterior import initial_flat
    from cspace_bayes.problem import build_problem, make_layout, prior_length_scale

    frame = sim.demonstrations.copy()
    frame[list(COORDINATE_NAMES)] = sim.true_q
    problem = build_problem(sim.task, demonstrations_from_frame(frame, sim.task))
    names = list(problem.constraints)
    truth = sim.truth.set_index("constraint")
    layout = make_layout(problem, "joint")
    length = prior_length_scale(sim.task, layout)
    start = initial_flat(layout, truth.loc[names, list(PARAMETER_NAMES)].to_numpy(), length)
    bound = kcr_bound(layout, start, length)
    kcr = pd.DataFrame(
        {
            "kcr_b": bound.sd[:, 0],
            "kcr_c": bound.sd[:, 1],
            "kcr_d": bound.sd[:, 2],
            "kcr_angle": bound.angle_sd,
        },
        index=names,
    )
    table = sim.truth[["constraint", *PARAMETER_NAMES]].copy()
    for column in kcr:
        table[column] = table["constraint"].map(kcr[column])
    rest = [c for c in sim.truth.columns if c not in table.columns]
    return pd.concat([table, sim.truth[rest]], axis=1)


def example_problem(seed: int = 0, noise: bool = True):
    """The floor-wall scene (:func:`simulate_floor_wall`) as a fitting problem, for
    examples: two constraints sharing one vertex, 324 samples.

    Examples
    --------
    >>> problem = example_problem()
    >>> problem.constraints, len(problem.q)
    (('b-10', 'b-8'), 324)
    """
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.problem import build_problem

    sim = simulate_floor_wall(seed=seed, noise=noise)
    return build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
