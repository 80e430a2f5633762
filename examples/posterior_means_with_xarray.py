"""Rebuild every constraint's (b, c, d, e, f) per draw from posterior.nc with xarray alone.

Run: python examples/posterior_means_with_xarray.py RESULTS/posterior.nc

Needs only xarray and h5netcdf (no cspace_bayes, no ArviZ). The posterior group holds
``b, c, d, e, f``, each with dims ``(chain, draw, constraint)``; the edge's unit normal is
(e, f). Prints ``constraint,parameter,mean,sd`` as CSV, in the order of summary.csv.
"""

import sys

import xarray as xr


def main(path):
    posterior = xr.open_dataset(path, group="posterior", engine="h5netcdf")
    print("constraint,parameter,mean,sd")
    for constraint in posterior["constraint"].values:
        for parameter in ("b", "c", "d", "e", "f"):
            draws = posterior[parameter].sel(constraint=constraint)  # (chain, draw)
            mean = float(draws.mean(("chain", "draw")))
            sd = float(draws.std(("chain", "draw"), ddof=1))
            print(f"{constraint},{parameter},{mean!r},{sd!r}")


if __name__ == "__main__":
    main(sys.argv[1])
