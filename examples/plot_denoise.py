"""A demonstrated path and its denoised version, with the posterior band (docs/figures/denoise.png).

Run: .venv/bin/python examples/plot_denoise.py [--demo D2]

Simulates the spindle task (seed 0), fits it with ``--method map`` (the Laplace draws
serve as the posterior), denoises every sample with 100 draws and draws one
demonstration: the y–z plane (measured, denoised, true) and y, z, theta against time
with the denoised ±2 sd band. Prints the RMSE of the measured and denoised samples
against the true path in the constrained directions.
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cspace_bayes import build_problem
from cspace_bayes.data import demonstrations_from_frame
from cspace_bayes.denoise import denoise, path_draws
from cspace_bayes.fitting import fit
from cspace_bayes.simulate import simulate_spindle

OUT = Path(__file__).resolve().parents[1] / "docs" / "figures" / "denoise.png"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--demo", default="D2")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()

    sim = simulate_spindle(seed=0)
    demos = demonstrations_from_frame(sim.demonstrations, sim.task)
    result = fit(build_problem(sim.task, demos), "map")
    _, den = denoise(sim.task, demos, result.posterior)
    path = path_draws(demos, den, args.demo)
    rows = demos.demo == args.demo
    t, measured, true = demos.t[rows], demos.q[rows], sim.true_q[rows]
    mean, sd, status = den.q[rows], den.sd[rows], den.status[rows]

    fig = plt.figure(figsize=(13, 6.5), layout="constrained")
    grid = fig.add_gridspec(3, 2, width_ratios=[1, 1.4])
    ax = fig.add_subplot(grid[:, 0])
    ax.plot(1e3 * measured[:, 0], 1e3 * measured[:, 1], ".", ms=2, color="0.6", label="measured")
    ax.plot(1e3 * true[:, 0], 1e3 * true[:, 1], "-", lw=1, color="k", label="true")
    ax.plot(1e3 * mean[:, 0], 1e3 * mean[:, 1], "-", lw=1.2, color="C1", label="denoised (mean)")
    far = status == "far"
    if far.any():
        ax.plot(1e3 * mean[far, 0], 1e3 * mean[far, 1], "x", color="C3", label="marked far")
    ax.set(xlabel="y (mm)", ylabel="z (mm)", title=f"demonstration {args.demo}, y–z plane")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)

    scale = np.array([1e3, 1e3, np.degrees(1.0)])
    for j, (name, unit) in enumerate([("y", "mm"), ("z", "mm"), ("theta", "°")]):
        axj = fig.add_subplot(grid[j, 1])
        k = scale[j]
        # Residual from the true path, so that noise and band are visible at this scale.
        axj.plot(t, k * (measured[:, j] - true[:, j]), ".", ms=2, color="0.6", label="measured")
        axj.plot(t, k * (mean[:, j] - true[:, j]), "-", lw=1, color="C1", label="denoised")
        lo, hi = mean[:, j] - 2 * sd[:, j], mean[:, j] + 2 * sd[:, j]
        axj.fill_between(
            t,
            k * (lo - true[:, j]),
            k * (hi - true[:, j]),
            color="C1",
            alpha=0.3,
            lw=0,
            label="denoised ± 2 sd (posterior)",
        )
        axj.axhline(0, color="k", lw=0.8)
        axj.set_ylabel(f"{name} − true ({unit})")
        if j == 0:
            axj.legend(loc="upper right", fontsize=8, ncol=3)
            axj.set_title(f"against time ({path.sizes['draw']} posterior draws)")
    axj.set_xlabel("t (s)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
