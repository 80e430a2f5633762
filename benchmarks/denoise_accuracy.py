"""Accuracy of denoising on the simulated spindle task, per contact state.

Run: .venv/bin/python benchmarks/denoise_accuracy.py [--method map|nuts] [--seed 0]
    [--chains 4 --draws 300 --warmup 300 --max-tree-depth 6] [--posterior-draws 100]

Fits the task (joint mode), denoises every sample with the posterior's draws and
prints, per contact state, the RMS error in the directions the true surfaces
constrain (noise sds) of the measured and the denoised samples, the share of
(sample, constraint) pairs whose true φ at the denoised point lies within two sds,
and the samples marked 'far'; then the pooled figures.
"""

import argparse
import time


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--method", choices=["map", "nuts"], default="map")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--draws", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--max-tree-depth", type=int, default=6)
    parser.add_argument("--posterior-draws", type=int, default=100)
    args = parser.parse_args()

    import pandas as pd

    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.denoise import denoise
    from cspace_bayes.evaluation import denoising_accuracy
    from cspace_bayes.fitting import fit
    from cspace_bayes.simulate import simulate_spindle

    sim = simulate_spindle(seed=args.seed)
    demos = demonstrations_from_frame(sim.demonstrations, sim.task)
    start = time.perf_counter()
    result = fit(
        build_problem(sim.task, demos),
        args.method,
        seed=args.seed,
        chains=args.chains,
        draws=args.draws,
        warmup=args.warmup,
        max_tree_depth=args.max_tree_depth,
    )
    fitted = time.perf_counter()
    _, den = denoise(sim.task, demos, result.posterior, n_draws=args.posterior_draws)
    done = time.perf_counter()
    print(
        f"{args.method} fit {fitted - start:.0f} s, denoise {done - fitted:.1f} s "
        f"({args.posterior_draws} draws); counts {den.counts()}"
    )
    table = denoising_accuracy(sim.task, sim.truth, demos, sim.true_q, den)
    with pd.option_context("display.width", 160):
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
