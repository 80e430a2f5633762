"""The estimation problem: a task's constraints bound to the samples that hold them.

:func:`build_problem` forms the paper's Ω* (the distinct constraints of the
demonstration), the data set of each constraint (every sample whose state holds
it), the features they share and the samples of each contact state.
Everything here is plain arrays of indices; the estimators work from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cspace_bayes.data import Demonstrations
from cspace_bayes.errors import InputError
from cspace_bayes.likelihood import Group, Layout, arrange
from cspace_bayes.models import PARAMETER_NAMES, ConstraintModel, Feature
from cspace_bayes.posterior import prior_scales
from cspace_bayes.robust import Robust, alternative_labels, robust_samples
from cspace_bayes.task import Task

__all__ = [
    "Problem",
    "StateSamples",
    "alternatives",
    "build_problem",
    "make_layout",
    "prior_length_scale",
]


@dataclass(frozen=True)
class StateSamples:
    """The samples of one contact state, as indices (the likelihood's
    :class:`~cspace_bayes.likelihood.Group` holds a group's configurations instead).

    Attributes
    ----------
    label : str
        The state label.
    samples : numpy.ndarray of int
        Indices into the demonstration arrays.
    constraints : tuple of int
        Indices into :attr:`Problem.constraints` of the state's constraints.
    """

    label: str
    samples: np.ndarray
    constraints: tuple[int, ...]


@dataclass(frozen=True)
class Problem:
    """A task and its demonstrations, arranged for estimation.

    Attributes
    ----------
    task : Task
    demos : Demonstrations
    constraints : tuple of str
        Ω*: the constraints held by at least one sample, in task-file order.
    models : tuple of ConstraintModel
        The model of each constraint.
    features : tuple of Feature
        The distinct features of Ω*, vertices first.
    vertex_index, edge_index : numpy.ndarray of int
        For each constraint, the index of its vertex and its edge in ``features``.
    states : tuple of StateSamples
        One per contact state present in the data.
    noise_sd : numpy.ndarray, shape (4,)
        Noise sd of ``(y, z, theta, delta)`` (``delta``'s is 1 when no model uses it).
    """

    task: Task
    demos: Demonstrations
    constraints: tuple[str, ...]
    models: tuple[ConstraintModel, ...]
    features: tuple[Feature, ...]
    vertex_index: np.ndarray
    edge_index: np.ndarray
    states: tuple[StateSamples, ...]
    noise_sd: np.ndarray

    @property
    def q(self) -> np.ndarray:
        """The measured configurations, shape (n, 4)."""
        return self.demos.q

    def data_set(self, constraint: int | str) -> np.ndarray:
        """Indices of the samples whose state holds ``constraint`` (sorted)."""
        m = self.constraints.index(constraint) if isinstance(constraint, str) else constraint
        parts = [s.samples for s in self.states if m in s.constraints]
        return np.sort(np.concatenate(parts))

    def states_of(self, constraint: int | str) -> tuple[str, ...]:
        """Labels of the states in the data set of ``constraint``."""
        m = self.constraints.index(constraint) if isinstance(constraint, str) else constraint
        return tuple(s.label for s in self.states if m in s.constraints)


def build_problem(task: Task, demos: Demonstrations) -> Problem:
    """Arrange ``demos`` by the constraints of ``task``.

    Raises
    ------
    InputError
        When a constraint's data set has fewer samples than its five parameters.

    Examples
    --------
    >>> from cspace_bayes.data import demonstrations_from_frame
    >>> from cspace_bayes.simulate import simulate
    >>> sim = simulate("floor-wall")
    >>> problem = build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
    >>> problem.constraints, [len(problem.data_set(m)) for m in range(2)]
    (('b-10', 'b-8'), [150, 150])
    """
    state = demos.state
    present = [label for label in task.states if np.any(state == label)]
    used = {name for label in present for name in task.states[label]}
    constraints = tuple(name for name in task.constraints if name in used)
    index = {name: m for m, name in enumerate(constraints)}

    states = []
    for label in present:
        names = task.states[label]
        if names:
            samples = np.flatnonzero(state == label)
            states.append(StateSamples(label, samples, tuple(index[n] for n in names)))

    specs = [task.constraints[name] for name in constraints]
    features = tuple(dict.fromkeys([c.vertex for c in specs] + [c.edge for c in specs]))
    feature_index = {f: k for k, f in enumerate(features)}

    problem = Problem(
        task=task,
        demos=demos,
        constraints=constraints,
        models=tuple(c.model for c in specs),
        features=features,
        vertex_index=np.array([feature_index[c.vertex] for c in specs], dtype=np.int64),
        edge_index=np.array([feature_index[c.edge] for c in specs], dtype=np.int64),
        states=tuple(states),
        noise_sd=task.metric_noise_sd,
    )
    for m, name in enumerate(constraints):
        n = problem.data_set(m).size
        if n < len(PARAMETER_NAMES):
            raise InputError(
                f"{demos.source}: constraint {name!r} has {n} sample(s) in its data set "
                f"(states {', '.join(problem.states_of(m))}), fewer than its "
                f"{len(PARAMETER_NAMES)} parameters; demonstrate it for longer or label those "
                "samples with another state"
            )
    return problem


def alternatives(problem: Problem) -> list[list]:
    """Per state of ``problem.states``, each sample's alternative state's constraint indices
    (``()`` for free space) or ``None`` (:func:`cspace_bayes.robust.alternative_labels`)."""
    labels = alternative_labels(problem.demos.demo, problem.demos.state)
    constraints_of = {s.label: s.constraints for s in problem.states}
    return [
        [None if a == "" else constraints_of.get(a, ()) for a in labels[s.samples]]
        for s in problem.states
    ]


def prior_length_scale(task: Task, layout: Layout):
    """The prior's length scale for ``layout``, as the functions of
    :mod:`cspace_bayes.posterior` take it: the task's one ``length_scale``, or where the
    task gives a part its own (``[prior] body_length_scale``, ...), one per length
    parameter (:func:`~cspace_bayes.posterior.prior_scales`)."""
    if not task.part_length_scales:
        return task.length_scale
    return prior_scales(layout, task.prior_scale)


def make_layout(
    problem: Problem, sharing: str = "joint", fast: bool = True, robust: Robust | None = None
) -> Layout:
    """Arrange ``problem`` for the likelihood (:func:`cspace_bayes.likelihood.arrange`),
    sharing features between constraints (``joint``) or not (``independent``).

    With ``robust`` (joint sharing only) the layout also carries the robust likelihood
    (:mod:`cspace_bayes.robust`): its settings and its per-sample arrays, with each
    sample's alternative state (:func:`alternatives`).

    Examples
    --------
    >>> from cspace_bayes.simulate import example_problem
    >>> layout = make_layout(example_problem())
    >>> layout.constraints, [v.name for v in layout.vertices], [e.name for e in layout.edges]
    (('b-10', 'b-8'), ['b'], ['10', '8'])
    >>> len(make_layout(example_problem(), "independent").vertices)
    2
    """
    m = len(problem.constraints)
    if sharing == "joint":
        features = problem.features
        vertices = tuple(f for f in features if f.kind == "vertex")
        edges = tuple(f for f in features if f.kind == "edge")
        vertex_of = [vertices.index(features[k]) for k in problem.vertex_index]
        edge_of = [edges.index(features[k]) for k in problem.edge_index]
        groups = tuple(Group(problem.q[s.samples], s.constraints, s.label) for s in problem.states)
    elif sharing == "independent":
        specs = [problem.task.constraints[name] for name in problem.constraints]
        vertices = tuple(
            Feature(c.vertex.part, "vertex", f"{c.name}:{c.vertex.name}") for c in specs
        )
        edges = tuple(Feature(c.edge.part, "edge", f"{c.name}:{c.edge.name}") for c in specs)
        vertex_of = edge_of = range(m)
        groups = tuple(
            Group(problem.q[problem.data_set(k)], (k,), name)
            for k, name in enumerate(problem.constraints)
        )
    else:
        raise ValueError(f"sharing must be 'joint' or 'independent', not {sharing!r}")
    layout = arrange(
        problem.constraints,
        problem.models,
        vertices,
        edges,
        vertex_of,
        edge_of,
        groups,
        problem.noise_sd,
        fast=fast,
    )
    if robust is None:
        return layout
    if sharing != "joint":
        raise ValueError("the robust likelihood needs joint sharing")
    samples = robust_samples(layout, alternatives(problem), mixture=robust.mixture)
    return layout.replace(robust=robust, robust_samples=samples)
