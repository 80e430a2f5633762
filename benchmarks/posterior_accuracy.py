"""Accuracy of the posterior against the KCR bound and the paper's TLS, on the simulated task.

Run: .venv/bin/python benchmarks/posterior_accuracy.py [--seeds 20] [--method map|nuts]
    [--mode joint|independent] [--chains 4 --draws 1000 --warmup 1000 --max-tree-depth 10]
    [--chain-method parallel|vectorized]
    [--only 3,17] [--save rows.csv]  (rows written after every seed; --from-csv rows.csv
    prints them)

For each noise seed (one set of true paths): fit, compare with truth.csv. Prints per
constraint: RMSE of the estimate (b, c, d in mm; the normal angle in degrees) beside
the KCR sd at the truth and TLS's RMSE; the share of 90 % intervals covering the
truth; the mean wall time per fit (compilation included); for nuts also the median
over seeds of the largest R-hat and of the smallest bulk ESS of (b, c, d, e, f), of
that ESS per second of the whole fit, and of the divergent transitions per fit (of the
main block, and of the block of loose features: cspace_bayes.sampling); how
many seeds' mode searches ran again because a state was misfit or beyond the noise
(cspace_bayes.misfit) or two surfaces of a state were one (cspace_bayes.dependence),
and the largest mean squared distance of a state.
"""

import argparse
import math
import sys
import time

import numpy as np
import pandas as pd


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--method", choices=["map", "nuts"], default="map")
    parser.add_argument("--mode", choices=["joint", "independent"], default="joint")
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--draws", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=1000)
    parser.add_argument("--max-tree-depth", type=int, default=10)
    parser.add_argument(
        "--chain-method",
        choices=["parallel", "vectorized"],
        default="parallel",
        help="as the command line's: chains spread over the cores (default) or on one",
    )
    parser.add_argument("--only", help="comma-separated seeds to run instead of 0..seeds-1")
    parser.add_argument("--save", help="CSV to write the per-seed rows to, after every seed")
    parser.add_argument("--from-csv", help="print the table of rows saved by --save; no fitting")
    args = parser.parse_args()
    if args.chain_method == "parallel":  # before JAX starts, as the command line does
        from cspace_bayes.xla_flags import spread_over_cores

        spread_over_cores(args.chains)

    import jax

    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.fitting import fit
    from cspace_bayes.kcr import kcr_bound
    from cspace_bayes.posterior import initial_flat
    from cspace_bayes.problem import make_layout
    from cspace_bayes.simulate import measure, true_paths
    from cspace_bayes.tls import fit_tls

    paths = true_paths()
    sim = measure(paths, 0)
    problem = build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
    truth = sim.truth.set_index("constraint").loc[list(problem.constraints)].to_numpy()
    layout = make_layout(problem, args.mode)
    bound = kcr_bound(layout, initial_flat(layout, truth, 1.0), 1.0)
    if args.from_csv:
        saved = pd.read_csv(args.from_csv)
        if saved["r_hat"].notna().any():  # only NUTS fits have R-hat
            args.method = "nuts"
        print_table(saved, bound, args)
        return
    rows = []
    seeds = [int(x) for x in args.only.split(",")] if args.only else range(args.seeds)
    for seed in seeds:
        sim = measure(paths, seed)
        problem = build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
        truth = sim.truth.set_index("constraint").loc[list(problem.constraints)].to_numpy()
        start = time.perf_counter()
        result = fit(
            problem,
            args.method,
            sharing=args.mode,
            seed=seed,
            chains=args.chains,
            draws=args.draws,
            warmup=args.warmup,
            max_tree_depth=args.max_tree_depth,
            chain_method=args.chain_method,
        )
        seconds = time.perf_counter() - start
        divergent = loose_divergent = 0
        loose = ""
        if args.method == "nuts":
            stats = result.posterior["sample_stats"]
            divergent = int(stats["diverging"].sum())
            if "loose_diverging" in stats:
                loose_divergent = int(stats["loose_diverging"].sum())
            loose = result.posterior["posterior"].attrs.get("loose_constraints", "")
        tls = fit_tls(problem)
        summary = result.summary()
        for k, name in enumerate(problem.constraints):
            est, tru, base = result.params[k], truth[k], tls.params[k]
            sub = summary[summary.constraint == name].set_index("parameter")
            row = {"constraint": name, "seed": seed, "seconds": seconds, "divergent": divergent}
            row["loose_divergent"], row["loose_constraints"] = loose_divergent, loose
            row["mode_search"] = result.mode.message
            fitness = result.state_fit
            row["worst_mean_d2"] = fitness.mean_d2.max()
            row["misfit_states"] = " ".join(fitness.state[fitness.misfit])
            for j, p in enumerate("bcd"):
                row[p] = est[j] - tru[j]
                row[f"tls_{p}"] = base[j] - tru[j]
                row[f"cover_{p}"] = sub.loc[p, "q05"] <= tru[j] <= sub.loc[p, "q95"]
                row[f"sd_{p}"] = sub.loc[p, "sd"]
            angle = math.atan2(est[4], est[3]) - math.atan2(tru[4], tru[3])
            row["angle"] = math.degrees(math.remainder(angle, 2 * math.pi))
            row["r_hat"] = sub["r_hat"].max()
            row["ess_bulk"] = sub["ess_bulk"].min()
            rows.append(row)
        print(
            f"seed {seed}: {seconds:.1f} s, {divergent} divergent"
            + (f", {loose_divergent} in the loose block ({loose})" if loose else ""),
            file=sys.stderr,
            flush=True,
        )
        if args.save:
            pd.DataFrame(rows).to_csv(args.save, index=False)
        # Every NUTS run leaves its compiled sampler in JAX's caches (about 3,200
        # memory maps and 150-270 MB each here); without this, seed 16's compilation
        # failed at the kernel's limit of 65,530 maps. Each fit then compiles afresh,
        # as a run of the command line does.
        jax.clear_caches()
    print_table(pd.DataFrame(rows), bound, args)


