"""Demonstration files: CSV and Parquet, labels as text, and each kind of bad input."""

import numpy as np
import pandas as pd
import pytest

from cspace_bayes import InputError, build_problem, load_demonstrations, load_task
from tests.helpers import good, write


@pytest.fixture
def task(tmp_path):
    return load_task(write(tmp_path, good()))


def frame(n=12):
    t = np.arange(n) / 120.0
    return pd.DataFrame(
        {
            "demo": "D1",
            "t": t,
            "state": ["2"] * 2 + ["27"] * 5 + ["54"] * (n - 7),
            "y": 0.1 + t,
            "z": 0.2 + 0.0 * t,
            "theta": 0.1 * np.sin(t),
            "delta": 0.001 + 0.0 * t,
            "note": "extra columns are ignored",
        }
    )


def load_frame(tmp_path, task, df, name="demo.csv"):
    path = tmp_path / name
    if name.endswith(".parquet"):
        df.to_parquet(path)
    else:
        df.to_csv(path, index=False)
    return load_demonstrations(path, task)


def test_csv_and_parquet_read_the_same(tmp_path, task):
    a = load_frame(tmp_path, task, frame())
    b = load_frame(tmp_path, task, frame(), "demo.parquet")
    np.testing.assert_array_equal(a.q, b.q)
    assert list(a.state) == list(b.state)
    assert a.has_delta


def test_integer_state_labels_match_text_keys(tmp_path, task):
    df = frame()
    df["state"] = df["state"].astype(int)
    demos = load_frame(tmp_path, task, df, "demo.parquet")
    assert set(demos.state) == {"2", "27", "54"}


def test_degrees_in_data(tmp_path):
    task = load_task(write(tmp_path, good("deg")))
    df = frame()
    df["theta"] = 30.0
    demos = load_frame(tmp_path, task, df)
    np.testing.assert_allclose(demos.q[:, 2], np.radians(30.0))


def test_samples_are_ordered_by_demo_and_time(tmp_path, task):
    df = frame().iloc[::-1]
    demos = load_frame(tmp_path, task, df)
    assert np.all(np.diff(demos.t) > 0)


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            lambda df: df.rename(columns={"theta": "theat"}),
            r"column 'theta' is missing .*; rename column 'theat' to 'theta'",
        ),
        (lambda df: df.drop(columns="z"), r"column 'z' is missing .*; add a column 'z'"),
        (
            lambda df: df.assign(y=df.y.where(df.index != 4, np.nan)),
            r"data row 5 \(line 6\): column 'y' is nan \(not finite\)",
        ),
        (
            lambda df: df.assign(z=df.z.where(df.index != 3, np.inf)),
            r"data row 4 \(line 5\): column 'z' is inf \(not finite\)",
        ),
        (
            lambda df: df.assign(state=df.state.where(df.index != 6, "99")),
            r"data row 7 \(line 8\): state '99' is not defined in the task's \[states\]",
        ),
        (
            lambda df: df.assign(theta=df.theta.where(df.index != 2, 45.0)),
            r"data row 3 \(line 4\): theta = 45.0 rad is outside ±4π rad; .*angle_unit = \"deg\"",
        ),
        (
            lambda df: df.drop(columns="delta"),
            r"state '54' holds head constraint 'd-16' but the data have no 'delta' column",
        ),
        (
            lambda df: df.assign(y=df.y.astype(object).where(df.index != 1, "abc")),
            r"data row 2 \(line 3\): column 'y' holds 'abc', not a number",
        ),
        (lambda df: df.iloc[:0], r"the file has a header but no rows"),
    ],
)
def test_bad_data_gets_one_clear_message(tmp_path, task, change, expected):
    with pytest.raises(InputError, match=expected) as info:
        load_frame(tmp_path, task, change(frame()))
    assert "demo.csv" in str(info.value)


def test_empty_data_file(tmp_path, task):
    path = tmp_path / "empty.csv"
    path.write_text("")
    with pytest.raises(InputError, match=r"empty\.csv: the file is empty"):
        load_demonstrations(path, task)


def test_delta_may_be_left_out_without_head_constraints(tmp_path, task):
    df = frame().drop(columns="delta")
    df["state"] = ["2"] * 2 + ["27"] * 10
    demos = load_frame(tmp_path, task, df)
    assert not demos.has_delta
    np.testing.assert_array_equal(demos.q[:, 3], 0.0)


def test_constraint_with_too_few_samples(tmp_path, task):
    df = frame()
    df["state"] = ["2"] * 2 + ["27"] * 8 + ["54"] * 2  # d-16 holds in 2 samples only
    demos = load_frame(tmp_path, task, df)
    with pytest.raises(
        InputError,
        match=r"constraint 'd-16' has 2 sample\(s\) in its data set "
        r"\(states 54\), fewer than its 5 parameters",
    ):
        build_problem(task, demos)
