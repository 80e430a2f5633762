"""The paper's TLS on the simulated spindle task, against the truth, over many seeds.

Run: .venv/bin/python benchmarks/tls_baseline.py [--seeds 20]
Prints a Markdown table (RMSE and bias per parameter, mm and degrees) for docs/tls-baseline.md.
"""

import argparse
import time

import numpy as np
import pandas as pd

from cspace_bayes import build_problem
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.simulate import measure, true_paths
from cspace_bayes.tls import fit_tls


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    paths = true_paths()
    rows = []
    start = time.perf_counter()
    for seed in range(args.seeds):
        sim = measure(paths, seed)
        problem = build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
        result = fit_tls(problem)
        truth = sim.truth.set_index("constraint").loc[list(problem.constraints)].to_numpy()
        for k, name in enumerate(problem.constraints):
            est, tru = result.params[k], truth[k]
            angle = np.degrees(
                np.angle(np.exp(1j * (np.arctan2(est[4], est[3]) - np.arctan2(tru[4], tru[3]))))
            )
            rows.append(
                {
                    "constraint": name,
                    "seed": seed,
                    "b": est[0] - tru[0],
                    "c": est[1] - tru[1],
                    "d": est[2] - tru[2],
                    "angle": angle,
                }
            )
    seconds = (time.perf_counter() - start) / args.seeds
    errors = pd.DataFrame(rows)
    rmse = errors.groupby("constraint", sort=False)[["b", "c", "d", "angle"]].agg(
        lambda x: np.sqrt(np.mean(np.square(x)))
    )
    rmse[["b", "c", "d"]] *= 1000
    print(f"TLS over {args.seeds} seeds (noise seeds 0..{args.seeds - 1}), {seconds:.2f} s per fit")
    print()
    print("| constraint | RMSE b (mm) | RMSE c (mm) | RMSE d (mm) | RMSE normal angle (°) |")
    print("|---|---|---|---|---|")
    for name, row in rmse.iterrows():
        print(f"| {name} | {row.b:.1f} | {row.c:.1f} | {row.d:.1f} | {row.angle:.2f} |")


if __name__ == "__main__":
    main()
