"""The naive latent-variable numpyro model against the integrated-out likelihood, on one surface.

Run: .venv/bin/python benchmarks/naive_latent.py [--seed 0] [--draws 500] [--warmup 500]

Data: the simulated spindle task's state 21 (h-3 alone, body vertex h on environment
edge 3; 720 samples at 120 Hz). Two posteriors of h-3's (b, c, d, alpha), 2 chains each:

* naive: one latent true configuration per sample, (ȳ_i, θ̄_i, z̄_i) with z̄_i on the
  surface by construction, y_i, z_i, θ_i ~ N(true, Σ); flat priors on the latents, the
  same N(0, L²) priors on b, c, d and a uniform angle;
* integrated: cspace_bayes's first-order likelihood (latents integrated out), NUTS in
  Laplace-whitened coordinates from the mode (``fit(..., "nuts")``).

Prints wall time, the smallest bulk ESS over b, c, d, e, f, max R-hat, and ESS per second.
"""

import argparse
import time

import numpy as np


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--draws", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=500)
    args = parser.parse_args()

    import arviz as az
    import jax
    import jax.numpy as jnp
    import numpyro
    import numpyro.distributions as dist

    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.fitting import fit
    from cspace_bayes.simulate import simulate_spindle

    sim = simulate_spindle(seed=args.seed)
    frame = sim.demonstrations[sim.demonstrations.state.astype(str) == "21"]
    demos = demonstrations_from_frame(frame, sim.task)
    problem = build_problem(sim.task, demos)
    q = jnp.asarray(problem.q)
    sd = jnp.asarray(sim.task.noise_sd)
    scale = sim.task.length_scale

    def naive(q):
        b = numpyro.sample("b", dist.Normal(0, scale))
        c = numpyro.sample("c", dist.Normal(0, scale))
        d = numpyro.sample("d", dist.Normal(0, scale))
        alpha = numpyro.sample("alpha", dist.Uniform(0.0, jnp.pi))  # edge normal, one per line
        n = q.shape[0]
        y = numpyro.sample("y_true", dist.ImproperUniform(dist.constraints.real, (), (n,)))
        theta = numpyro.sample("theta_true", dist.ImproperUniform(dist.constraints.real, (), (n,)))
        e, f = jnp.cos(alpha), jnp.sin(alpha)
        # body_vertex_edge: (e, f)·(A + R(θ)(c, d)) = b, solved for z.
        px = c * jnp.cos(theta) - d * jnp.sin(theta)
        pz = c * jnp.sin(theta) + d * jnp.cos(theta)
        z = (b - e * (y + px)) / f - pz
        numpyro.sample("y", dist.Normal(y, sd[0]), obs=q[:, 0])
        numpyro.sample("z", dist.Normal(z, sd[1]), obs=q[:, 1])
        numpyro.sample("theta", dist.Normal(theta, sd[2]), obs=q[:, 2])

    mcmc = numpyro.infer.MCMC(
        numpyro.infer.NUTS(naive),
        num_warmup=args.warmup,
        num_samples=args.draws,
        num_chains=2,
        chain_method="vectorized",
        progress_bar=False,
    )
    init = {
        "b": jnp.full(2, 0.3),
        "c": jnp.full(2, 0.5),
        "d": jnp.zeros(2),
        "alpha": jnp.full(2, jnp.pi / 2),
        "y_true": jnp.tile(q[:, 0], (2, 1)),
        "theta_true": jnp.tile(q[:, 2], (2, 1)),
    }
    start = time.perf_counter()
    mcmc.run(jax.random.PRNGKey(args.seed), q, init_params=init)
    samples = mcmc.get_samples(group_by_chain=True)
    jax.block_until_ready(samples)
    naive_seconds = time.perf_counter() - start
    alpha = samples["alpha"]
    tree = az.from_dict(
        {
            "posterior": {
                "b": np.asarray(samples["b"]),
                "c": np.asarray(samples["c"]),
                "d": np.asarray(samples["d"]),
                "e": np.asarray(jnp.cos(alpha)),
                "f": np.asarray(jnp.sin(alpha)),
            }
        }
    )
    naive_table = az.summary(tree, round_to="none")

    start = time.perf_counter()
    result = fit(problem, "nuts", chains=2, draws=args.draws, warmup=args.warmup, seed=args.seed)
    ours_seconds = time.perf_counter() - start
    ours = result.summary()

    truth = sim.truth.set_index("constraint").loc["h-3"]
    print(
        f"h-3 alone, {len(q)} samples, 2 chains × ({args.warmup} + {args.draws}), seed {args.seed}"
    )
    print(f"truth b c d = {truth.b:.4f} {truth.c:.4f} {truth.d:.4f}")
    rows = [
        (
            "naive latent",
            naive_seconds,
            naive_table["ess_bulk"].min(),
            naive_table["r_hat"].max(),
            naive_table["mean"].loc[["b", "c", "d"]].to_numpy(),
        ),
        (
            "integrated (cspace_bayes)",
            ours_seconds,
            ours["ess_bulk"].min(),
            ours["r_hat"].max(),
            ours.set_index("parameter")["mean"].loc[["b", "c", "d"]].to_numpy(),
        ),
    ]
    print("| model | wall (s) | min bulk ESS | max R-hat | ESS/s | mean b, c, d (m) |")
    print("|---|---|---|---|---|---|")
    for name, seconds, ess, rhat, mean in rows:
        print(
            f"| {name} | {seconds:.1f} | {ess:.0f} | {rhat:.3f} | {ess / seconds:.2f} | "
            + ", ".join(f"{v:.4f}" for v in mean)
            + " |"
        )


if __name__ == "__main__":
    main()
