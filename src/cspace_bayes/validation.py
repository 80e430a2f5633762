r"""Plausibility checks of a task and its data, before any fitting.

:func:`cspace_bayes.load_task` and :func:`cspace_bayes.load_demonstrations` reject
what is wrong (an error that names the file and the row). What parses but looks
mistaken is for :func:`validate`: each finding is one sentence that says what was
seen and what to check. ``cspace-bayes validate TASK DATA`` prints them, and
``cspace-bayes fit`` prints them before it fits.

The noise check estimates each coordinate's noise from the data alone: for
samples at a steady rate, the second difference
:math:`x_{i+1} - 2x_i + x_{i-1}` of a smooth motion is nearly its noise, whose
sd is :math:`\sqrt 6\,\sigma`; the estimate is :math:`1.4826\,\mathrm{MAD}/\sqrt 6`
over every demonstration. A tracker that smooths its output makes the estimate
smaller than the true noise.
"""

from __future__ import annotations

import math

import numpy as np

from cspace_bayes.data import Demonstrations
from cspace_bayes.mechanism import motion_determines, typical_configuration
from cspace_bayes.task import Task

__all__ = ["NOISE_RATIO", "noise_from_data", "validate"]

#: The noise estimated from the data and the task's may differ by this factor before a
#: warning: the estimate is itself uncertain, and smooth motion adds a little to it.
NOISE_RATIO = 2.0

#: A planar assembly's demonstration turns the part by less than this (radians): more
#: suggests angles in degrees read as radians.
TURN_LIMIT = math.pi

#: Positions spread over more than this (metres) suggest millimetres read as metres.
WORKSPACE_LIMIT = 10.0

_COORDINATES = ("y", "z", "theta", "delta")


def noise_from_data(demos: Demonstrations) -> np.ndarray:
    """The noise sd of ``(y, z, θ, δ)`` estimated from the samples' second differences
    (θ in radians; NaN where fewer than 10 differences exist, or for δ without data)."""
    second = []
    for name in np.unique(demos.demo):
        q = demos.q[demos.demo == name]
        if len(q) >= 3:
            second.append(q[2:] - 2 * q[1:-1] + q[:-2])
    if not second or sum(len(s) for s in second) < 10:
        return np.full(4, np.nan)
    d2 = np.concatenate(second)
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    sd = 1.4826 * mad / math.sqrt(6)
    if not demos.has_delta:
        sd[3] = np.nan
    return sd


