"""The ``cspace-bayes`` command line.

::

    cspace-bayes simulate spindle|random --out DIR [--seed N] [--constraints K]
        [--mislabel FRACTION] [--outliers FRACTION] [--noise-scale S]
    cspace-bayes calibrate --scenes N [--first-seed K] [--method map|nuts] --out DIR
        [--scheduler ADDRESS] [--workers W] [--constraints K] [--chains N] [--draws N]
        [--warmup N]
    cspace-bayes validate TASK DATA
    cspace-bayes fit TASK DATA --out DIR [--method tls|map|nuts] [--sharing joint|independent]
        [--seed N] [--chains N] [--draws N] [--warmup N] [--max-tree-depth N]
        [--chain-method parallel|vectorized]
    cspace-bayes denoise TASK DATA --posterior RESULTS --out FILE [--draws N]
        [--max-distance X] [--project-suspect]

Bad input prints one ``error:`` line naming the file, the row or key, the
problem and the fix, and exits with status 2; nothing is half-written.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from cspace_bayes.xla_flags import spread_over_cores

__all__ = ["main"]


def _number(convert, kind: str, valid, why: str):
    """An argparse type: ``convert(text)``, refused unless ``valid(value)``."""

    def parse(text):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        if not valid(value):
            raise argparse.ArgumentTypeError(f"{value:g} {why}")
        return value

    return parse


_positive_int = _number(int, "a whole number", lambda v: v >= 1, "is not positive")
_seed = _number(int, "a whole number", lambda v: v >= 0, "is negative")
_share = _number(float, "a number", lambda v: 0 <= v <= 1, "is not a share from 0 to 1")
_positive_float = _number(float, "a number", lambda v: v > 0, "is not positive")


def _constraint_count(text):
    from cspace_bayes.catalogue import MAX_CONSTRAINTS

    value = _positive_int(text)
    if value > MAX_CONSTRAINTS:
        raise argparse.ArgumentTypeError(f"{value} is more than {MAX_CONSTRAINTS}")
    return value


_FORCE_HELP = (
    "replace an existing --out that cspace-bayes did not write, and everything in it "
    "(without it, only a new, empty or cspace-bayes output is replaced)"
)


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Help that states each option's default, where it has one worth stating."""

    def _get_help_string(self, action):
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def _task_and_data(parser) -> None:
    parser.add_argument("task", type=Path, help="the task file (TOML)")
    parser.add_argument("data", type=Path, help="the demonstrations (CSV or Parquet)")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("cspace-bayes")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cspace-bayes",
        description="Estimate configuration-space (C-surface) models from demonstrations.",
    )
    parser.add_argument("--version", action="version", version=f"cspace-bayes {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    defaults = {"formatter_class": _DefaultsFormatter}

    sim = sub.add_parser(
        "simulate", help="write a simulated task, its data and its truth", **defaults
    )
    sim.add_argument(
        "scene",
        choices=["spindle", "random"],
        help="spindle: the paper's spindle insertion; random: the catalogue's random scene "
        "of --seed (docs/calibration.md)",
    )
    sim.add_argument("--out", required=True, type=Path, help="folder to write")
    sim.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the measurement noise (random: of the whole scene)",
    )
    sim.add_argument(
        "--constraints",
        type=_constraint_count,
        help="random only: how many constraints (1-12; drawn from 4-12 if not given)",
    )
    sim.add_argument(
        "--mislabel",
        type=_share,
        default=0.0,
        help="share of the state transitions whose previous label is carried 1-3 samples on "
        "(contact recognition's lag)",
    )
    sim.add_argument(
        "--outliers",
        type=_share,
        default=0.0,
        help="share of the samples with a glitch (1-2 cm in y and z, 1.5-3 degrees in theta)",
    )
    sim.add_argument(
        "--noise-scale",
        type=_positive_float,
        default=1.0,
        help="the true noise is this many times the noise the task file states",
    )
    sim.add_argument("--force", action="store_true", help=_FORCE_HELP)

    cal = sub.add_parser(
        "calibrate",
        help="simulate and fit many random scenes on Dask workers, and measure calibration",
        **defaults,
    )
    cal.add_argument("--scenes", required=True, type=_positive_int, help="how many scenes")
    cal.add_argument(
        "--first-seed",
        type=_seed,
        default=0,
        help="the first scene's seed; seeds from 1000 up are the validation set",
    )
    cal.add_argument("--method", choices=["map", "nuts"], default="nuts", help="as fit's")
    cal.add_argument("--out", required=True, type=Path, help="folder to write (or resume)")
    cal.add_argument(
        "--scheduler",
        help="address of a running Dask scheduler (tcp://HOST:8786) whose workers fit the "
        "scenes; without it, --workers local processes do",
    )
    cal.add_argument(
        "--workers", type=_positive_int, default=2, help="local worker processes, one fit each"
    )
    cal.add_argument(
        "--constraints",
        type=_constraint_count,
        help="constraints per scene (1-12; drawn from 4-12 if not given)",
    )
    cal.add_argument(
        "--length-scale",
        type=_positive_float,
        help="the prior's length scale L for every part (metres; default: the scenes' own, "
        "1 m): calibrations at several show the results' sensitivity to the prior",
    )
    cal.add_argument("--profile", action="store_true", help="map: fit with --profile, as fit's")
    cal.add_argument("--chains", type=_positive_int, default=4, help="nuts: chains per fit")
    cal.add_argument("--draws", type=_positive_int, default=1000, help="nuts: draws per chain")
    cal.add_argument(
        "--warmup", type=_positive_int, default=1000, help="nuts: warm-up iterations per chain"
    )
    cal.add_argument("--force", action="store_true", help=_FORCE_HELP)

    val = sub.add_parser(
        "validate",
        help="check a task and its data as fit does, and warn of what looks mistaken; no fit",
        **defaults,
    )
    _task_and_data(val)

    fit = sub.add_parser(
        "fit", help="fit every constraint of a task to demonstration data", **defaults
    )
    _task_and_data(fit)
    fit.add_argument("--out", required=True, type=Path, help="results folder to write")
    fit.add_argument(
        "--method",
        choices=["tls", "map", "nuts"],
        default="nuts",
        help="tls: the paper's total least squares, no uncertainty; map: the posterior mode "
        "with Laplace sds (about a minute on the spindle); nuts: the full posterior with "
        "numpyro's NUTS (a few minutes)",
    )
    fit.add_argument(
        "--sharing",
        "--mode",  # its name before 2026-12-17, still accepted
        dest="sharing",
        choices=["joint", "independent"],
        default="joint",
        help="joint: constraints that name a feature share it, and every state's constraints "
        "are fitted together; independent: each constraint on its own data set, as the paper "
        "does",
    )
    fit.add_argument("--seed", type=int, default=0, help="seed of NUTS and of map's Laplace draws")
    fit.add_argument("--chains", type=_positive_int, default=4, help="NUTS chains")
    fit.add_argument("--draws", type=_positive_int, default=1000, help="NUTS draws per chain")
    fit.add_argument(
        "--warmup", type=_positive_int, default=1000, help="NUTS warm-up iterations per chain"
    )
    fit.add_argument(
        "--max-tree-depth",
        type=_positive_int,
        default=10,
        help="NUTS trajectories stop at 2**depth leapfrog steps (numpyro's default; "
        "the block of loose features, if any, at most 7: see docs/model.md)",
    )
    fit.add_argument(
        "--chain-method",
        choices=["parallel", "vectorized"],
        default="parallel",
        help="parallel: spread NUTS chains over the CPU cores, those on one core in "
        "lockstep; vectorized: every chain in lockstep on one core (see docs/model.md)",
    )
    fit.add_argument(
        "--profile",
        action="store_true",
        help="map: where the log posterior's profile along a poorly determined constraint's "
        "parameter is wider than the Laplace interval, take the profile's (slower; see "
        "docs/model.md)",
    )
    fit.add_argument(
        "--no-report", action="store_true", help="do not write report.html into the folder"
    )
    fit.add_argument("--force", action="store_true", help=_FORCE_HELP)
    rep = sub.add_parser("report", help="write the HTML report of a results folder", **defaults)
    rep.add_argument("results", type=Path, help="results folder of cspace-bayes fit")
    rep.add_argument(
        "--truth", type=Path, help="true parameters (truth.csv) to show beside the estimates"
    )
    rep.add_argument("--out", type=Path, help="file to write (RESULTS/report.html if not given)")
    rep.add_argument("--force", action="store_true", help=_FORCE_HELP)
    den = sub.add_parser(
        "denoise",
        help="project demonstrations onto the fitted C-surfaces, with uncertainty",
        **defaults,
    )
    _task_and_data(den)
    den.add_argument(
        "--posterior", required=True, type=Path, help="results folder of a map or nuts fit"
    )
    den.add_argument("--out", required=True, type=Path, help="file to write (.csv or .parquet)")
    den.add_argument(
        "--draws", type=_positive_int, default=100, help="posterior draws to project with"
    )
    den.add_argument(
        "--max-distance",
        type=float,
        default=5.0,
        help="mark samples moved further than this many noise sds as 'far'",
    )
    den.add_argument(
        "--project-suspect",
        action="store_true",
        help="project the samples that a robust fit set aside too (by default they are "
        "passed through as 'suspect')",
    )
    den.add_argument("--force", action="store_true", help=_FORCE_HELP)
    return parser


