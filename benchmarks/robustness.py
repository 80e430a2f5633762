"""The robust likelihood's targets, measured on catalogue scenes with label lag and glitches.

Run: .venv/bin/python benchmarks/robustness.py OUT_DIR FIRST_SEED COUNT [--method map]

For each seed: the scene (``simulate_random``), corrupted with 5 % label lag at
transitions and 1 % glitches (``corrupt``); a plain map fit of the clean data (the
reference), and a robust map fit of the corrupted data (``[likelihood] robust = true``,
``noise_scales = "inferred"``). One CSV per scene in OUT_DIR (a rerun skips the scenes
done), then the pooled figures:

- per parameter (b, c, d, angle) of the determined constraints (KCR class): the RMSE
  of the robust fit over the clean fit's;
- the share of constraints whose b, c or d is more than 4 of its own sds from the
  truth, and the 90 % coverage of b, c, d and angle;
- detection: of the corrupted samples whose true configuration is over 5 noise sds
  from its labelled state's true surfaces (label lag only: a glitch's true
  configuration is on its surfaces), and of those whose measurement is, the share
  with ``p_outlier`` >= 0.5; of the clean samples, the share with ``p_outlier`` >= 0.5.

Seeds from 1000 up are the validation set: report on them, tune nothing on them.
"""

import argparse
import dataclasses
import math
import time
import warnings
from pathlib import Path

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

MISLABEL, OUTLIERS = 0.05, 0.01


def _problem(task, frame):
    return cb.build_problem(task, cb.demonstrations_from_frame(frame, task))


def _rows(seed: int, method: str) -> pd.DataFrame:
    sim = simulate_random(seed)
    kcr = truth_with_kcr(sim)
    classes = kcr_classes(kcr, sim.task.tolerance_length, sim.task.tolerance_angle)
    truth = kcr.set_index("constraint")
    hit = corrupt(sim, seed=seed, mislabel=MISLABEL, outliers=OUTLIERS)
    clean = _problem(sim.task, sim.demonstrations)
    task = dataclasses.replace(sim.task, robust=True, noise_scales="inferred")
    dirty = _problem(task, hit.sim.demonstrations)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cb.FitWarning)
        start = time.perf_counter()
        reference = cb.fit(clean, method, chains=2, draws=500, warmup=500)
        clean_seconds = time.perf_counter() - start
        start = time.perf_counter()
        robust = cb.fit(dirty, method, chains=2, draws=500, warmup=500)
        robust_seconds = time.perf_counter() - start
    # Detection: the true configurations' distance to their labelled states' true surfaces.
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
    samples = robust.samples
    detected = samples.p_outlier.fillna(0.0).to_numpy() >= 0.5
    corrupted = hit.corrupted != ""
    far = corrupted & (distance > 5)
    far_measured = corrupted & (seen > 5)
    out = []
    for name, result in (("clean", reference), ("robust", robust)):
        estimates = result.estimates()
        sd = pd.DataFrame(result.sd, index=list(result.constraints), columns=list("bcdef"))
        for c in result.constraints:
            t = truth.loc[c]
            e = estimates.loc[c]
            angle = math.atan2(e.f, e.e) - math.atan2(t.f, t.e)
            angle = (angle + math.pi) % (2 * math.pi) - math.pi
            angle_sd = math.hypot(sd.loc[c, "e"], sd.loc[c, "f"])
            for p, err, s, k in (
                ("b", e.b - t.b, sd.loc[c, "b"], t.kcr_b),
                ("c", e.c - t.c, sd.loc[c, "c"], t.kcr_c),
                ("d", e.d - t.d, sd.loc[c, "d"], t.kcr_d),
                ("angle", angle, angle_sd, t.kcr_angle),
            ):
                out.append(
                    {
                        "scene": seed,
                        "fit": name,
                        "constraint": c,
                        "parameter": p,
                        "error": err,
                        "sd": s,
                        "kcr_sd": k,
                        "kcr_class": classes[c],
                        "seconds": clean_seconds if name == "clean" else robust_seconds,
                        "far_corrupted": int(far.sum()),
                        "far_detected": int((far & detected).sum()),
                        "far_measured": int(far_measured.sum()),
                        "far_measured_detected": int((far_measured & detected).sum()),
                        "clean_samples": int((~corrupted).sum()),
                        "clean_flagged": int((~corrupted & detected).sum()),
                    }
                )
    return pd.DataFrame(out)


def _summary(table: pd.DataFrame) -> None:
    z90 = 1.6448536269514722
    table = table.assign(z_own=table.error / table.sd, covered=lambda t: t.z_own.abs() <= z90)
    det = table[table.kcr_class == "determined"]
    print(f"{table.scene.nunique()} scenes ({table.scene.min()}-{table.scene.max()})")
    for p, g in det.groupby("parameter"):
        rmse = {f: math.sqrt((h.error**2).mean()) for f, h in g.groupby("fit")}
        print(f"determined {p}: RMSE robust / clean = {rmse['robust'] / rmse['clean']:.3f}")
    robust = table[table.fit == "robust"]
    lengths = robust[robust.parameter.isin(["b", "c", "d"])]
    worst = lengths.groupby(["scene", "constraint"]).z_own.apply(lambda z: z.abs().max())
    print(f"constraints with b, c or d > 4 own sds off: {(worst > 4).sum()} of {len(worst)}")
    for f, g in table.groupby("fit"):
        print(f"90 % coverage ({f}): {g.covered.mean():.3f}")
    scenes = table.drop_duplicates("scene")
    print(
        f"corrupted samples whose true configuration is > 5 sds off its label's true "
        f"surfaces, detected: {scenes.far_detected.sum()} of {scenes.far_corrupted.sum()}; "
        f"whose measurement is: {scenes.far_measured_detected.sum()} of "
        f"{scenes.far_measured.sum()}; clean samples flagged: {scenes.clean_flagged.sum()} "
        f"of {scenes.clean_samples.sum()}"
    )
    seconds = table.drop_duplicates(["scene", "fit"]).groupby("fit").seconds.median()
    print(f"median seconds per fit: {seconds.to_dict()}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("first_seed", type=int)
    parser.add_argument("count", type=int)
    parser.add_argument("--method", default="map", choices=("map", "nuts"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in range(args.first_seed, args.first_seed + args.count):
        path = args.out / f"{seed}.csv"
        if not path.exists():
            _rows(seed, args.method).to_csv(path, index=False)
            print(f"scene {seed} done", flush=True)
    _summary(pd.concat(pd.read_csv(p) for p in sorted(args.out.glob("*.csv"))))


if __name__ == "__main__":
    main()
