"""The robust likelihood's targets, measured on catalogue scenes (and the spindle).

Run: .venv/bin/python benchmarks/robustness.py OUT_DIR FIRST_SEED COUNT [--method map]
     .venv/bin/python benchmarks/robustness.py OUT_DIR 0 1 --spindle   (noise seed 0)
     .venv/bin/python benchmarks/robustness.py OUT_DIR --summary      (the pooled figures)

For each seed, the scene (``simulate_random``; ``--spindle``: ``simulate_spindle``) and
four fits with ``--method``:

- ``clean``: the plain likelihood on the clean data (the reference);
- ``clean_robust``: ``[likelihood] robust = true``, ``noise_scales = "inferred"`` on
  the clean data (the price of robustness when nothing is wrong);
- ``corrupted``: the robust fit of the data with 5 % label lag at transitions and 1 %
  glitches (``corrupt``);
- ``understated``: the robust fit of data whose noise is 1.5 times the task file's.

One CSV per scene in OUT_DIR (a rerun skips the scenes done; a process claims a scene
with a ``.claim`` file, so several processes can share the seeds: after a stopped run,
remove the claims left), then the pooled figures:

- per parameter (b, c, d, angle) of the determined constraints (KCR class): the RMSE
  of the corrupted fit over the clean fit's;
- the constraints whose b, c or d is more than 4 of its own sds from the truth, and the
  90 % coverage of b, c, d and angle, per fit;
- detection: of the corrupted samples whose true configuration is over 5 noise sds
  from its labelled state's true surfaces (label lag only: a glitch's true
  configuration is on its surfaces), and of those whose measurement is, the share
  with ``p_outlier`` >= 0.5; of the clean samples, the share with ``p_outlier`` >= 0.5;
- the inferred noise scales of the understated fit (truth 1.5);
- clean data: the robust fit's estimates from the plain fit's in the plain fit's sds,
  its sds over the plain fit's, and its time over the plain fit's.

Every fit is timed from a cold start, as a user's first fit of a data set is: the
persistent compilation cache is off in this process and JAX's in-memory caches are
cleared before each fit, so that no fit uses what an earlier one compiled (the
robust fit of clean data would otherwise reuse the plain fit's programs, and a
plain fit the programs that an earlier run of the same scene left in the cache).

Seeds from 1000 up are the validation set: report on them, tune nothing on them.
"""

import argparse
import dataclasses
import math
import os
import time
import warnings
from pathlib import Path

# Before cspace_bayes is imported, which turns the cache on.
os.environ["CSPACE_BAYES_COMPILATION_CACHE"] = "off"

import jax
import numpy as np
import pandas as pd

import cspace_bayes as cb
from cspace_bayes.calibration import kcr_classes
from cspace_bayes.catalogue import simulate_random
from cspace_bayes.corruption import corrupt
from cspace_bayes.likelihood import squared_distances
from cspace_bayes.posterior import initial_flat
from cspace_bayes.problem import make_layout
from cspace_bayes.simulate import truth_with_kcr

MISLABEL, OUTLIERS, NOISE_SCALE = 0.05, 0.01, 1.5


def _problem(task, frame):
    return cb.build_problem(task, cb.demonstrations_from_frame(frame, task))


def _scene(seed: int, spindle: bool):
    if spindle:
        from cspace_bayes.simulate import simulate_spindle

        return simulate_spindle(seed=seed)
    return simulate_random(seed)


def _timed_fit(problem, method):
    jax.clear_caches()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cb.FitWarning)
        start = time.perf_counter()
        result = cb.fit(problem, method, chains=2, draws=500, warmup=500)
        return result, time.perf_counter() - start


