"""The task file: noise, tolerances, constraints and states.

:func:`load_task` reads a TOML task file into a frozen :class:`Task`; every
problem found is an :class:`~cspace_bayes.errors.InputError` naming the file and
the key. Internally every angle is in radians, whatever ``angle_unit`` says.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cspace_bayes.errors import InputError
from cspace_bayes.models import COORDINATE_NAMES, MODELS, ConstraintModel, Feature

__all__ = ["Constraint", "Feature", "Task", "load_task", "task_to_toml"]

#: Default prior length scale (metres) when ``[prior] length_scale`` is absent.
DEFAULT_LENGTH_SCALE = 1.0

#: The parts whose features may take a length scale of their own, ``[prior] <part>_length_scale``.
PARTS = ("body", "head", "environment")


class Constraint(NamedTuple):
    """One contact constraint of the task: a model applied to one vertex and one edge."""

    name: str
    model: ConstraintModel
    vertex: Feature
    edge: Feature


@dataclass(frozen=True)
class Task:
    """A task file, validated.

    Attributes
    ----------
    name : str
        The task's name.
    angle_unit : {"rad", "deg"}
        The unit of angles in the task and data files.
    noise_sd : numpy.ndarray, shape (4,)
        Measurement noise standard deviation of ``(y, z, theta, delta)``;
        ``theta`` in radians.
    tolerance_length : float
        The largest acceptable sd of ``b, c, d`` (metres).
    tolerance_angle : float
        The largest acceptable sd of the normal direction ``atan2(f, e)``, radians.
    constraints : dict of str to Constraint
        In the order of the file.
    states : dict of str to tuple of str
        State label to the names of its constraints; ``()`` is free space.
    length_scale : float
        The task's length scale (metres) for weakly informative priors,
        ``[prior] length_scale``, default :data:`DEFAULT_LENGTH_SCALE`.
    part_length_scales : tuple of (str, float)
        Parts whose features take their own length scale instead,
        ``[prior] body_length_scale`` (and ``head_``, ``environment_``); see
        :meth:`prior_scale`.
    robust : bool
        ``[likelihood] robust``: whether a sample may be explained by the state across
        its nearest transition or be a glitch (:mod:`cspace_bayes.robust`); default false.
    noise_scales : {"fixed", "inferred"}
        ``[likelihood] noise_scales``: whether ``[noise]`` is taken as exact or scaled
        per coordinate by inferred factors; default ``"fixed"``.
    source : str
        Where the task came from, for messages.
    """

    name: str
    angle_unit: str
    noise_sd: np.ndarray
    tolerance_length: float
    tolerance_angle: float
    constraints: dict[str, Constraint]
    states: dict[str, tuple[str, ...]]
    length_scale: float = DEFAULT_LENGTH_SCALE
    part_length_scales: tuple[tuple[str, float], ...] = ()
    robust: bool = False
    noise_scales: str = "fixed"
    source: str = field(default="<task>", compare=False)

    @property
    def angle_factor(self) -> float:
        """Radians per unit of ``angle_unit``."""
        return math.pi / 180.0 if self.angle_unit == "deg" else 1.0

    @property
    def metric_noise_sd(self) -> np.ndarray:
        """Noise sd of ``(y, z, theta, delta)``, with 1 for a ``delta`` the task leaves out.

        No model without the head depends on ``delta``, so its weight is immaterial;
        1 keeps the noise metric regular.
        """
        return np.where(np.isnan(self.noise_sd), 1.0, self.noise_sd)

    def prior_scale(self, part: str) -> float:
        """The prior length scale (metres) of a part's features: its own if the task gives
        one, else :attr:`length_scale`.

        >>> Task("t", "rad", np.ones(4), 0.002, 0.0175, {}, {}, 1.0, (("body", 0.2),)
        ...      ).prior_scale("body")
        0.2
        """
        return dict(self.part_length_scales).get(part, self.length_scale)

    def prior_scales(self, constraint_names) -> np.ndarray:
        """The prior length scales of each named constraint's ``(b, c, d)``, shape (m, 3):
        b's from its edge's part, c's and d's from its vertex's (:meth:`prior_scale`)."""
        rows = []
        for name in constraint_names:
            c = self.constraints[name]
            vertex = self.prior_scale(c.vertex.part)
            rows.append([self.prior_scale(c.edge.part), vertex, vertex])
        return np.array(rows, dtype=np.float64).reshape(-1, 3)

    def uses_head(self, constraint_names) -> bool:
        """Whether any of the named constraints depends on ``delta``."""
        return any(self.constraints[name].model.uses_head for name in constraint_names)


def _fail(source, key, problem, fix):
    raise InputError(f"{source}: {key}: {problem}; {fix}")


