"""The tables of docs/calibration.md, from a calibration folder (cspace-bayes calibrate).

Run: .venv/bin/python benchmarks/calibration_tables.py DIR

Prints, as Markdown: per KCR class and parameter, the 90 % coverage, the RMS and
median of |error| / KCR sd and of |error| / the fit's own sd, and the share of
|error| > 4 own sds; per KCR class, the constraints' flags; the fits' statuses and
seconds; and the constraints whose estimated normal points against the truth's.
"""

import sys

import numpy as np
import pandas as pd


def main():
    folder = sys.argv[1]
    cal = pd.read_csv(f"{folder}/calibration.csv", dtype={"constraint": str})
    scenes = pd.read_csv(f"{folder}/scenes.csv", dtype={"error": str, "flipped": str})
    cal["covered"] = (cal.q05 <= cal.truth) & (cal.truth <= cal.q95)
    cal["z_kcr"] = (cal["mean"] - cal.truth) / cal.kcr_sd
    cal["z_own"] = (cal["mean"] - cal.truth) / cal.sd
    n = cal.drop_duplicates(["scene", "constraint"])
    print(
        f"{len(scenes)} scenes (seeds {scenes.seed.min()}-{scenes.seed.max()}), "
        f"{len(n)} constraints, {scenes.error.notna().sum()} failed fits\n"
    )
    print(
        "| KCR class | parameter | rows | 90 % coverage | RMS err/KCR | median err/KCR | "
        "RMS err/sd | share err > 4 sd |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for (cls, par), g in cal.groupby(["kcr_class", "parameter"], sort=False):
        print(
            f"| {cls} | {par} | {len(g)} | {g.covered.mean():.0%} | "
            f"{np.sqrt(np.mean(g.z_kcr**2)):.3g} | {np.median(np.abs(g.z_kcr)):.3g} | "
            f"{np.sqrt(np.mean(g.z_own**2)):.3g} | {(np.abs(g.z_own) > 4).mean():.0%} |"
        )
    print("\n| KCR class | constraints | " + " | ".join(sorted(n.status.unique())) + " |")
    print("|---|---|" + "---|" * n.status.nunique())
    table = pd.crosstab(n.kcr_class, n.status)
    for cls, row in table.iterrows():
        cells = " | ".join(str(row.get(s, 0)) for s in sorted(n.status.unique()))
        print(f"| {cls} | {row.sum()} | {cells} |")
    ok = scenes[scenes.error.isna()]
    print(
        f"\nfit status per scene: {ok.fit_status.value_counts().to_dict()}; seconds per fit: "
        f"median {ok.seconds.median():.0f}, quartiles {ok.seconds.quantile(0.25):.0f}-"
        f"{ok.seconds.quantile(0.75):.0f}, max {ok.seconds.max():.0f}; samples per scene: "
        f"median {ok.samples.median():.0f}"
    )
    flipped = [
        (s, c)
        for s, f in zip(scenes.seed, scenes.flipped, strict=True)
        if isinstance(f, str)
        for c in f.split()
    ]
    classes = n.set_index(["scene", "constraint"]).kcr_class
    by = pd.Series([classes.get(k, "?") for k in flipped]).value_counts().to_dict()
    print(f"normals against the truth's: {len(flipped)} constraints, by KCR class {by}")


if __name__ == "__main__":
    main()
