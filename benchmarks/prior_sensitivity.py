"""Prior sensitivity: calibrations of the same seeds at several prior length scales.

Run (after ``cspace-bayes calibrate`` into each folder, with and without
``--length-scale``): .venv/bin/python benchmarks/prior_sensitivity.py BASE DIR...

Prints, as Markdown, per folder and KCR class (the classes of BASE, whose bound
takes its own prior, so that every folder is judged on the same rows): the 90 %
coverage, the RMS of error / the fit's sd, the share of errors over 4 sds, the
median of the fit's sd over BASE's, and the share of flags that agree with the class.
"""

import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd


def _load(folder):
    cal = pd.read_csv(f"{folder}/calibration.csv", dtype={"constraint": str})
    settings = tomllib.loads((Path(folder) / "calibration.toml").read_text())
    return cal, settings.get("length_scale", 1.0)


def main():
    base, _ = _load(sys.argv[1])
    keys = ["scene", "constraint", "parameter"]
    classes = base.set_index(keys)[["kcr_class", "sd"]].rename(columns={"sd": "base_sd"})
    print(
        "| L (m) | KCR class | rows | 90 % coverage | RMS err/sd | share err > 4 sd | "
        "median sd / sd at L = 1 m | flags agree |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for folder in sys.argv[1:]:
        cal, scale = _load(folder)
        cal = cal.drop(columns="kcr_class").join(classes, on=keys, how="inner")
        cal["covered"] = (cal.q05 <= cal.truth) & (cal.truth <= cal.q95)
        cal["z"] = (cal["mean"] - cal.truth) / cal.sd
        want = {"determined": "ok", "poor": "needs_more_demonstration"}
        for cls in ("determined", "between", "poor"):
            g = cal[cal.kcr_class == cls]
            flags = g.drop_duplicates(["scene", "constraint"])
            agree = (flags.status == want[cls]).mean() if cls in want else np.nan
            print(
                f"| {scale:g} | {cls} | {len(g)} | {g.covered.mean():.0%} | "
                f"{np.sqrt(np.mean(g.z**2)):.3g} | {(np.abs(g.z) > 4).mean():.0%} | "
                f"{np.median(g.sd / g.base_sd):.3g} | "
                + ("" if np.isnan(agree) else f"{agree:.0%}")
                + " |"
            )


if __name__ == "__main__":
    main()
