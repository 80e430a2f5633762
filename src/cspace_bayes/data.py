"""Demonstration data: one row per sample, ``demo, t, state, y, z, theta, delta``.

:func:`load_demonstrations` reads CSV or Parquet with pandas, checks every row
against the task and returns :class:`Demonstrations`, whose ``q`` array is in
radians. Bad input is an :class:`~cspace_bayes.errors.InputError` that names the
file, the row and the column.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from cspace_bayes.errors import InputError
from cspace_bayes.task import Task

__all__ = ["Demonstrations", "demonstrations_from_frame", "load_demonstrations"]

REQUIRED_COLUMNS = ("demo", "t", "state", "y", "z", "theta")
NUMERIC_COLUMNS = ("t", "y", "z", "theta", "delta")

#: |theta| above this many radians is taken for a file written in degrees.
THETA_LIMIT_RAD = 4 * math.pi


@dataclass(frozen=True)
class Demonstrations:
    """Validated demonstration samples, ordered by ``demo`` then ``t``.

    Attributes
    ----------
    frame : pandas.DataFrame
        The rows as read (file units, extra columns kept), in sample order, with
        ``state`` and ``demo`` as text. Its index is the 0-based data row of the file.
    q : numpy.ndarray, shape (n, 4)
        ``(y, z, theta, delta)`` per sample, ``theta`` in radians; ``delta`` is 0
        where the file has no ``delta`` column.
    has_delta : bool
        Whether the file had a ``delta`` column.
    source : str
        The file, for messages.
    """

    frame: pd.DataFrame
    q: np.ndarray
    has_delta: bool
    source: str = field(default="<data>", compare=False)

    @property
    def state(self) -> np.ndarray:
        """State label per sample (text)."""
        return self.frame["state"].to_numpy(dtype=str)

    @property
    def demo(self) -> np.ndarray:
        """Demonstration name per sample (text)."""
        return self.frame["demo"].to_numpy(dtype=str)

    @property
    def t(self) -> np.ndarray:
        """Time per sample, seconds."""
        return self.frame["t"].to_numpy(dtype=np.float64)

    def __len__(self) -> int:
        return self.q.shape[0]


def _row(source, index):
    line = f" (line {index + 2})" if source.lower().endswith(".csv") else ""
    return f"{source}: data row {index + 1}{line}"


def _read_table(path: Path, source: str) -> pd.DataFrame:
    if not path.exists():
        raise InputError(f"{source}: no such file; check the path of the demonstration data")
    suffix = path.suffix.lower()
    try:
        if suffix in (".parquet", ".pq"):
            frame = pd.read_parquet(path)
        elif suffix in (".csv", ".txt"):
            frame = pd.read_csv(path, dtype={"demo": str, "state": str}, skipinitialspace=True)
        else:
            raise InputError(
                f"{source}: unknown file type {suffix!r}; give a .csv or .parquet file"
            )
    except pd.errors.EmptyDataError:
        raise InputError(
            f"{source}: the file is empty; it needs a header `demo,t,state,y,z,theta,delta` "
            "and one row per sample"
        ) from None
    except (pd.errors.ParserError, UnicodeDecodeError, OSError, ValueError) as err:
        if isinstance(err, InputError):
            raise
        raise InputError(
            f"{source}: cannot be read as {suffix[1:]} ({err}); fix the file"
        ) from None
    frame.columns = [str(c).strip() for c in frame.columns]
    return frame


def _as_text_labels(column: pd.Series) -> pd.Series:
    """Labels as text: ``27``, ``27.0`` and ``"27"`` are the same state."""
    if pd.api.types.is_numeric_dtype(column) and not pd.api.types.is_bool_dtype(column):
        values = column.to_numpy(dtype=np.float64)
        if np.all(np.isfinite(values)) and np.all(values == np.round(values)):
            return pd.Series(values.astype(np.int64).astype(str), index=column.index)
    return column.astype("string").str.strip().astype(object)


def demonstrations_from_frame(frame: pd.DataFrame, task: Task, source: str = "<data>"):
    """Validate a table of samples against ``task`` (see :func:`load_demonstrations`)."""
    if len(frame) == 0:
        raise InputError(f"{source}: the file has a header but no rows; add the samples")
    columns = list(frame.columns)
    for name in REQUIRED_COLUMNS:
        if name not in columns:
            close = difflib.get_close_matches(name, columns, n=1)
            hint = f"rename column {close[0]!r} to {name!r}" if close else f"add a column {name!r}"
            raise InputError(
                f"{source}: column {name!r} is missing "
                f"(found {', '.join(map(repr, columns))}); {hint}"
            )
    has_delta = "delta" in columns
    frame = frame.reset_index(drop=True).copy()

    for name in ("demo", "state"):
        missing = frame[name].isna().to_numpy()
        if missing.any():
            i = int(np.argmax(missing))
            raise InputError(
                f"{_row(source, i)}: column {name!r} is empty; give every sample a {name}"
            )
        frame[name] = _as_text_labels(frame[name])

    for name in NUMERIC_COLUMNS:
        if name not in columns:
            continue
        numeric = pd.to_numeric(frame[name], errors="coerce")
        bad_text = numeric.isna() & frame[name].notna()
        if bad_text.any():
            i = int(np.argmax(bad_text.to_numpy()))
            raise InputError(
                f"{_row(source, i)}: column {name!r} holds {frame[name].iloc[i]!r}, not a number; "
                "write a decimal number"
            )
        values = numeric.to_numpy(dtype=np.float64)
        finite = np.isfinite(values)
        if not finite.all():
            i = int(np.argmax(~finite))
            raise InputError(
                f"{_row(source, i)}: column {name!r} is {values[i]} (not finite); "
                "remove the sample or mend the value"
            )
        frame[name] = values

    unknown = ~frame["state"].isin(list(task.states))
    if unknown.any():
        i = int(np.argmax(unknown.to_numpy()))
        labels = sorted(set(frame.loc[unknown, "state"]))
        raise InputError(
            f"{_row(source, i)}: state {frame['state'].iloc[i]!r} is not defined in the task's "
            f"[states] (undefined here: {', '.join(map(repr, labels))}); add it to [states] "
            "or correct the label"
        )

    repeated = frame.duplicated(["demo", "t"], keep="first").to_numpy()
    if repeated.any():
        i = int(np.argmax(repeated))
        same = (frame["demo"] == frame["demo"].iloc[i]) & (frame["t"] == frame["t"].iloc[i])
        first = int(np.argmax(same.to_numpy()))
        raise InputError(
            f"{_row(source, i)}: demo {frame['demo'].iloc[i]!r} has a sample at "
            f"t = {frame['t'].iloc[i]:g} already ({_row(source, first).split(': ', 1)[1]}); "
            "remove the repeated row, or give each sample its own time"
        )

    theta = frame["theta"].to_numpy() * task.angle_factor
    too_big = np.abs(theta) > THETA_LIMIT_RAD
    if too_big.any():
        i = int(np.argmax(too_big))
        fix = (
            'the angles look like degrees: set angle_unit = "deg" in the task file'
            if task.angle_unit == "rad"
            else "check the theta column"
        )
        raise InputError(
            f"{_row(source, i)}: theta = {frame['theta'].iloc[i]} {task.angle_unit} is outside "
            f"±4π rad; {fix}"
        )

    if not has_delta:
        states_present = set(frame["state"])
        for label in states_present:
            head = [n for n in task.states[label] if task.constraints[n].model.uses_head]
            if head:
                i = int(np.argmax((frame["state"] == label).to_numpy()))
                raise InputError(
                    f"{_row(source, i)}: state {label!r} holds head constraint {head[0]!r} but the "
                    "data have no 'delta' column; add the head compression as column 'delta'"
                )

    frame = frame.sort_values(["demo", "t"], kind="stable")
    q = np.column_stack(
        [
            frame["y"].to_numpy(dtype=np.float64),
            frame["z"].to_numpy(dtype=np.float64),
            frame["theta"].to_numpy(dtype=np.float64) * task.angle_factor,
            frame["delta"].to_numpy(dtype=np.float64) if has_delta else np.zeros(len(frame)),
        ]
    )
    return Demonstrations(frame=frame, q=q, has_delta=has_delta, source=source)


def load_demonstrations(path, task: Task) -> Demonstrations:
    """Read demonstration samples from CSV or Parquet and check them against ``task``.

    Parameters
    ----------
    path : str or path-like
        ``.csv`` or ``.parquet``; columns ``demo, t, state, y, z, theta`` and,
        when a head constraint is used, ``delta``. Extra columns are kept but unused.
    task : Task
        The task the data belong to; its ``angle_unit`` applies to ``theta``.

    Returns
    -------
    Demonstrations

    Raises
    ------
    InputError
        For an empty or unreadable file, a missing column, a value that is not a
        finite number, a state the task does not define, two samples of one
        demonstration at the same ``t``, ``theta`` beyond ±4π rad, or a head
        constraint without ``delta``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from cspace_bayes.simulate import simulate
    >>> sim = simulate("floor-wall")
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "data.csv"
    >>> sim.demonstrations.to_csv(path, index=False)
    >>> demos = load_demonstrations(path, sim.task)
    >>> len(demos.q), sorted(str(s) for s in set(demos.state))
    (324, ['2', '8', '9'])
    """
    source = str(path)
    return demonstrations_from_frame(_read_table(Path(path), source), task, source)