def _detection(sim, hit, samples) -> dict:
    """Counts of corrupted samples far from their labels' true surfaces, found or not."""
    truth = sim.truth.set_index("constraint")
    true_frame = hit.sim.demonstrations.copy()
    true_frame[["y", "z", "theta", "delta"]] = sim.true_q
    on_truth = _problem(sim.task, true_frame)
    layout = make_layout(on_truth)
    params = truth.loc[list(on_truth.constraints), ["b", "c", "d", "e", "f"]].to_numpy()
    flat = initial_flat(layout, params, 1e9)  # the truth itself (no pull-back)
    distance = np.zeros(len(true_frame))
    order = np.concatenate([s.samples for s in on_truth.states])
    rows_of = on_truth.demos.frame.index.to_numpy()
    distance[rows_of[order]] = np.sqrt(np.concatenate(squared_distances(layout, flat)))
    # And the measured configurations' (a glitch's true configuration is on its surfaces).
    measured = _problem(sim.task, hit.sim.demonstrations)
    seen = np.zeros(len(true_frame))
    order = np.concatenate([s.samples for s in measured.states])
    rows_of = measured.demos.frame.index.to_numpy()
    seen[rows_of[order]] = np.sqrt(np.concatenate(squared_distances(make_layout(measured), flat)))
    detected = samples.p_outlier.fillna(0.0).to_numpy() >= 0.5
    corrupted = hit.corrupted != ""
    far = corrupted & (distance > 5)
    far_measured = corrupted & (seen > 5)
    return {
        "far_corrupted": int(far.sum()),
        "far_detected": int((far & detected).sum()),
        "far_measured": int(far_measured.sum()),
        "far_measured_detected": int((far_measured & detected).sum()),
        "clean_samples": int((~corrupted).sum()),
        "clean_flagged": int((~corrupted & detected).sum()),
    }


def _rows(seed: int, method: str, spindle: bool = False) -> pd.DataFrame:
    sim = _scene(seed, spindle)
    kcr = truth_with_kcr(sim)
    classes = kcr_classes(kcr, sim.task.tolerance_length, sim.task.tolerance_angle)
    truth = kcr.set_index("constraint")
    robust_task = dataclasses.replace(sim.task, robust=True, noise_scales="inferred")
    hit = corrupt(sim, seed=seed, mislabel=MISLABEL, outliers=OUTLIERS)
    loud = corrupt(sim, seed=seed, noise_scale=NOISE_SCALE)
    fits = {}
    for name, task, frame in (
        ("clean", sim.task, sim.demonstrations),
        ("clean_robust", robust_task, sim.demonstrations),
        ("corrupted", robust_task, hit.sim.demonstrations),
        ("understated", robust_task, loud.sim.demonstrations),
    ):
        fits[name] = _timed_fit(_problem(task, frame), method)
    scene = {"scene": "spindle" if spindle else seed, "method": method}
    scene |= _detection(sim, hit, fits["corrupted"][0].samples)
    noise = fits["understated"][0].noise.set_index("coordinate")
    scales = noise.scale.where(noise.inferred)  # NaN: not inferred (delta without a head)
    scene |= {f"scale_{c}": float(v) for c, v in scales.items()}
    out = []
    for name, (result, seconds) in fits.items():
        estimates = result.estimates()
        sd = pd.DataFrame(result.sd, index=list(result.constraints), columns=list("bcdef"))
        status = result.flags.set_index("constraint").status
        held = {result.constraints[k] for k in result.mode.held}  # robust_mode's hold
        for c in result.constraints:
            t = truth.loc[c]
            e = estimates.loc[c]
            angle = math.atan2(e.f, e.e)
            error = (angle - math.atan2(t.f, t.e) + math.pi) % (2 * math.pi) - math.pi
            angle_sd = math.hypot(sd.loc[c, "e"], sd.loc[c, "f"])
            for p, value, err, s, k in (
                ("b", e.b, e.b - t.b, sd.loc[c, "b"], t.kcr_b),
                ("c", e.c, e.c - t.c, sd.loc[c, "c"], t.kcr_c),
                ("d", e.d, e.d - t.d, sd.loc[c, "d"], t.kcr_d),
                ("angle", angle, error, angle_sd, t.kcr_angle),
            ):
                out.append(
                    scene
                    | {
                        "fit": name,
                        "constraint": c,
                        "parameter": p,
                        "estimate": value,
                        "error": err,
                        "sd": s,
                        "kcr_sd": k,
                        "kcr_class": classes[c],
                        "status": status[c],
                        "held": c in held,
                        "seconds": seconds,
                    }
                )
    return pd.DataFrame(out)