def _denoise(args) -> int:
    from cspace_bayes.data import load_demonstrations
    from cspace_bayes.denoise import check_denoised_out, denoise, write_denoised
    from cspace_bayes.errors import InputError
    from cspace_bayes.store import load_posterior
    from cspace_bayes.task import load_task

    inputs = (args.task, args.data, *_folder_files(args.posterior))
    check_denoised_out(args.out, force=args.force, inputs=inputs)  # before the projections
    task = load_task(args.task)
    demos = load_demonstrations(args.data, task)
    posterior = load_posterior(args.posterior)
    if posterior is None:
        raise InputError(
            f"{args.posterior}: has no posterior.nc (a tls fit has no posterior); fit with "
            "--method map or nuts"
        )
    samples = None
    if not args.project_suspect and (args.posterior / "samples.csv").exists():
        import pandas as pd

        samples = pd.read_csv(args.posterior / "samples.csv", dtype={"demo": str})
    try:
        table, result = denoise(
            task,
            demos,
            posterior,
            n_draws=args.draws,
            max_distance=args.max_distance,
            samples=samples,
        )
    except InputError as err:
        raise InputError(f"{args.data}: {err}") from None
    write_denoised(table, args.out, force=args.force, inputs=inputs)
    counts = result.counts()
    print(
        f"denoised {len(table)} samples with {result.draws.shape[0]} posterior draws: "
        f"{counts['projected']} projected, {counts['free']} in free space passed through, "
        f"{counts['far']} moved more than {args.max_distance:g} noise sds (marked 'far': check "
        f"their state labels or the surfaces' flags), {counts['failed']} failed (kept as measured)"
        + (
            f", {counts['suspect']} set aside by the robust fit passed through as 'suspect' "
            "(--project-suspect projects them)"
            if counts["suspect"]
            else ""
        )
    )
    print(f"wrote {args.out}")
    return 0