def validate(task: Task, demos: Demonstrations, *, mechanisms: bool = False) -> list[str]:
    """Findings that the task or the data may be mistaken, as sentences (none: empty).

    Checked: angles that look like degrees read as radians (or the reverse), positions
    that look like millimetres, a noise sd larger than the data's whole spread or far
    from the noise seen in the data (:func:`noise_from_data`, a factor
    :data:`NOISE_RATIO`), constraints that no state uses or that have no samples,
    constraints only ever held together with other contacts (with ``mechanisms``, only
    where they form a mechanism, so that no motion within those states determines them:
    :func:`~cspace_bayes.mechanism.motion_determines`, a few seconds per state; the
    ``validate`` command checks it, ``fit`` does not), and constraints never approached from
    outside their contact (no samples before it, so the normal's sign cannot follow the
    approach rule).

    Examples
    --------
    >>> from cspace_bayes.data import demonstrations_from_frame
    >>> from cspace_bayes.simulate import simulate
    >>> sim = simulate("floor-wall")
    >>> validate(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
    []
    >>> frame = sim.demonstrations.assign(y=1000 * sim.demonstrations.y)  # millimetres
    >>> validate(sim.task, demonstrations_from_frame(frame, sim.task))[0][:60]
    'y spans 323 m in the data: if the file is in millimetres, wr'
    """
    findings = []
    q, unit = demos.q, task.angle_unit
    turn = float(np.ptp(q[:, 2]))
    if unit == "rad" and turn > TURN_LIMIT:
        findings.append(
            f"theta spans {turn:.3g} rad ({math.degrees(turn):.0f}°) in the data, more than a "
            'half turn: if the file\'s angles are degrees, set angle_unit = "deg" in the task'
        )
    if unit == "deg" and turn > 0 and np.max(np.abs(q[:, 2])) <= math.radians(math.pi):
        findings.append(
            f"every theta in the data is within ±π degrees (it spans {math.degrees(turn):.2g}°): "
            'if the file\'s angles are radians, set angle_unit = "rad" in the task'
        )
    for k, name in enumerate(("y", "z")):
        spread = float(np.ptp(q[:, k]))
        if spread > WORKSPACE_LIMIT:
            findings.append(
                f"{name} spans {spread:.3g} m in the data: if the file is in millimetres, "
                "write y, z and delta in metres (and the task's [noise] and [tolerance] too)"
            )
    seen = noise_from_data(demos)
    for k, name in enumerate(_COORDINATES):
        stated = task.noise_sd[k]
        if (k == 3 and not demos.has_delta) or not np.isfinite(stated):
            continue
        shown = _in_file_units(stated, k, task)
        spread = float(np.ptp(q[:, k]))
        if stated > spread > 0:
            findings.append(
                f"the task's noise sd of {name}, {shown}, is larger than the whole spread of "
                f"{name} in the data, {_in_file_units(spread, k, task)}: check [noise] (in the "
                "data's units)"
            )
        elif np.isfinite(seen[k]) and seen[k] > 0:
            ratio = seen[k] / stated
            if ratio > NOISE_RATIO or ratio < 1 / NOISE_RATIO:
                more = "larger" if ratio > 1 else "smaller"
                effect = (
                    "the fit's intervals will be too narrow"
                    if ratio > 1
                    else "the fit's intervals will be too wide, unless the tracker smooths "
                    "its output"
                )
                findings.append(
                    f"the noise of {name} seen in the data (sample to sample) is about "
                    f"{_in_file_units(seen[k], k, task)}, {ratio:.2g} times the task's "
                    f"{shown}: if the noise is {more} than the task says, {effect}; measure it "
                    "from a recording of the part held still and set [noise]"
                )
    used = {n for names in task.states.values() for n in names}
    unused = [n for n in task.constraints if n not in used]
    if unused:
        findings.append(
            f"no state uses constraint(s) {', '.join(unused)}: they cannot be fitted; add them "
            "to the [states] where they hold, or remove them"
        )
    states = demos.state
    present = set(states)
    same_demo = demos.demo[1:] == demos.demo[:-1]
    for name in task.constraints:
        if name not in used:
            continue
        labels = [s for s, names in task.states.items() if name in names]
        active = np.isin(states, labels)
        if not active.any():
            if not any(s in present for s in labels):
                findings.append(
                    f"constraint {name} has no samples (no sample is labelled with "
                    f"{' or '.join(map(repr, labels))}): it will not be fitted"
                )
            continue
        held = [s for s in labels if s in present]
        if all(len(task.states[s]) > 1 for s in held):
            withs = "; ".join(
                f"state {s} with {', '.join(n for n in task.states[s] if n != name)}" for s in held
            )
            held_with = f"constraint {name} is only ever held together with other contacts"
            advice = f"demonstrate {name} alone too, in a state of its own"
            if not mechanisms:
                findings.append(
                    f"{held_with} ({withs}): where they form a mechanism (as a block's two "
                    "corners on a floor and a wall do), no motion within those states "
                    f"determines it; {advice}"
                )
            elif not any(
                motion_determines(task, name, s, typical_configuration(demos.q[states == s]))
                for s in held
            ):
                findings.append(
                    f"{held_with} ({withs}), and they form a mechanism (as a block's two "
                    "corners on a floor and a wall do; checked at random geometry): no motion "
                    f"within those states determines it; {advice}"
                )
        onsets = active[1:] & ~active[:-1] & same_demo
        if not onsets.any():
            findings.append(
                f"constraint {name} is never approached in the data (each of its stretches "
                "starts a demonstration): its normal's sign cannot follow the approach "
                "side and falls back to the angle rule; record some free-space motion "
                "before each contact"
            )
    return findings


def _in_file_units(value: float, k: int, task: Task) -> str:
    if k == 2:
        return f"{value / task.angle_factor:.3g} {task.angle_unit}"
    return f"{value:.3g} m"