def _summary(table: pd.DataFrame) -> None:
    z90 = 1.6448536269514722
    table = table.assign(z_own=table.error / table.sd, covered=lambda t: t.z_own.abs() <= z90)
    scenes = table.drop_duplicates("scene")
    print(f"{len(scenes)} scenes: {', '.join(map(str, scenes.scene))}")
    det = table[table.kcr_class == "determined"]
    for p, g in det.groupby("parameter"):
        rmse = {f: math.sqrt((h.error**2).mean()) for f, h in g.groupby("fit")}
        print(
            f"determined {p} ({len(g) // 4}): RMSE corrupted / clean = "
            f"{rmse['corrupted'] / rmse['clean']:.3f}, clean robust / clean = "
            f"{rmse['clean_robust'] / rmse['clean']:.3f}"
        )
    lengths = table[table.parameter.isin(["b", "c", "d"])]
    for f, g in lengths.groupby("fit"):
        worst = g.groupby(["scene", "constraint"]).z_own.apply(lambda z: z.abs().max())
        print(
            f"{f}: constraints with b, c or d > 4 own sds off: {(worst > 4).sum()} of {len(worst)}"
        )
    for f, g in table.groupby("fit"):
        print(f"90 % coverage ({f}): {g.covered.mean():.3f} of {len(g)}")
    print(
        f"corrupted samples whose true configuration is > 5 sds off its label's true "
        f"surfaces, detected: {scenes.far_detected.sum()} of {scenes.far_corrupted.sum()}; "
        f"whose measurement is: {scenes.far_measured_detected.sum()} of "
        f"{scenes.far_measured.sum()}; clean samples flagged: {scenes.clean_flagged.sum()} "
        f"of {scenes.clean_samples.sum()}"
    )
    for c in ("y", "z", "theta", "delta"):
        # Not inferred: NaN, or in files written before that column, exactly 1 (the
        # prior's centre, which an inferred scale never hits).
        v = scenes[f"scale_{c}"]
        v = v[v.notna() & (v != 1.0)]
        print(
            f"noise scale {c} (truth {NOISE_SCALE}): median {v.median():.3f}, "
            f"range {v.min():.3f}-{v.max():.3f}, within 10 %: "
            f"{(abs(v / NOISE_SCALE - 1) <= 0.1).sum()} of {len(v)}"
        )
    keys = ["scene", "constraint", "parameter"]
    plain = table[table.fit == "clean"].set_index(keys)
    robust = table[table.fit == "clean_robust"].set_index(keys).loc[plain.index]
    shift = ((robust.estimate - plain.estimate) / plain.sd).abs()
    ratio = robust.sd / plain.sd
    print(
        f"clean data, robust against plain: |estimate shift| / sd median {shift.median():.3f}, "
        f"95th pct {shift.quantile(0.95):.3f}, max {shift.max():.3f}; sd ratio median "
        f"{ratio.median():.3f}, range {ratio.min():.3f}-{ratio.max():.3f}, within 5 %: "
        f"{(abs(ratio - 1) <= 0.05).mean():.3f}"
    )
    seconds = table.drop_duplicates(["scene", "fit"]).pivot(
        index="scene", columns="fit", values="seconds"
    )
    time_ratio = seconds.clean_robust / seconds.clean
    print(f"median seconds per fit: {seconds.median().round(1).to_dict()}")
    print(
        f"clean robust / clean time: median {time_ratio.median():.2f}, max {time_ratio.max():.2f}"
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("first_seed", type=int, nargs="?")
    parser.add_argument("count", type=int, nargs="?")
    parser.add_argument("--method", default="map", choices=("map", "nuts"))
    parser.add_argument("--spindle", action="store_true", help="the spindle, not the catalogue")
    parser.add_argument("--summary", action="store_true", help="only the pooled figures")
    args = parser.parse_args()
    if not args.summary and (args.first_seed is None or args.count is None):
        parser.error("give FIRST_SEED and COUNT (the spindle's noise seeds with --spindle)")
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.summary:
        for seed in range(args.first_seed, args.first_seed + args.count):
            path = args.out / (f"spindle-{seed}.csv" if args.spindle else f"{seed}.csv")
            claim = path.with_suffix(".claim")  # taken by a process (remove it to redo)
            if path.exists():
                continue
            try:
                claim.open("x").close()
            except FileExistsError:
                continue
            rows = _rows(seed, args.method, args.spindle)
            rows.to_csv(path.with_suffix(".part"), index=False)
            path.with_suffix(".part").rename(path)
            claim.unlink()
            print(f"scene {seed} done", flush=True)
    _summary(pd.concat(pd.read_csv(p) for p in sorted(args.out.glob("*.csv"))))


if __name__ == "__main__":
    main()
