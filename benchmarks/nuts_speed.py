"""Where the time of a NUTS fit of the simulated spindle task goes.

Run: .venv/bin/python benchmarks/nuts_speed.py [--seed 0] [--iterations 100]
     [--max-tree-depth 6] [--xla-default] [--blocks one|auto]

Prints, for the simulated task (joint mode):

- the fixed costs: preparing the likelihood (`make_layout`), the starting
  estimates, the mode (with its compilations);
- one evaluation of the log density and its gradient, for one chain and for four
  chains vectorised (the way NUTS runs them), after compilation;
- NUTS, 4 chains vectorised, `--iterations` warm-up + `--iterations` draws at the
  given tree depth, run twice in one process: the first run includes tracing and
  compilation, the second mostly not; per leapfrog step of all four chains from
  the second run;
- the same NUTS on a standard normal of the same dimension (no data): what the
  sampler itself costs per step.

`--xla-default` removes the XLA flag that `cspace_bayes` adds on import (see
`cspace_bayes.xla_flags`), to measure XLA's defaults. Figures are in
docs/lab/2026-12-model-record.md.
"""

import argparse
import os
import time

import cspace_bayes  # noqa: F401  (float64; adds the XLA flag unless told otherwise)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--max-tree-depth", type=int, default=6)
    parser.add_argument("--xla-default", action="store_true")
    parser.add_argument(
        "--blocks",
        choices=("one", "auto"),
        default="one",
        help="one NUTS over every parameter (the default here), or the loose features in a "
        "block of their own as fit does (cspace_bayes.sampling)",
    )
    args = parser.parse_args()
    if args.xla_default:
        os.environ["XLA_FLAGS"] = ""  # JAX's backend has not started yet
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")

    import jax
    import jax.numpy as jnp
    import numpy as np
    import numpyro.distributions as dist
    from numpyro.infer import MCMC, NUTS

    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.fitting import starting_estimates
    from cspace_bayes.posterior import find_mode, initial_flat
    from cspace_bayes.problem import make_layout
    from cspace_bayes.sampling import coordinates, run_nuts, whitening
    from cspace_bayes.sampling.coordinates import log_density_y
    from cspace_bayes.simulate import simulate_spindle

    sim = simulate_spindle(seed=args.seed)
    problem = build_problem(sim.task, demonstrations_from_frame(sim.demonstrations, sim.task))
    scale = problem.task.length_scale
    rows = []

    def clock(label, fn):
        start = time.perf_counter()
        out = jax.block_until_ready(fn())
        rows.append((label, time.perf_counter() - start))
        print(f"{label}: {rows[-1][1]:.2f} s", flush=True)
        return out

    layout = clock("make_layout", lambda: make_layout(problem, "joint"))
    start = clock("starting estimates", lambda: starting_estimates(problem))
    flat = initial_flat(layout, start, scale)
    mode = clock("mode (compilation included)", lambda: find_mode(layout, flat, scale))
    white = whitening(coordinates(layout, mode), (np.arange(layout.size),), scale)

    def potential(z, layout, white):
        return -log_density_y(layout, white.y0 + white.chols[0] @ z, white.frame, scale)

    one = jax.jit(jax.value_and_grad(potential))
    four = jax.jit(jax.vmap(jax.value_and_grad(potential), in_axes=(0, None, None)))
    for label, fn, z in [
        ("1 chain", one, jnp.zeros(layout.size)),
        ("4 chains", four, jnp.zeros((4, layout.size))),
    ]:
        jax.block_until_ready(fn(z, layout, white))
        n = 200
        t = time.perf_counter()
        for i in range(n):
            out = fn(z + 1e-9 * i, layout, white)
        jax.block_until_ready(out)
        print(f"log density and gradient, {label}: {(time.perf_counter() - t) / n * 1e3:.2f} ms")

    it = args.iterations
    for run in ("first", "second"):
        t = time.perf_counter()
        samples = run_nuts(
            layout,
            mode,
            scale,
            seed=args.seed + (run == "second"),
            chains=4,
            draws=it,
            warmup=it,
            max_tree_depth=args.max_tree_depth,
            loose=None if args.blocks == "auto" else (),
        )
        wall = time.perf_counter() - t
        lockstep = int(samples.stats["n_steps"].max(axis=0).sum())
        print(
            f"NUTS {run} run, 4 x ({it} + {it}), depth {args.max_tree_depth}: {wall:.1f} s, "
            f"{lockstep} lockstep leapfrog steps (mean per chain "
            f"{samples.stats['n_steps'].mean():.1f}), {wall / lockstep * 1e3:.2f} ms per step",
            flush=True,
        )

    def normal_model():
        import numpyro

        numpyro.sample("z", dist.Normal(jnp.zeros(layout.size), 1.0).to_event(1))

    for run in ("first", "second"):
        mcmc = MCMC(
            NUTS(normal_model, dense_mass=True, max_tree_depth=args.max_tree_depth),
            num_warmup=it,
            num_samples=it,
            num_chains=4,
            chain_method="vectorized",
            progress_bar=False,
        )
        t = time.perf_counter()
        mcmc.run(jax.random.PRNGKey(args.seed), extra_fields=("num_steps",))
        steps = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["num_steps"])
        wall = time.perf_counter() - t
        lockstep = int(steps.max(axis=0).sum())
        print(
            f"NUTS on N(0, I_{layout.size}), {run} run: {wall:.1f} s, {lockstep} lockstep "
            f"steps, {wall / lockstep * 1e3:.3f} ms per step",
            flush=True,
        )


if __name__ == "__main__":
    main()
