"""odrpack's implicit ODR beside cspace_bayes, on the same single-surface data, over seeds.

Run: .venv/bin/python benchmarks/odr_comparison.py [--seeds 20] [--states 21 4]
    [--chains 4 --draws 500 --warmup 500]      (needs the bench extra: pip install -e .[bench])

Data: the simulated spindle task's single-contact states (default 21, h-3 alone, and
4, e-1 alone), one state at a time, so that every method sees one C-surface and the
same samples. Per noise seed:

* odrpack ``implicit-ODR`` of φ(q; b, c, d, cos α, sin α) = 0 with ``weight_x`` =
  Σ⁻¹ (the task's noise), started from the same FNS estimate as cspace_bayes; its
  estimate and its *reported* sd (``sd_beta``);
* cspace_bayes ``map`` (the posterior mode, Laplace sd);
* cspace_bayes ``nuts`` (posterior mean and sd; 4 chains × (500 + 500) by default).

Prints per state and parameter: the KCR sd at the truth, each method's RMSE, its mean
reported sd, and the share of seeds whose 90 % interval (mean ± 1.645 sd for ODR and
map, the equal-tailed interval for nuts) covers the truth.
"""

import argparse
import math
import time

import numpy as np
import pandas as pd

PARAMS = ("b", "c", "d", "angle")


def _angle(e, f):
    return math.atan2(f, e)


def _odr(model, q, noise_sd, start):
    """odrpack implicit ODR of one surface; returns (b, c, d, α) and their reported sds."""
    import jax
    import jax.numpy as jnp
    from odrpack import odr_fit

    def phi_beta(beta, x):
        params = jnp.array([beta[0], beta[1], beta[2], jnp.cos(beta[3]), jnp.sin(beta[3])])
        return model.phi(x, params)

    over_x = jax.jit(jax.vmap(phi_beta, (None, 0)))
    jac_beta = jax.jit(jax.vmap(jax.grad(phi_beta, argnums=0), (None, 0)))
    jac_x = jax.jit(jax.vmap(jax.grad(phi_beta, argnums=1), (None, 0)))
    beta0 = np.array([start[0], start[1], start[2], _angle(start[3], start[4])])
    result = odr_fit(
        lambda x, beta: np.asarray(over_x(jnp.asarray(beta), jnp.asarray(x.T))),
        q.T,
        np.zeros(len(q)),
        beta0,
        task="implicit-ODR",
        weight_x=1.0 / np.asarray(noise_sd) ** 2,
        jac_beta=lambda x, beta: np.asarray(jac_beta(jnp.asarray(beta), jnp.asarray(x.T))).T,
        jac_x=lambda x, beta: np.asarray(jac_x(jnp.asarray(beta), jnp.asarray(x.T))).T,
        maxit=200,
    )
    return np.asarray(result.beta), np.asarray(result.sd_beta), result.stopreason