def _validate(args) -> int:
    from cspace_bayes.data import load_demonstrations
    from cspace_bayes.problem import build_problem
    from cspace_bayes.task import load_task

    task = load_task(args.task)
    demos = load_demonstrations(args.data, task)
    problem = build_problem(task, demos)  # every check that fit makes before fitting
    findings = _print_findings(task, demos, mechanisms=True)
    print(
        f"{args.task} and {args.data}: {len(demos)} samples in {len(set(demos.demo))} "
        f"demonstrations, {len(problem.constraints)} constraints with data; "
        + (f"{findings} warning(s) above" if findings else "nothing looks mistaken")
    )
    return 0


def _print_findings(task, demos, mechanisms=False) -> int:
    """Print :func:`cspace_bayes.validation.validate`'s findings as warnings; their count."""
    from cspace_bayes.validation import validate

    findings = validate(task, demos, mechanisms=mechanisms)
    for finding in findings:
        print(f"warning: {demos.source}: {finding}", file=sys.stderr)
    return len(findings)


def _calibrate(args) -> int:
    from cspace_bayes.calibration import run_calibration

    *_, summary = run_calibration(
        args.out,
        args.scenes,
        first_seed=args.first_seed,
        method=args.method,
        scheduler=args.scheduler,
        workers=args.workers,
        constraints=args.constraints,
        length_scale=args.length_scale,
        options=_fit_options(args),
        force=args.force,
    )
    last = args.first_seed + args.scenes - 1
    with _pandas_print_options():
        print(
            f"{args.method} on scenes {args.first_seed}-{last}: per KCR class, the share of "
            "90 % intervals that cover the truth, the RMS and median of |error| / KCR sd, the "
            "share of flags that agree (determined: ok; poor: needs_more_demonstration), "
            "parameters with R-hat > 1.01 or bulk ESS < 400; per scene, fits with a divergent "
            "transition, failed fits and the median seconds per fit:"
        )
        print(summary.to_string(index=False, na_rep="", float_format=lambda v: f"{v:.3g}"))
    print(f"wrote {args.out}/calibration.csv, scenes.csv and calibration.png")
    return 0


