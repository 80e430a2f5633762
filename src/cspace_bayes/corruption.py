"""Real demonstrations' defects, added to a simulation: label lag, glitches, misstated noise.

:func:`corrupt` takes a :class:`~cspace_bayes.simulate.SimulatedTask` and returns it
with its measured samples changed; the truth (``true_q`` and the true labels) is
unchanged, so that a fit can be measured against it:

* **label lag at transitions** (``mislabel``): at that share of the state changes
  within a demonstration, contact recognition is late: the previous state's label
  is carried 1–3 samples into the next state;
* **glitches** (``outliers``): that share of the samples is off by 1–2 cm in y and
  z and 1.5°–3° in θ, each with a random sign;
* **misstated noise** (``noise_scale``): the measurement errors are ``noise_scale``
  times those of the simulation, while the task file keeps the noise it states.

Every draw comes from ``numpy.random.default_rng([seed, 2_000_003])``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from cspace_bayes.models import COORDINATE_NAMES

__all__ = ["GLITCH", "Corrupted", "corrupt"]

#: A glitch's size: up to this in y and z (m) and in θ (rad); at least half of it.
GLITCH = (0.02, 0.02, math.radians(3.0), 0.0)

#: Label lag: how many samples (at most) the previous label is carried on.
MAX_LAG = 3


class Corrupted(NamedTuple):
    """A simulation with defects, and where they are.

    Attributes
    ----------
    sim : SimulatedTask
        ``demonstrations`` changed; ``task``, ``truth`` and ``true_q`` as before.
    true_state : numpy.ndarray of str
        The true label of every row.
    corrupted : numpy.ndarray of str
        Per row: ``""``, ``"label"``, ``"glitch"`` or ``"label glitch"``.
    """

    sim: object
    true_state: np.ndarray
    corrupted: np.ndarray


def corrupt(
    sim, *, seed: int = 0, mislabel: float = 0.0, outliers: float = 0.0, noise_scale: float = 1.0
) -> Corrupted:
    """``sim`` with label lag at a share ``mislabel`` of its transitions, glitches in a
    share ``outliers`` of its samples, and its noise ``noise_scale`` times larger.

    Examples
    --------
    >>> from cspace_bayes.simulate import simulate
    >>> sim = simulate("floor-wall")
    >>> out = corrupt(sim, mislabel=1.0, outliers=0.05, noise_scale=1.5)
    >>> sorted({part for kinds in out.corrupted for part in kinds.split()})
    ['glitch', 'label']
    >>> bool((out.true_state == sim.demonstrations.state).all())
    True
    """
    for name, value in (("mislabel", mislabel), ("outliers", outliers)):
        if not 0 <= value <= 1:
            raise ValueError(f"{name} must be a share from 0 to 1, not {value}")
    if not noise_scale > 0:
        raise ValueError(f"noise_scale must be positive, not {noise_scale}")
    rng = np.random.default_rng([seed, 2_000_003])
    frame = sim.demonstrations.copy()
    true_state = frame["state"].to_numpy(dtype=str).copy()
    demo = frame["demo"].to_numpy(dtype=str)
    measured = sim.true_q.copy()
    present = [k for k, c in enumerate(COORDINATE_NAMES) if c in frame.columns]
    measured[:, present] += noise_scale * (
        frame[[COORDINATE_NAMES[k] for k in present]].to_numpy(dtype=np.float64)
        - sim.true_q[:, present]
    )
    label = np.full(len(frame), "", dtype=object)
    glitch = np.zeros(len(frame), dtype=bool)

    state = true_state.copy()
    changes = np.flatnonzero((true_state[1:] != true_state[:-1]) & (demo[1:] == demo[:-1])) + 1
    for i in changes[rng.random(len(changes)) < mislabel]:
        lag = int(rng.integers(1, MAX_LAG + 1))
        end = i
        while end < min(i + lag, len(state)) and true_state[end] == true_state[i]:
            end += 1
        if demo[end - 1] == demo[i]:
            state[i:end] = true_state[i - 1]
            label[i:end] = "label"

    hit = rng.random(len(frame)) < outliers
    size = np.asarray(GLITCH) * rng.uniform(0.5, 1.0, size=(len(frame), 4))
    sign = rng.choice((-1.0, 1.0), size=(len(frame), 4))
    measured[hit] += (size * sign)[hit]
    glitch[hit] = True
    present = [k for k, c in enumerate(COORDINATE_NAMES) if c in frame.columns]
    frame[[COORDINATE_NAMES[k] for k in present]] = measured[:, present]
    frame["state"] = state
    corrupted = np.array(
        [
            " ".join(part for part in (lab, "glitch" if g else "") if part)
            for lab, g in zip(label, glitch, strict=True)
        ],
        dtype=object,
    )
    return Corrupted(sim._replace(demonstrations=frame), true_state, corrupted)