def _suggest(word, options):
    close = difflib.get_close_matches(str(word), [str(o) for o in options], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _positive_number(table, key, source, prefix):
    if key not in table:
        _fail(source, f"{prefix}.{key}", "missing", f"add `{key} = <number>` under [{prefix}]")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        _fail(source, f"{prefix}.{key}", f"{value!r} is not a number", "write a plain number")
    if not math.isfinite(value) or value <= 0:
        _fail(source, f"{prefix}.{key}", f"{value!r} is not positive", "give a positive number")
    return float(value)


def _table(raw, key, source):
    if key not in raw:
        _fail(
            source,
            f"[{key}]",
            "missing table",
            f"add a [{key}] table (see docs/guide.md, 'The task file')",
        )
    if not isinstance(raw[key], dict):
        _fail(source, key, "is not a table", f"write it as a [{key}] table")
    return raw[key]


def _parse_constraints(raw_constraints, source):
    constraints = {}
    part_of = {}  # (kind, name) -> (part, constraint name) that first used it
    for cname, spec in raw_constraints.items():
        key = f'constraints."{cname}"'
        if not isinstance(spec, dict):
            _fail(
                source,
                key,
                "is not a table",
                'write it as { model = "...", vertex = "...", edge = "..." }',
            )
        for needed in ("model", "vertex", "edge"):
            if needed not in spec:
                _fail(source, key, f"has no {needed!r}", f'add {needed} = "..."')
        model_name = spec["model"]
        if model_name not in MODELS:
            _fail(
                source,
                f"{key}.model",
                f"unknown model {model_name!r}{_suggest(model_name, MODELS)}",
                f"use one of {', '.join(MODELS)}",
            )
        model = MODELS[model_name]
        features = []
        for kind, part in (("vertex", model.vertex_part), ("edge", model.edge_part)):
            fname = str(spec[kind])
            first = part_of.setdefault((kind, fname), (part, cname))
            if first[0] != part:
                _fail(
                    source,
                    f"{key}.{kind}",
                    f"{kind} {fname!r} is on the {part} here but on the {first[0]} in "
                    f"constraint {first[1]!r}",
                    "give features on different parts different names, or correct the model",
                )
            features.append(Feature(part, kind, fname))
        constraints[cname] = Constraint(cname, model, features[0], features[1])
    return constraints


def _parse_states(raw_states, constraints, source):
    states = {}
    for label, names in raw_states.items():
        key = f'states."{label}"'
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            _fail(source, key, "is not a list of constraint names", 'write e.g. ["b-10", "h-3"]')
        for name in names:
            if name not in constraints:
                _fail(
                    source,
                    key,
                    f"constraint {name!r} is not defined in [constraints]"
                    f"{_suggest(name, constraints)}",
                    "define it there or correct the name",
                )
        if len(set(names)) != len(names):
            _fail(source, key, "names a constraint twice", "list each constraint once")
        states[str(label)] = tuple(names)
    return states


def load_task(path) -> Task:
    """Read and validate a task file.

    Parameters
    ----------
    path : str or path-like
        A TOML file in the form of docs/guide.md, 'The task file'.

    Returns
    -------
    Task

    Raises
    ------
    InputError
        For a missing or unreadable file, a TOML syntax error, or any key that
        is missing, mistyped or inconsistent; the message names the key.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from cspace_bayes.simulate import floor_wall_task
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "task.toml"
    >>> _ = path.write_text(task_to_toml(floor_wall_task()))
    >>> task = load_task(path)
    >>> sorted(task.constraints), task.states["28"]
    (['b-10', 'b-8'], ('b-10', 'b-8'))
    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise InputError(
            f"{source}: cannot read the task file ({err.strerror}); check the path"
        ) from None
    if not text.strip():
        raise InputError(
            f"{source}: the task file is empty; write a task as docs/guide.md describes"
        )
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{source}: not valid TOML ({err}); fix the syntax there") from None
    return task_from_dict(raw, source)


def task_from_dict(raw: dict, source: str = "<task>") -> Task:
    """Validate the parsed content of a task file (see :func:`load_task`)."""
    name = raw.get("name", Path(source).stem)
    angle_unit = raw.get("angle_unit", "rad")
    if angle_unit not in ("rad", "deg"):
        _fail(source, "angle_unit", f"{angle_unit!r} is not an angle unit", 'write "rad" or "deg"')
    factor = math.pi / 180.0 if angle_unit == "deg" else 1.0

    noise = _table(raw, "noise", source)
    noise_sd = []
    for coord in COORDINATE_NAMES:
        if coord == "delta" and coord not in noise:
            noise_sd.append(float("nan"))  # checked when a head model meets the data
            continue
        noise_sd.append(_positive_number(noise, coord, source, "noise"))
    noise_sd = np.array(noise_sd, dtype=np.float64)
    noise_sd[2] *= factor

    tolerance = _table(raw, "tolerance", source)
    tolerance_length = _positive_number(tolerance, "length", source, "tolerance")
    tolerance_angle = _positive_number(tolerance, "angle", source, "tolerance") * factor

    constraints = _parse_constraints(_table(raw, "constraints", source), source)
    states = _parse_states(_table(raw, "states", source), constraints, source)

    length_scale, part_length_scales = _parse_prior(raw, source)

    robust, noise_scales = _parse_likelihood(raw, source)

    if any(c.model.uses_head for c in constraints.values()) and math.isnan(noise_sd[3]):
        _fail(
            source,
            "noise.delta",
            "missing although a head model is used",
            "add `delta = <sd>` under [noise]",
        )

    return Task(
        name=str(name),
        angle_unit=angle_unit,
        noise_sd=noise_sd,
        tolerance_length=tolerance_length,
        tolerance_angle=tolerance_angle,
        constraints=constraints,
        states=states,
        length_scale=length_scale,
        part_length_scales=part_length_scales,
        robust=robust,
        noise_scales=noise_scales,
        source=source,
    )


def _parse_prior(raw, source):
    """``[prior]``: ``length_scale`` and any ``<part>_length_scale`` (all optional)."""
    if "prior" not in raw:
        return DEFAULT_LENGTH_SCALE, ()
    prior = _table(raw, "prior", source)
    keys = ("length_scale", *(f"{part}_length_scale" for part in PARTS))
    for key in prior:
        if key not in keys:
            _fail(
                source,
                f"prior.{key}",
                f"unknown key{_suggest(key, keys)}",
                f"use {', '.join(keys)} (metres)",
            )
    length_scale = DEFAULT_LENGTH_SCALE
    if "length_scale" in prior:
        length_scale = _positive_number(prior, "length_scale", source, "prior")
    parts = tuple(
        (part, _positive_number(prior, f"{part}_length_scale", source, "prior"))
        for part in PARTS
        if f"{part}_length_scale" in prior
    )
    return length_scale, parts


#: The keys of ``[likelihood]`` and what each may be.
LIKELIHOOD_KEYS = {"robust": "true or false", "noise_scales": '"fixed" or "inferred"'}


def _parse_likelihood(raw, source) -> tuple[bool, str]:
    """``[likelihood] robust`` and ``noise_scales``, with their defaults."""
    if "likelihood" not in raw:
        return False, "fixed"
    table = _table(raw, "likelihood", source)
    for key in table:
        if key not in LIKELIHOOD_KEYS:
            _fail(
                source,
                f"likelihood.{key}",
                f"unknown key{_suggest(key, LIKELIHOOD_KEYS)}",
                f"use {' or '.join(LIKELIHOOD_KEYS)}",
            )
    robust = table.get("robust", False)
    if not isinstance(robust, bool):
        _fail(
            source, "likelihood.robust", f"{robust!r} is not true or false", "write true or false"
        )
    scales = table.get("noise_scales", "fixed")
    if scales not in ("fixed", "inferred"):
        _fail(
            source,
            "likelihood.noise_scales",
            f"{scales!r} is not a choice",
            'write "fixed" (take [noise] as exact) or "inferred"',
        )
    return robust, scales


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").isalnum() and not key.isdigit() else f'"{key}"'


def task_to_toml(task: Task) -> str:
    """Write a task back as TOML text that :func:`load_task` reads to an equal task."""
    factor = task.angle_factor
    lines = [f'name = "{task.name}"', f'angle_unit = "{task.angle_unit}"', "", "[noise]"]
    for coord, sd in zip(COORDINATE_NAMES, task.noise_sd, strict=True):
        if not math.isnan(sd):
            value = float(sd / factor if coord == "theta" else sd)
            lines.append(f"{coord} = {value!r}")
    lines += [
        "",
        "[tolerance]",
        f"length = {task.tolerance_length!r}",
        f"angle = {task.tolerance_angle / factor!r}",
        "",
        "[prior]",
        f"length_scale = {task.length_scale!r}",
        *(f"{part}_length_scale = {value!r}" for part, value in task.part_length_scales),
        "",
        "[constraints]",
    ]
    if task.robust or task.noise_scales != "fixed":  # written only when not the defaults
        likelihood = ["[likelihood]", f"robust = {'true' if task.robust else 'false'}"]
        likelihood += [f'noise_scales = "{task.noise_scales}"', ""]
        lines[-1:-1] = likelihood
    for c in task.constraints.values():
        lines.append(
            f'{_toml_key(c.name)} = {{ model = "{c.model.name}", '
            f'vertex = "{c.vertex.name}", edge = "{c.edge.name}" }}'
        )
    lines += ["", "[states]"]
    for label, names in task.states.items():
        lines.append(f"{_toml_key(label)} = [{', '.join(f'"{n}"' for n in names)}]")
    return "\n".join(lines) + "\n"