def _fit_options(args) -> dict | None:
    """calibrate's settings of fit, where they differ from fit's defaults (None where none
    does): NUTS's for nuts, the profile check for map."""
    if args.method == "map":
        return {"profile": True} if args.profile else None
    settings = {"chains": args.chains, "draws": args.draws, "warmup": args.warmup}
    defaults = {"chains": 4, "draws": 1000, "warmup": 1000}
    return {k: v for k, v in settings.items() if v != defaults[k]} or None


def _simulate(args) -> int:
    from cspace_bayes.errors import InputError
    from cspace_bayes.outputs import check_folder_out

    if args.constraints is not None and args.scene != "random":
        raise InputError("--constraints applies to simulate random only; leave it out")
    check_folder_out(args.out, "simulation", force=args.force)
    sim = _simulation(args.scene, args.seed, args.constraints)
    corrupted = None
    if args.mislabel or args.outliers or args.noise_scale != 1.0:
        from cspace_bayes.corruption import corrupt

        corrupted = corrupt(
            sim,
            seed=args.seed,
            mislabel=args.mislabel,
            outliers=args.outliers,
            noise_scale=args.noise_scale,
        )
        sim = corrupted.sim
    write_simulation(sim, args.out, force=args.force, corrupted=corrupted)
    counts = sim.demonstrations.groupby("demo").size()
    print(
        f"wrote {args.out}/task.toml, demonstrations.csv ({len(sim.demonstrations)} samples in "
        f"{len(counts)} demonstrations), truth.csv ({len(sim.truth)} constraints, with their "
        "KCR sds) and true_configurations.csv"
    )
    return 0


def _simulation(scene: str, seed: int, constraints: int | None):
    if scene == "random":
        from cspace_bayes.catalogue import simulate_random

        return simulate_random(seed, constraints)
    from cspace_bayes.simulate import simulate_spindle

    return simulate_spindle(seed=seed)


def write_simulation(sim, out: Path, *, force: bool = False, corrupted=None) -> None:
    """Write a simulation's folder: ``task.toml``, ``demonstrations.csv``, ``truth.csv``
    (with the KCR sds) and ``true_configurations.csv``, atomically. With ``corrupted``
    (:func:`cspace_bayes.corruption.corrupt`'s), the true configurations carry the true
    labels and a column ``corrupted`` that names each row's defects."""
    from cspace_bayes.models import COORDINATE_NAMES
    from cspace_bayes.outputs import write_folder_atomically
    from cspace_bayes.simulate import truth_with_kcr
    from cspace_bayes.task import task_to_toml

    truth = truth_with_kcr(sim)
    true = sim.demonstrations[["demo", "t", "state"]].copy()
    true[list(COORDINATE_NAMES)] = sim.true_q
    if corrupted is not None:
        true["state"] = corrupted.true_state
        true["corrupted"] = corrupted.corrupted

    def write(folder):
        (folder / "task.toml").write_text(task_to_toml(sim.task), encoding="utf-8")
        sim.demonstrations.to_csv(folder / "demonstrations.csv", index=False, float_format="%.9g")
        truth.to_csv(folder / "truth.csv", index=False)
        true.to_csv(folder / "true_configurations.csv", index=False, float_format="%.17g")

    write_folder_atomically(out, "simulation", write, force=force)


def _fit_start_line(args, problem) -> str:
    """What the fit is about to do and roughly how long it takes (measured on 2 cores:
    docs/calibration.md has the figures)."""
    what = (
        f"fitting {len(problem.constraints)} constraints to {len(problem.demos)} samples "
        f"with {args.method}"
    )
    if args.method == "nuts":
        return (
            f"{what} ({args.chains} chains of {args.warmup} warm-up and {args.draws} draws): "
            "this usually takes several minutes (--method map: about a minute)"
        )
    if args.method == "map":
        return f"{what}: usually under a few minutes"
    return what


