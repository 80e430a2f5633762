"""The Quick start's map fit, timed as a user runs it: cold (empty compilation cache), then warm.

Run: .venv/bin/python benchmarks/quickstart_time.py [--repeats N]

In a temporary folder: ``cspace-bayes simulate spindle --out example``, then, N times
(default 2), each with a new, empty compilation cache:

- the Quick start's command ``cspace-bayes fit example/task.toml
  example/demonstrations.csv --out … --method map`` (fit, flags, advice, files and
  report), run twice: first with the empty cache (everything is compiled), then with
  the cache the first run left (the compiled programs are read back, the functions
  traced again); the seconds are the command's wall time, the interpreter's start
  included;
- the same steps in one new process, with the library's functions that the command
  calls, each timed: the imports, reading the task and data, the fit, the result files
  and the report (cold, then warm, with another empty cache).

Prints one row per run and the medians. Nothing is written outside the temporary folder.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd


def _stages(folder: Path, out: Path) -> None:
    """In the child process: the fit command's steps, each timed; prints JSON."""
    start = time.perf_counter()
    import warnings

    from cspace_bayes.data import load_demonstrations
    from cspace_bayes.errors import FitWarning
    from cspace_bayes.fitting import fit
    from cspace_bayes.problem import build_problem
    from cspace_bayes.report import write_report
    from cspace_bayes.store import write_results
    from cspace_bayes.task import load_task

    seconds = {"imports": time.perf_counter() - start}
    mark = time.perf_counter()
    task = load_task(folder / "task.toml")
    problem = build_problem(task, load_demonstrations(folder / "demonstrations.csv", task))
    seconds["read"] = time.perf_counter() - mark
    mark = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        result = fit(problem, method="map")
    seconds["fit"] = time.perf_counter() - mark
    mark = time.perf_counter()
    out.mkdir()
    write_results(result, out)
    seconds["files"] = time.perf_counter() - mark
    mark = time.perf_counter()
    write_report(result, out / "report.html")
    seconds["report"] = time.perf_counter() - mark
    print(json.dumps(seconds))


def _command() -> list[str]:
    script = Path(sys.executable).with_name("cspace-bayes")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from cspace_bayes.cli import main; sys.exit(main())"]


def _run(args: list[str], cache: Path, cwd: Path) -> tuple[float, str]:
    env = dict(os.environ, CSPACE_BAYES_COMPILATION_CACHE=str(cache))
    start = time.perf_counter()
    out = subprocess.run(args, env=env, cwd=cwd, capture_output=True, text=True)
    if out.returncode != 0:
        last = out.stderr.strip().splitlines()[-1:] or ["(nothing on stderr)"]
        sys.exit(f"quickstart_time.py: {' '.join(args)} exited with {out.returncode}: {last[0]}")
    return time.perf_counter() - start, out.stdout


def main():
    if sys.argv[1:2] == ["--stages"]:
        _stages(Path(sys.argv[2]), Path(sys.argv[3]))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2, help="cold-then-warm pairs (default 2)")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _run([*_command(), "simulate", "spindle", "--out", "example"], tmp / "unused", tmp)
        for repeat in range(args.repeats):
            cache = tmp / f"cache-command-{repeat}"
            for run in ("cold", "warm"):
                out = f"example/results-{repeat}-{run}"
                fit = ["fit", "example/task.toml", "example/demonstrations.csv", "--out", out]
                wall, _ = _run([*_command(), *fit, "--method", "map"], cache, tmp)
                rows.append({"repeat": repeat, "run": run, "what": "command", "wall": wall})
            cache = tmp / f"cache-stages-{repeat}"
            for run in ("cold", "warm"):
                out = tmp / f"stages-{repeat}-{run}"
                child = [sys.executable, __file__, "--stages", str(tmp / "example"), str(out)]
                wall, printed = _run(child, cache, tmp)
                stages = json.loads(printed.strip().splitlines()[-1])
                rows.append({"repeat": repeat, "run": run, "what": "stages", "wall": wall} | stages)
            print(f"repeat {repeat} done", file=sys.stderr, flush=True)
    table = pd.DataFrame(rows)
    medians = table.groupby(["what", "run"]).median(numeric_only=True).drop(columns="repeat")
    print(table.to_string(index=False, na_rep="", float_format=lambda v: f"{v:.1f}"))
    print("\nmedians (seconds):")
    print(medians.to_string(na_rep="", float_format=lambda v: f"{v:.1f}"))


if __name__ == "__main__":
    main()
