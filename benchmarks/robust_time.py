"""What the robust likelihood costs on clean data: the map fit's time with and without it.

Run: .venv/bin/python benchmarks/robust_time.py OUT_DIR FIRST_SEED COUNT
     .venv/bin/python benchmarks/robust_time.py OUT_DIR --summary

For each catalogue scene (``simulate_random(seed)``), clean, two map fits: the plain
likelihood, and ``[likelihood] robust = true``, ``noise_scales = "inferred"``. Each is
run as a user runs it, in a new process, twice: first with an empty compilation cache
(a first fit of data of this shape: everything is compiled), then with the cache the
first run left (a second fit: the compiled programs are read back, the functions
traced again). The seconds are those of ``fit`` alone (not the import, the
simulation or the files). One CSV per scene in OUT_DIR (a rerun skips the scenes
done), then the ratios robust / plain, cold and warm.

Seeds from 1000 up are the validation set: report on them, tune nothing on them.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd

KINDS = ("plain", "robust")


def _one(seed: int, kind: str) -> None:
    """In the child process: simulate, fit, print the fit's seconds as JSON."""
    import dataclasses
    import time
    import warnings

    import cspace_bayes as cb
    from cspace_bayes.catalogue import simulate_random

    sim = simulate_random(seed)
    task = sim.task
    if kind == "robust":
        task = dataclasses.replace(task, robust=True, noise_scales="inferred")
    problem = cb.build_problem(task, cb.demonstrations_from_frame(sim.demonstrations, task))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cb.FitWarning)
        start = time.perf_counter()
        cb.fit(problem, "map")
        seconds = time.perf_counter() - start
    print(json.dumps({"seconds": seconds}))


def _timed(seed: int, kind: str, cache: Path) -> float:
    env = dict(os.environ, CSPACE_BAYES_COMPILATION_CACHE=str(cache))
    out = subprocess.run(
        [sys.executable, __file__, "--one", str(seed), kind],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])["seconds"]


def _rows(seed: int) -> pd.DataFrame:
    rows = []
    for kind in KINDS:
        with tempfile.TemporaryDirectory() as cache:
            for run in ("cold", "warm"):
                seconds = _timed(seed, kind, Path(cache))
                rows.append({"scene": seed, "fit": kind, "run": run, "seconds": seconds})
    return pd.DataFrame(rows)


def _summary(table: pd.DataFrame) -> None:
    seconds = table.pivot_table(index="scene", columns=["run", "fit"], values="seconds")
    print(f"{len(seconds)} scenes: {', '.join(map(str, seconds.index))}")
    for run in ("cold", "warm"):
        plain, robust = seconds[(run, "plain")], seconds[(run, "robust")]
        ratio = robust / plain
        q1, q3 = ratio.quantile([0.25, 0.75])
        print(
            f"{run}: plain median {plain.median():.1f} s, robust {robust.median():.1f} s; "
            f"robust / plain median {ratio.median():.2f} (quartiles {q1:.2f}-{q3:.2f}, "
            f"range {ratio.min():.2f}-{ratio.max():.2f}), at most 1.3 in "
            f"{(ratio <= 1.3).sum()} of {len(ratio)}"
        )


def main():
    if sys.argv[1:2] == ["--one"]:
        _one(int(sys.argv[2]), sys.argv[3])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("first_seed", type=int, nargs="?")
    parser.add_argument("count", type=int, nargs="?")
    parser.add_argument("--summary", action="store_true", help="only the figures")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.summary:
        for seed in range(args.first_seed, args.first_seed + args.count):
            path = args.out / f"{seed}.csv"
            if path.exists():
                continue
            _rows(seed).to_csv(path, index=False)
            print(f"scene {seed} done", flush=True)
    _summary(pd.concat(pd.read_csv(p) for p in sorted(args.out.glob("*.csv"))))


if __name__ == "__main__":
    main()