def print_table(errors, bound, args):
    by = errors.groupby("constraint", sort=False)
    seeds = errors.seed.nunique()
    seconds = errors.groupby("seed").seconds.first()
    print(
        f"{args.method} ({args.mode}) over {seeds} seeds; mean {seconds.mean():.1f} s per "
        "fit (compilation included)"
    )
    if args.method == "nuts":
        divergent = errors.groupby("seed").divergent.first()
        print(
            f"{args.chains} chains x ({args.warmup} warm-up + {args.draws} draws), max tree depth "
            f"{args.max_tree_depth}, chains {args.chain_method}; divergent transitions per fit: "
            f"median {divergent.median():.0f}"
            f", max {divergent.max()}"
        )
        if "loose_divergent" in errors:
            per_seed = errors.groupby("seed").first()
            sets = per_seed.loose_constraints.fillna("").value_counts()
            print(
                "sampled in a block of their own: "
                + "; ".join(f"{s or 'none'} ({n} seeds)" for s, n in sets.items())
                + "; divergent transitions there per fit: median "
                f"{per_seed.loose_divergent.median():.0f}, max {per_seed.loose_divergent.max()}"
            )
    if "misfit_states" in errors:
        per_seed = errors.groupby("seed").first()
        restarted = per_seed.mode_search.str.contains(r"\(misfit ").sum()
        beyond = per_seed.mode_search.str.contains(r"(?:\(|; )beyond the noise").sum()
        parted = per_seed.mode_search.str.contains(r"(?:\(|; )dependent ").sum()
        misfit = per_seed.misfit_states.map(lambda v: isinstance(v, str) and v != "").sum()
        print(
            f"mode searched again: {restarted} seeds for a misfit state, {beyond} for a "
            f"state only a little beyond the noise (cspace_bayes.misfit.unexplained), "
            f"{parted} for two "
            f"surfaces of a state made one (cspace_bayes.dependence); a state still misfit: "
            f"{misfit} seeds; largest mean squared distance of a state: median "
            f"{per_seed.worst_mean_d2.median():.2f}, max {per_seed.worst_mean_d2.max():.2f}"
        )
    print()
    nuts = args.method == "nuts"
    with_sd = "sd_b" in errors
    extra = (" RMS error/sd b, c, d |" if with_sd else "") + (
        " R-hat max | ESS bulk min | ESS/s |" if nuts else ""
    )
    print(
        "| constraint | RMSE b / KCR / TLS (mm) | RMSE c / KCR / TLS (mm) | "
        f"RMSE d / KCR / TLS (mm) | RMSE angle / KCR (°) | 90 % coverage b, c, d |{extra}"
    )
    print("|---|---|---|---|---|---|" + "---|" * extra.count("|"))
    for k, (name, g) in enumerate(by):
        cells = []
        for j, p in enumerate("bcd"):
            rmse = 1e3 * np.sqrt(np.mean(g[p] ** 2))
            tls = 1e3 * np.sqrt(np.mean(g[f"tls_{p}"] ** 2))
            cells.append(f"{rmse:.2f} / {1e3 * bound.sd[k, j]:.2f} / {tls:.0f}")
        angle = f"{np.sqrt(np.mean(g['angle'] ** 2)):.3f} / {math.degrees(bound.angle_sd[k]):.3f}"
        cover = ", ".join(f"{100 * g[f'cover_{p}'].astype(bool).mean():.0f}%" for p in "bcd")
        if with_sd:
            z = [np.sqrt(np.mean((g[p] / g[f"sd_{p}"]) ** 2)) for p in "bcd"]
            cover += " | " + ", ".join(f"{v:.2f}" for v in z)
        if nuts:
            per_second = (g.ess_bulk / g.seconds).median()
            cover += f" | {g.r_hat.median():.3f} | {g.ess_bulk.median():.0f} | {per_second:.2f}"
        print(f"| {name} | {' | '.join(cells)} | {angle} | {cover} |")


if __name__ == "__main__":
    main()
