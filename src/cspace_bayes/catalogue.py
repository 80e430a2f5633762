r"""The catalogue: random planar assembly scenes with ground truth, one per seed.

Each seed gives a different task in the frames and models of
:mod:`cspace_bayes.models`: a random spindle (body and head), random environment
features, 4–12 constraints over the four models with shared features, states of
0–3 constraints, 2–8 demonstrations with contact transitions, coverage patterns and
noise levels drawn at random. ``docs/calibration.md`` describes the distribution.

How a scene is built (so that every contact is consistent by construction):

1. The spindle: length :math:`L \sim U(0.2, 0.8)` m, half-thickness
   :math:`h \sim U(0.008, 0.03)` m, head length :math:`U(0.03, 0.12)` m beyond the
   body. Its vertices lie on its outline (rear corners, points along its sides, the
   head's end corners); its edges are facets of its sides, or the head's end face,
   tilted up to 25° from the outline.
2. The constraints: each names a feature of the moving part (body or head) and one
   of the environment; a feature already made is reused (shared) with probability
   0.4 (moving) or 0.3 (environment).
3. The sites: the constraints are grouped into sites of 1–3 that hold at once (3
   only where one is a head constraint, so that δ still moves). Each site has an
   anchor configuration; the environment features it is the first to use are
   placed in contact there, at random angles, after the anchor has been carried
   onto the surfaces of the features placed before. A site whose surfaces are nearly
   tangent at its anchor is drawn again.
4. The states: each site's full set of constraints, and each of its proper
   non-empty subsets with probability 0.5; ``0`` is free space.
5. The demonstrations: each site is visited by at least one demonstration, from free
   space, up a chain of its states to the full set and down again, with the site's
   coverage pattern (wide, narrow, in passing, θ held constant, confined); the
   true paths are carried onto the states' surfaces and every contact is approached
   from φ > 0 (:func:`cspace_bayes.simulate.true_paths`).

A scene whose true paths break a guarantee (a state's constraints satisfied to
1e-9, every contact approached from φ > 0, δ ≥ 0) is drawn again from the next
attempt's random numbers; every draw depends on the seed alone. Features out of
contact are not checked for interpenetration.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from itertools import combinations
from typing import NamedTuple

import jax
import numpy as np
import pandas as pd

from cspace_bayes.models import COORDINATE_NAMES, MODELS, PARAMETER_NAMES
from cspace_bayes.simulate import (
    Scene,
    Segment,
    SimulatedTask,
    TruePaths,
    _phi_along,
    scene_task,
    true_paths,
)

__all__ = [
    "COVERAGES",
    "MAX_CONSTRAINTS",
    "RandomScene",
    "random_scene",
    "scene_guarantees",
    "simulate_random",
]

#: The coverage patterns a site is demonstrated with.
COVERAGES = ("wide", "narrow", "passing", "theta_constant", "confined")
_COVERAGE_P = (0.5, 0.15, 0.1, 0.1, 0.15)

#: Most constraints a scene may have (``--constraints``); the default draws 4–12.
MAX_CONSTRAINTS = 12

#: Share of scenes with no head: only the body models, δ constant at 0.
BODY_ONLY_SHARE = 0.2

#: Sharing: the probability that a constraint reuses a feature already made.
_SHARE_MOVING, _SHARE_ENVIRONMENT = 0.4, 0.3

#: The probability that a demonstration visits a site again (each site has one at least).
_REVISIT = 0.3

#: Size of a site (constraints holding at once): probabilities of 1, 2, 3.
_SITE_SIZE_P = (0.45, 0.4, 0.15)

#: Fastest free-space motion between sites (m/s): a transit takes at least its distance
#: over this.
FREE_SPEED = 0.5

#: A site's surfaces must meet at its anchor at an angle: the whitened Jacobian's
#: smallest singular value over its largest.
_MIN_CONDITION = 0.05

#: How often a scene or a site is drawn again before the generator gives up.
_ATTEMPTS = 20

#: The guarantees: the tolerance on φ of a state's constraints.
CONTACT_TOLERANCE = 1e-9

#: The guarantees: the spindle's frame stays within this distance (m) of the origin in y
#: and z, and |θ| within 90° (a path carried far along a surface is drawn again).
WORKSPACE = 1.0

_MOVING = {"body", "head"}
_BUILT_IN = ("body_vertex_edge", "body_edge_vertex", "head_vertex_edge", "head_edge_vertex")


class RandomScene(NamedTuple):
    """A random scene: its features, demonstrations and noise.

    Attributes
    ----------
    seed : int
    scene : Scene
        Features, constraints and states (:class:`cspace_bayes.simulate.Scene`).
    demonstrations : dict of str to list of Segment
    starts : dict of str to tuple
        Each demonstration's first configuration ``(y, z, θ in radians, δ)``.
    noise_sd : numpy.ndarray, shape (4,)
        The measurement noise sd of ``(y, z, θ, δ)`` (metres, radians).
    coverage : dict of str to str
        The coverage pattern each constraint was demonstrated with (its site's).
    length : float
        The spindle body's length (m).
    paths : TruePaths
        The noise-free demonstrations (:func:`cspace_bayes.simulate.true_paths`).
    """

    seed: int
    scene: Scene
    demonstrations: dict
    starts: dict
    noise_sd: np.ndarray
    coverage: dict
    length: float
    paths: TruePaths | None = None


def _letters():
    k = 0
    while True:
        word, n = "", k
        while True:
            word = chr(ord("a") + n % 26) + word
            n = n // 26 - 1
            if n < 0:
                break
        yield word
        k += 1


def _angle(rng, lo, hi):
    return math.radians(rng.uniform(lo, hi))


def _unit(a):
    return np.array([math.cos(a), math.sin(a)])


class _Builder:
    """The state of one attempt at a scene (features, constraints, sites)."""

    def __init__(self, rng, n_constraints):
        self.rng = rng
        self.length = rng.uniform(0.2, 0.8)
        self.half = rng.uniform(0.008, 0.03)
        self.head_end = self.length + rng.uniform(0.03, 0.12)
        self.vertices, self.edges = {}, {}
        self.part = {}  # feature name -> part
        self.kind_of = {}  # environment feature name -> "vertex" or "edge"
        self.point = {}  # moving edge name -> the outline point it was drawn through
        self.placed = set()  # environment features with values
        self.constraints = {}
        self.moving_names, self.env_count = _letters(), 0
        models = self._models(n_constraints)
        for model in models:
            self._constraint(model)

    def _models(self, k):
        rng = self.rng
        names = list(_BUILT_IN)
        if rng.random() < BODY_ONLY_SHARE:
            names = [n for n in names if not MODELS[n].uses_head]
        first = list(rng.permutation(names))[:k]
        rest = list(rng.choice(names, size=k - len(first)))
        return [str(m) for m in first + rest]

    def _new_moving(self, part, kind):
        rng, name = self.rng, next(self.moving_names)
        side = rng.choice((-1.0, 1.0))
        if kind == "vertex":
            if part == "head":
                value = (self.head_end, side * self.half * rng.uniform(0.5, 1.0))
            elif rng.random() < 0.3:
                value = (0.0, side * self.half)
            else:
                value = (rng.uniform(0.05, 1.0) * self.length, side * self.half)
            self.vertices[name] = value
        else:
            if part == "head":
                point = np.array([self.head_end, 0.0])
                normal = _unit(_angle(rng, -25, 25))
            else:
                point = np.array([rng.uniform(0.1, 0.9) * self.length, side * self.half])
                normal = _unit(side * math.pi / 2 + _angle(rng, -25, 25))
            self.edges[name] = (float(normal @ point), *normal)
            self.point[name] = point
        self.part[name] = part
        return name

    def _constraint(self, model_name):
        rng, model = self.rng, MODELS[model_name]
        moving_kind = "vertex" if model.vertex_part in _MOVING else "edge"
        moving_part = model.vertex_part if moving_kind == "vertex" else model.edge_part
        env_kind = "edge" if moving_kind == "vertex" else "vertex"
        for _ in range(_ATTEMPTS):
            pool = [n for n in self.part if self._is(n, moving_part, moving_kind)]
            if pool and rng.random() < _SHARE_MOVING:
                moving = str(rng.choice(pool))
            else:
                moving = None
            envs = [n for n in self.part if self._is(n, "environment", env_kind)]
            env = str(rng.choice(envs)) if envs and rng.random() < _SHARE_ENVIRONMENT else None
            if moving is not None and env is not None:
                vertex, edge = (moving, env) if moving_kind == "vertex" else (env, moving)
                if f"{vertex}-{edge}" in self.constraints:
                    continue
            break
        else:  # every draw named a pair that is a constraint already: a new feature
            env = None
        if moving is None:
            moving = self._new_moving(moving_part, moving_kind)
        if env is None:
            self.env_count += 1
            env = str(self.env_count)
            self.part[env] = "environment"
            self.kind_of[env] = env_kind
        vertex, edge = (moving, env) if moving_kind == "vertex" else (env, moving)
        self.constraints[f"{vertex}-{edge}"] = (model_name, vertex, edge)

    def _is(self, name, part, kind):
        if self.part[name] != part:
            return False
        if part == "environment":
            return self.kind_of[name] == kind
        return (name in self.vertices) == (kind == "vertex")


def _env_feature(constraint):
    model, vertex, edge = constraint
    return vertex if MODELS[model].vertex_part == "environment" else edge


def _sites(b: _Builder):
    """Group the constraints into sites of 1–3 that hold at once."""
    rng = b.rng
    names = [str(n) for n in rng.permutation(list(b.constraints))]
    sites = []
    while names:
        size = int(rng.choice((1, 2, 3), p=_SITE_SIZE_P))
        site = [names.pop(0)]
        for name in list(names):
            if len(site) >= size:
                break
            features = {_env_feature(b.constraints[n]) for n in site}
            if _env_feature(b.constraints[name]) in features:
                continue
            candidate = [*site, name]
            heads = any(MODELS[b.constraints[n][0]].uses_head for n in candidate)
            if len(candidate) == 3 and not heads:
                continue
            site.append(name)
            names.remove(name)
        sites.append(site)
    return sites


@functools.cache
def _value_and_grad(model_name):
    """φ and ∂φ/∂q of a model at one configuration, compiled once per model."""
    return jax.jit(jax.value_and_grad(MODELS[model_name].phi))


def _params(b: _Builder, name):
    _, vertex, edge = b.constraints[name]
    return np.array([b.edges[edge][0], *b.vertices[vertex], *b.edges[edge][1:]])


def _phi(b: _Builder, name, q):
    value, _ = _value_and_grad(b.constraints[name][0])(q, _params(b, name))
    return float(value)


def _jacobian(b: _Builder, names, q):
    return np.array(
        [np.asarray(_value_and_grad(b.constraints[n][0])(q, _params(b, n))[1]) for n in names]
    )


def _carry(b: _Builder, names, q):
    """``q`` carried onto the surfaces ``names`` by moving y, z and θ (Gauss–Newton, least
    change; δ stays as drawn), or None."""
    q = np.array(q, dtype=np.float64)
    for _ in range(30):
        r = np.array([_phi(b, n, q) for n in names])
        if np.max(np.abs(r)) < 1e-12:
            return q
        g = _jacobian(b, names, q)[:, :3]
        q[:3] -= np.linalg.pinv(g) @ r
    return q if np.max(np.abs([_phi(b, n, q) for n in names])) < 1e-10 else None


def _place(b: _Builder, name, q):
    """Place the environment feature of constraint ``name`` in contact at ``q``."""
    rng = b.rng
    model_name, vertex, edge = b.constraints[name]
    model = MODELS[model_name]
    y, z, theta, delta = q
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    shift = np.array([delta, 0.0]) if model.uses_head else np.zeros(2)
    if model.vertex_part == "environment":  # a vertex on the moving edge's line
        normal = np.array(b.edges[edge][1:])
        tangent = np.array([-normal[1], normal[0]])
        reach = b.half if model.uses_head else 0.1 * b.length
        local = b.point[edge] + rng.uniform(-reach, reach) * tangent - shift
        b.vertices[vertex] = tuple(np.array([y, z]) + rot @ local)
    else:  # an edge through the moving vertex, at a random angle
        world = np.array([y, z]) + rot @ (np.array(b.vertices[vertex]) - shift)
        normal = _unit(rng.uniform(-math.pi, math.pi))
        b.edges[edge] = (float(normal @ world), *normal)
    b.placed.add(_env_feature(b.constraints[name]))


def _anchor(b: _Builder, site, noise):
    """An anchor configuration of ``site``, its environment features placed; or None."""
    rng = b.rng
    heads = any(MODELS[b.constraints[n][0]].uses_head for n in site)
    for _ in range(_ATTEMPTS):
        q = np.array(
            [
                rng.uniform(-0.25, 0.25),
                rng.uniform(-0.25, 0.25),
                _angle(rng, -35, 35),
                rng.uniform(0.002, 0.010) if heads else 0.0,
            ]
        )
        fixed = [n for n in site if _env_feature(b.constraints[n]) in b.placed]
        if fixed:
            q = _carry(b, fixed, q)
            if q is None or abs(q[2]) > math.radians(60):
                continue
        saved = (dict(b.vertices), dict(b.edges), set(b.placed))
        for name in site:
            if name not in fixed:
                _place(b, name, q)
        g = _jacobian(b, site, q) * noise
        s = np.linalg.svd(g, compute_uv=False)
        if s[-1] > _MIN_CONDITION * s[0] and np.max(np.abs([_phi(b, n, q) for n in site])) < 1e-12:
            return q
        b.vertices, b.edges, b.placed = saved
    return None


def _lift(b: _Builder, names, q, height):
    """A change of (y, z, θ) that sets φ of ``names`` to ``height`` (φ = 0 at ``q``): the
    least change (Gauss–Newton), turning θ ten times more reluctantly than moving where
    that reaches the heights within 20 cm, else turning as readily."""
    if not names:
        return np.zeros(4)
    steps = []
    for weight in (np.array([1.0, 1.0, 0.1]), np.ones(3)):
        step = np.zeros(4)
        for _ in range(6):
            x = q + step
            r = np.array([_phi(b, n, x) for n in names]) - height
            g = _jacobian(b, names, x)[:, :3] * weight
            step[:3] -= weight * np.linalg.lstsq(g, r, rcond=None)[0]
        reached = np.abs(np.array([_phi(b, n, q + step) for n in names]) - height)
        if reached.max() < 0.1 * height and np.hypot(*step[:2]) < 0.2:
            return step
        steps.append(step)
    return min(steps, key=lambda step: np.hypot(*step[:2]))


def _chain(rng, full, included):
    """A chain of included states below ``full``, from the smallest, ending at ``full``."""
    chain, current = [full], full
    while True:
        below = [s for s in included if s < current]
        if not below or rng.random() > 0.6:
            return chain[::-1]
        current = below[int(rng.integers(len(below)))]
        chain.append(current)


_PATTERN = {  # excursion (m, °), wiggle (m, m, °), seconds per sweep, sweeps
    "wide": (0.10, 35.0, (0.01, 0.01, 8.0), (1.5, 3.0), 2),
    "narrow": (0.02, 4.0, (0.003, 0.003, 1.0), (0.8, 1.5), 1),
    "passing": (0.01, 1.5, (0.0, 0.0, 0.0), (0.15, 0.4), 1),
    "theta_constant": (0.10, 0.0, (0.01, 0.01, 0.0), (1.0, 2.0), 1),
    "confined": (0.004, 0.5, (0.001, 0.001, 0.2), (0.6, 1.2), 1),
}
"""Per coverage pattern, a state's motion: how far the desired path goes from the site's
anchor (y and z, θ), the demonstrator's wiggle, and how long; a wide state is swept
twice, to either side of its anchor's θ."""


def _to(q):
    """A Segment's ``to`` (θ in degrees) from a configuration in radians."""
    return (float(q[0]), float(q[1]), math.degrees(q[2]), max(float(q[3]), 0.0))


class _Visit(NamedTuple):
    far: np.ndarray  # where the free-space transit to the site ends, φ ≈ 60 mm
    pre: np.ndarray  # where the approach to the first state ends, φ ≈ 15 mm
    segments: list  # the contact states' segments, then a free one away from the site
    away: np.ndarray  # where that free segment ends


def _free(rng, here, to):
    """A free-space segment from ``here`` to ``to``, no faster than :data:`FREE_SPEED`."""
    distance = float(np.hypot(*(np.asarray(to[:2]) - np.asarray(here[:2]))))
    return Segment("0", max(rng.uniform(0.3, 0.8), distance / FREE_SPEED), _to(to))


def _visit(b: _Builder, site, anchor, pattern, included, labels) -> _Visit:
    """One visit to a site: from free space up a chain of its states, down again, away."""
    rng = b.rng
    heads = {s: any(MODELS[b.constraints[n][0]].uses_head for n in s) for s in included}
    full = frozenset(site)
    up = _chain(rng, full, included)
    # The approach runs along the first state's normals, from φ ≈ 60 mm to 15 mm: the
    # last samples before the contact are on its outward side all the way.
    far, pre = (anchor + _lift(b, sorted(up[0]), anchor, h) for h in (0.06, 0.015))
    far[3] = pre[3] = 0.0
    down = _chain(rng, full, included)[::-1][1:]
    reach, turn, wiggle, seconds, sweeps = _PATTERN[pattern]
    segments = []
    states = [*up, *down]
    for k, state in enumerate(states):
        before = states[k - 1] if k else frozenset()
        after = states[k + 1] if k + 1 < len(states) else frozenset()
        lift = _lift(b, sorted(before - state), anchor, 0.02)  # away from contacts left
        delta = rng.uniform(0.002, 0.012) if heads[state] else 0.0
        amplitude = (*wiggle, 0.002 if heads[state] and pattern == "wide" else 0.0)
        hold = pattern == "theta_constant"
        label = labels[state]
        side = rng.choice((-1.0, 1.0))
        for sweep in range(sweeps):
            # One sweep: a random turn; two: one to each side of the anchor's θ.
            share = rng.uniform(0.4, 1.0) * (side if sweep == 0 else -side) if sweeps > 1 else 1
            turned = _angle(rng, -turn, turn) if sweeps == 1 else math.radians(share * turn)
            out = anchor + lift
            out += [rng.uniform(-reach, reach), rng.uniform(-reach, reach), turned, 0.0]
            out[3] = delta
            length = rng.uniform(*seconds)
            cycles = rng.uniform(0.5, 2)
            segments.append(Segment(label, length, _to(out), amplitude, cycles, hold))
        added = sorted(after - state)
        if added:  # back to where the next contact is made, along its normals from φ > 0
            for height, seconds_back in ((0.04, 0.5), (0.012, 0.3)):
                back = anchor + _lift(b, added, anchor, height)
                back[3] = delta
                segments.append(Segment(label, seconds_back, _to(back), (0, 0, 0, 0), 1.0, hold))
    last = states[-1]
    away = anchor + _lift(b, sorted(last), anchor, 0.03)
    away[3] = 0.0
    segments.append(Segment("0", 0.4, _to(away)))
    return _Visit(far, pre, segments, away)


def _attempt(rng, n_constraints):
    b = _Builder(rng, n_constraints)
    sites = _sites(b)
    noise_length = math.exp(rng.uniform(math.log(0.0002), math.log(0.002)))
    noise_delta = math.exp(rng.uniform(math.log(0.0002), math.log(0.002)))
    noise_theta = math.radians(math.exp(rng.uniform(math.log(0.05), math.log(0.5))))
    noise = np.array([noise_length, noise_length, noise_theta, noise_delta])
    anchors = []
    for site in sites:
        q = _anchor(b, site, noise)
        if q is None:
            return None
        anchors.append(q)
    # States: each site's full set and some of its proper subsets.
    labels, per_site = {}, []
    for site in sites:
        full = frozenset(site)
        mine = [full]
        for r in range(1, len(site)):
            for combo in combinations(site, r):
                if rng.random() < 0.5:
                    mine.append(frozenset(combo))
        per_site.append(mine)
        for state in mine:
            if state not in labels:
                labels[state] = str(len(labels) + 1)
    patterns = [str(rng.choice(COVERAGES, p=_COVERAGE_P)) for _ in sites]
    # Demonstrations: every site at least once, some again.
    n_demos = int(rng.integers(2, 9))
    visits = [[] for _ in range(n_demos)]
    for k, site in enumerate(rng.permutation(len(sites))):
        visits[k % n_demos].append(int(site))
    for demo in visits:
        for site in range(len(sites)):
            if site not in demo and rng.random() < _REVISIT:
                demo.append(site)
        rng.shuffle(demo)
    for demo in visits:
        if not demo:  # more demonstrations than sites: this one visits a site again
            demo.append(int(rng.integers(len(sites))))
    demonstrations, starts = {}, {}
    for d, demo in enumerate(visits):
        name = f"D{d + 1}"
        first = anchors[demo[0]]
        start = first + _lift(b, sorted(sites[demo[0]]), first, 0.05)
        start[3] = 0.0
        starts[name] = tuple(start)
        segments, here = [], start
        for site in demo:
            visit = _visit(b, sites[site], anchors[site], patterns[site], per_site[site], labels)
            segments += [_free(rng, here, visit.far), Segment("0", 0.3, _to(visit.pre))]
            segments += visit.segments
            here = visit.away
        demonstrations[name] = segments
    used = {segment.state for segments in demonstrations.values() for segment in segments}
    scene = Scene(
        vertices={k: tuple(map(float, v)) for k, v in b.vertices.items()},
        edges={k: tuple(map(float, v)) for k, v in b.edges.items()},
        constraints=dict(b.constraints),
        states={
            "0": (),
            **{labels[s]: tuple(sorted(map(str, s))) for s in labels if labels[s] in used},
        },
    )
    coverage = {n: patterns[k] for k, site in enumerate(sites) for n in site}
    return scene, demonstrations, starts, noise, coverage, b.length


def random_scene(seed: int, constraints: int | None = None) -> RandomScene:
    """The random scene of ``seed``: its features, demonstrations, noise and true paths.

    Parameters
    ----------
    seed : int
        Every draw depends on it alone.
    constraints : int, optional
        How many constraints (1–:data:`MAX_CONSTRAINTS`); drawn from 4–12 if not given.

    Examples
    --------
    >>> scene = random_scene(3, constraints=4)
    >>> len(scene.scene.constraints)
    4
    """
    if constraints is not None and not 1 <= constraints <= MAX_CONSTRAINTS:
        raise ValueError(f"constraints must be 1 to {MAX_CONSTRAINTS}, not {constraints}")
    for attempt in range(_ATTEMPTS):
        rng = np.random.default_rng([seed, attempt])
        k = int(rng.integers(4, MAX_CONSTRAINTS + 1)) if constraints is None else constraints
        drawn = _attempt(rng, k)
        if drawn is None:
            continue
        scene = RandomScene(seed, *drawn)
        paths = _paths(scene)
        if not scene_guarantees(scene.scene, paths.frame, paths.q):
            return scene._replace(paths=paths)
    raise RuntimeError(f"no random scene for seed {seed} in {_ATTEMPTS} attempts")


def _paths(scene: RandomScene):
    return true_paths(
        scene.scene, scene.demonstrations, starts=scene.starts, pad=True, delta_weight=1e-6
    )


def scene_guarantees(scene: Scene, frame: pd.DataFrame, q: np.ndarray) -> list[str]:
    """What the true paths ``q`` (rows of ``frame``: demo, state) break, if anything.

    Checked: every configuration satisfies its state's constraints to
    :data:`CONTACT_TOLERANCE`; every contact is made from φ > 0 (the sample before the
    constraint becomes active, in the same demonstration); δ ≥ 0; |θ| ≤ 90° and
    |y|, |z| ≤ :data:`WORKSPACE`; every constraint has data. Returns a list of
    sentences, empty when all hold.
    """
    broken = []
    states = frame["state"].to_numpy()
    demos = frame["demo"].to_numpy()
    rows = max(1024, 1 << (len(q) - 1).bit_length())  # scenes share compiled functions
    padded = np.concatenate([q, np.zeros((rows - len(q), 4))])
    phis = {name: _phi_along(scene, name, padded)[: len(q)] for name in scene.constraints}
    for name, phi in phis.items():
        active = np.array([name in scene.states[s] for s in states])
        if not active.any():
            broken.append(f"{name} has no data")
            continue
        worst = np.max(np.abs(phi[active]))
        if worst > CONTACT_TOLERANCE:
            broken.append(f"{name}: |φ| up to {worst:.2e} in its states")
        onset = np.flatnonzero(active[1:] & ~active[:-1] & (demos[1:] == demos[:-1])) + 1
        if onset.size and np.min(phi[onset - 1]) <= 0:
            broken.append(f"{name} is approached from φ ≤ 0")
        if active[0] or np.any(active[1:] & (demos[1:] != demos[:-1])):
            broken.append(f"{name} is active at a demonstration's start")
    if np.min(q[:, 3]) < 0:
        broken.append(f"δ down to {np.min(q[:, 3]):.2e}")
    if np.max(np.abs(q[:, 2])) > math.pi / 2:
        broken.append(f"|θ| up to {math.degrees(np.max(np.abs(q[:, 2]))):.0f}°")
    if np.max(np.abs(q[:, :2])) > WORKSPACE:
        broken.append(f"the spindle's frame {np.max(np.abs(q[:, :2])):.2f} m from the origin")
    return broken


def simulate_random(seed: int, constraints: int | None = None) -> SimulatedTask:
    """Simulate the random scene of ``seed``: task, noisy demonstrations, truth.

    The task's noise is the scene's true noise; its tolerances are 2 mm and 1°. The
    truth table has ``constraint, b, c, d, e, f`` and the constraint's coverage
    pattern; :func:`cspace_bayes.simulate.truth_with_kcr` adds the KCR sds.

    Examples
    --------
    >>> sim = simulate_random(3, constraints=4)
    >>> sorted(sim.truth.columns)[:3], len(sim.truth)
    (['b', 'c', 'constraint'], 4)
    """
    scene = random_scene(seed, constraints)
    paths = scene.paths
    task = dataclasses.replace(scene_task(scene.scene, f"random-{seed}"), noise_sd=scene.noise_sd)
    rng = np.random.default_rng([seed, 1_000_003])
    measured = paths.q + rng.normal(size=paths.q.shape) * scene.noise_sd
    demonstrations = paths.frame.copy()
    for k, column in enumerate(COORDINATE_NAMES):
        demonstrations[column] = measured[:, k]
    names = list(scene.scene.constraints)
    truth = pd.DataFrame([scene.scene.params(n) for n in names], columns=list(PARAMETER_NAMES))
    truth.insert(0, "constraint", names)
    truth["coverage"] = [scene.coverage[n] for n in names]
    return SimulatedTask(task, demonstrations, truth, paths.q)