def _fit(args) -> int:
    from cspace_bayes.data import load_demonstrations
    from cspace_bayes.errors import FitWarning
    from cspace_bayes.fitting import fit
    from cspace_bayes.outputs import check_folder_out, write_folder_atomically
    from cspace_bayes.problem import build_problem
    from cspace_bayes.report import write_report
    from cspace_bayes.store import write_results
    from cspace_bayes.task import load_task

    inputs = (args.task, args.data)
    # Refused before the fit, not after minutes of sampling (and checked again at the write).
    check_folder_out(args.out, "results", force=args.force, inputs=inputs)
    task = load_task(args.task)
    demos = load_demonstrations(args.data, task)
    problem = build_problem(task, demos)
    _print_findings(task, demos)
    print(_fit_start_line(args, problem), file=sys.stderr, flush=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FitWarning)
        result = fit(
            problem,
            method=args.method,
            sharing=args.sharing,
            seed=args.seed,
            chains=args.chains,
            draws=args.draws,
            warmup=args.warmup,
            max_tree_depth=args.max_tree_depth,
            chain_method=args.chain_method,
            progress=args.method == "nuts" and sys.stderr.isatty(),
            profile=args.profile,
        )
    fallen = [
        c for c, r in zip(result.constraints, result.orientation, strict=True) if r != "approach"
    ]
    if fallen:
        print(
            f"warning: the normal's sign of {', '.join(fallen)} follows the angle rule, not the "
            "approach side: the samples before the contact cannot tell it (see flags.csv)",
            file=sys.stderr,
        )
    for warning in caught:
        if issubclass(warning.category, FitWarning):
            print(f"warning: {warning.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(
                warning.message, warning.category, warning.filename, warning.lineno
            )

    def write(folder):
        write_results(result, folder)
        if not args.no_report:
            write_report(result, folder / "report.html")

    write_folder_atomically(args.out, "results", write, force=args.force, inputs=inputs)
    table = _printed_table(result)
    with _pandas_print_options():
        print(
            f"{result.method} estimates of {len(result.constraints)} constraints "
            f"({len(demos)} samples; metres, the normal (e, f) a unit vector; sd and the 90 % "
            "interval where the method gives them):"
        )
        print(table.to_string(index=False, na_rep="", float_format=lambda v: f"{v:9.4f}"))
    written = ", ".join(
        ["summary.csv", "flags.csv", "task.toml", "demonstrations.csv"]
        + (["samples.csv"] if result.samples is not None else [])
        + (["noise_scales.csv"] if result.noise is not None else [])
        + (["posterior.nc"] if result.posterior is not None else [])
        + ([] if args.no_report else ["report.html"])
    )
    print(f"wrote {args.out}/{written}")
    return 0


def _report(args) -> int:
    from cspace_bayes.outputs import check_file_out, is_report_file
    from cspace_bayes.report import load_truth, write_report
    from cspace_bayes.store import load_results

    out = args.out or args.results / "report.html"
    inputs = (args.truth, *_folder_files(args.results))
    check_file_out(out, ours=is_report_file, force=args.force, inputs=inputs)
    result = load_results(args.results)
    truth = None if args.truth is None else load_truth(args.truth, result.constraints)
    out = write_report(result, out, truth, force=args.force, inputs=inputs)
    print(f"wrote {out}")
    return 0


def _printed_table(result):
    """One row per (constraint, parameter): mean, sd, q05, q95, and the constraint's
    status on its first row."""
    table = result.summary()[["constraint", "parameter", "mean", "sd", "q05", "q95"]]
    status = result.flags.set_index("constraint")["status"]
    first = table.parameter == "b"
    table = table.assign(status=table.constraint.map(status).where(first, ""))
    return table.assign(constraint=table.constraint.where(first, ""))


def _folder_files(folder: Path) -> list[Path]:
    """The files a command reads from a results folder, which its output may not replace."""
    names = ("summary.csv", "flags.csv", "task.toml", "demonstrations.csv", "posterior.nc")
    return [folder / name for name in names]


def _pandas_print_options():
    import pandas as pd

    return pd.option_context("display.width", 120, "display.max_columns", 20)


def main(argv=None) -> int:
    """Run the command line; returns the exit status."""
    args = _parser().parse_args(argv)
    if args.command == "fit" and args.method == "nuts" and args.chain_method == "parallel":
        spread_over_cores(args.chains)  # JAX has one CPU device unless told before it starts
    from cspace_bayes.errors import InputError

    try:
        commands = {
            "simulate": _simulate,
            "calibrate": _calibrate,
            "validate": _validate,
            "fit": _fit,
            "denoise": _denoise,
            "report": _report,
        }
        return commands[args.command](args)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        kept = " (calibrate keeps the scenes finished: rerun it to resume)"
        print(f"interrupted{kept if args.command == 'calibrate' else ''}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