def _oriented(est, truth_angle):
    """(b, c, d, α) with the normal's sign chosen nearest the truth (one line, two normals),
    and whether it was flipped. Without the samples before a contact (one state's data
    alone) the approach rule cannot run, and the fallback may pick the other sign."""
    b, c, d, alpha = est
    flipped = math.cos(alpha - truth_angle) < 0
    if flipped:
        b, alpha = -b, alpha + math.pi
    alpha = truth_angle + math.remainder(alpha - truth_angle, 2 * math.pi)
    return np.array([b, c, d, alpha]), flipped


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--states", nargs="+", default=["21", "4"])
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--draws", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=500)
    args = parser.parse_args()

    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.fitting import fit, starting_estimates
    from cspace_bayes.kcr import kcr_bound
    from cspace_bayes.posterior import initial_flat
    from cspace_bayes.problem import make_layout
    from cspace_bayes.simulate import measure, true_paths

    z90 = 1.6448536269514722
    paths = true_paths()
    rows, bounds, seconds = [], {}, {"odr": [], "map": [], "nuts": []}
    for seed in range(args.seeds):
        sim = measure(paths, seed)
        for state in args.states:
            frame = sim.demonstrations[sim.demonstrations.state.astype(str) == state]
            problem = build_problem(sim.task, demonstrations_from_frame(frame, sim.task))
            (name,) = problem.constraints
            truth = sim.truth.set_index("constraint").loc[name].to_numpy()
            true4 = np.array([*truth[:3], _angle(truth[3], truth[4])])
            if state not in bounds:
                layout = make_layout(problem)
                bound = kcr_bound(layout, initial_flat(layout, truth[None], 1.0), 1.0)
                bounds[state] = (name, np.r_[bound.sd[0, :3], bound.angle_sd[0]])
            start = starting_estimates(problem)[0]

            t = time.perf_counter()
            est, sd, stop = _odr(problem.models[0], problem.q, sim.task.noise_sd, start)
            if "convergence" not in stop.lower():
                print(f"seed {seed}, state {state}: odrpack stopped: {stop}")
            seconds["odr"].append(time.perf_counter() - t)
            results = {"odr": (_oriented(est, true4[3])[0], sd, None)}
            for method in ("map", "nuts"):
                t = time.perf_counter()
                result = fit(
                    problem,
                    method,
                    seed=seed,
                    chains=args.chains,
                    draws=args.draws,
                    warmup=args.warmup,
                )
                seconds[method].append(time.perf_counter() - t)
                p = result.params[0]
                # sd of the angle: to first order √(sd(e)² + sd(f)²) for a unit normal.
                sd4 = np.r_[result.sd[0, :3], math.hypot(result.sd[0, 3], result.sd[0, 4])]
                est4, flipped = _oriented(np.r_[p[:3], _angle(p[3], p[4])], true4[3])
                interval = None
                if method == "nuts":
                    s = result.summary().set_index("parameter")
                    lo = np.array(s.loc[["b", "c", "d"], "q05"], dtype=float)
                    hi = np.array(s.loc[["b", "c", "d"], "q95"], dtype=float)
                    if flipped:  # b changes sign with the normal
                        lo[0], hi[0] = -hi[0], -lo[0]
                    interval = (lo, hi)
                results[method] = (est4, sd4, interval)
            for method, (est4, sd4, interval) in results.items():
                for k, p in enumerate(PARAMS):
                    if interval is not None and k < 3:
                        covered = interval[0][k] <= true4[k] <= interval[1][k]
                    else:
                        covered = abs(est4[k] - true4[k]) <= z90 * sd4[k]
                    rows.append(
                        {
                            "state": state,
                            "method": method,
                            "seed": seed,
                            "parameter": p,
                            "error": est4[k] - true4[k],
                            "reported_sd": sd4[k],
                            "covered": covered,
                        }
                    )
    table = pd.DataFrame(rows)
    print(
        f"{args.seeds} seeds; mean seconds per fit: "
        + ", ".join(f"{m} {np.mean(v):.2f}" for m, v in seconds.items())
        + f" (nuts: {args.chains} chains x ({args.warmup} + {args.draws}))"
    )
    print()
    print(
        "| state (constraint) | parameter | KCR sd | method | RMSE | mean reported sd | "
        "90 % coverage |"
    )
    print("|---|---|---|---|---|---|---|")
    for state in args.states:
        name, bound = bounds[state]
        for k, p in enumerate(PARAMS):
            scale, unit = (180 / math.pi, "°") if p == "angle" else (1e3, " mm")
            for method in ("odr", "map", "nuts"):
                mask = (table.state == state) & (table.method == method)
                g = table[mask & (table.parameter == p)]
                rmse = np.sqrt(np.mean(g.error**2)) * scale
                print(
                    f"| {state} ({name}) | {p} | {bound[k] * scale:.3g}{unit} | {method} | "
                    f"{rmse:.3g}{unit} | {g.reported_sd.mean() * scale:.3g}{unit} | "
                    f"{100 * g.covered.mean():.0f} % |"
                )


if __name__ == "__main__":
    main()
