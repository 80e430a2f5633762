"""The HTML report: Table 1 with the truth, flags and advice, figures, and it renders."""

import dataclasses
import html
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cspace_bayes.cli import main
from cspace_bayes.diagnostics import check
from cspace_bayes.errors import InputError
from cspace_bayes.fitting import fit
from cspace_bayes.report import STATUS_COLOUR, load_truth, report_html, write_report
from cspace_bayes.results import FitResult
from cspace_bayes.store import load_results, save_results
from tests.test_diagnostics import with_tolerance
from tests.test_posterior import small_data

IMG = re.compile(r'<img alt="figure" src="data:image/png;base64,[A-Za-z0-9+/=]+">')


def _sections(page):
    """Constraint name -> the HTML of its figures section."""
    return dict(re.findall(r"<section id='c-([^']+)'>(.*?)</section>", page, flags=re.S))


@pytest.fixture(scope="module")
def spindle_report(spindle, spindle_map, spindle_flags):
    _, result = spindle_map
    result = dataclasses.replace(result, flags=spindle_flags)
    truth = spindle.truth.set_index("constraint")
    return result, report_html(result, truth)


@pytest.mark.slow
def test_report_has_table_one_with_truth_flags_advice_and_figures(spindle_report, spindle):
    result, page = spindle_report
    flags = result.flags.set_index("constraint")
    # Self-contained: every image embedded, nothing fetched from anywhere.
    assert not re.search(r'(src|href)="(?!data:|#)', page)
    assert "<script" not in page and "<link" not in page
    table = page.split("<table class='t1'>")[1].split("</table>")[0]
    for name in result.constraints:
        assert f'<a href="#c-{name}">{name}</a>' in table
    # Estimate, sd, interval and the true value of every parameter (50 cells).
    assert table.count("<br>± ") == 50 and table.count(">true ") == 50
    b10 = result.summary().query("constraint == 'b-10' and parameter == 'b'").iloc[0]
    assert f"<b>{b10['mean']:.4f}</b><br>± {b10['sd']:.2g}" in table
    # A truth outside the 90 % interval is marked; inside is not.
    truth = spindle.truth.set_index("constraint")
    summary = result.summary().query("parameter != 'angle'")  # the table's five
    outside = ~summary.apply(
        lambda r: r.q05 <= truth.loc[r.constraint, r.parameter] <= r.q95, axis=1
    )
    assert table.count('class="true miss"') == int(outside.sum()) > 0
    # Every flag with its reasons and advice.
    for name, row in flags.iterrows():
        badge = f'<span class="badge" style="background:{STATUS_COLOUR[row.status]}">'
        assert f"<h3>{name} {badge}{row.status}</span></h3>" in page
        for reason in row.reasons.split("; "):
            assert html.escape(reason) in page
        if row.advice:
            assert html.escape(row.advice) in page
    # One residual figure per constraint, and a pair plot for each that needs more data.
    sections = _sections(page)
    assert list(sections) == list(result.constraints)
    for name, section in sections.items():
        expected = 1 + (flags.loc[name, "status"] == "needs_more_demonstration")
        assert len(IMG.findall(section)) == expected, name


@pytest.mark.slow
def test_a_fit_that_did_not_converge_gets_rank_and_trace_plots(tmp_path):
    problem = with_tolerance(small_data(4), 0.2, angle=0.5)
    result = fit(problem, "nuts", chains=2, draws=30, warmup=30)
    result = dataclasses.replace(result, flags=check(result))
    assert (result.flags.status == "not_converged").all()
    save_results(result, tmp_path / "R")
    results = load_results(tmp_path / "R")
    page = report_html(results)
    for name, section in _sections(page).items():
        assert len(IMG.findall(section)) == 3, name  # residuals, rank, trace
    assert "divergent transitions" in page
    assert "ess(" in page  # the failing figures are in the reasons


@pytest.mark.slow
def test_report_renders_in_headless_chromium(spindle_report, tmp_path):
    if shutil.which("chromium") is None and shutil.which("chromium-browser") is None:
        message = "Chromium is not installed (./setup.sh --test installs it where apt-get can)"
        if os.environ.get("CI"):
            pytest.fail(f"{message}; CI must render the report")
        pytest.skip(message)
    from PIL import Image

    _, page = spindle_report
    (tmp_path / "report.html").write_text(page, encoding="utf-8")
    shot = tmp_path / "shot.png"
    script = Path(__file__).resolve().parents[1] / "examples" / "screenshot_report.py"
    subprocess.run(
        [sys.executable, str(script), str(tmp_path / "report.html"), str(shot), "--height", "2400"],
        check=True,
        capture_output=True,
        timeout=180,
    )
    pixels = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert pixels.shape == (2400, 1300, 3)

    def share(hex_colour):
        rgb = np.array([int(hex_colour[k : k + 2], 16) for k in (1, 3, 5)])
        return np.mean(np.abs(pixels - rgb).sum(axis=-1) < 30)

    # The styled page is drawn: the status badges in their colours, and the
    # embedded figures (the residual plot's dark data points) below the table.
    assert share(STATUS_COLOUR["ok"]) > 1e-4
    assert share(STATUS_COLOUR["needs_more_demonstration"]) > 1e-4
    assert pixels.std() > 20


@pytest.mark.slow
def test_cli_report_of_a_tls_fit_with_truth(spindle, tmp_path, capsys):
    from cspace_bayes.task import task_to_toml

    (tmp_path / "task.toml").write_text(task_to_toml(spindle.task), encoding="utf-8")
    spindle.demonstrations.to_csv(tmp_path / "data.csv", index=False)
    spindle.truth.to_csv(tmp_path / "truth.csv", index=False)
    out = tmp_path / "R"
    args = ["fit", str(tmp_path / "task.toml"), str(tmp_path / "data.csv"), "--out", str(out)]
    assert main([*args, "--method", "tls"]) == 0
    assert (out / "report.html").exists() and (out / "demonstrations.csv").exists()
    capsys.readouterr()
    page_path = tmp_path / "page.html"
    truth = str(tmp_path / "truth.csv")
    assert main(["report", str(out), "--truth", truth, "--out", str(page_path)]) == 0
    assert capsys.readouterr().out == f"wrote {page_path}\n"
    page = page_path.read_text(encoding="utf-8")
    assert "method tls" in page and page.count(">true ") == 50
    # tls has no posterior: residuals only, no band, no pair plots.
    assert all(len(IMG.findall(h)) == 1 for h in _sections(page).values())


def test_truth_file_errors_name_the_file_and_the_fix(tmp_path):
    path = tmp_path / "truth.csv"
    pd.DataFrame({"constraint": ["h-3"], "b": [0.3], "c": [0.5], "d": [0.0]}).to_csv(path)
    with pytest.raises(InputError, match=r"truth.csv: column\(s\) e, f missing"):
        load_truth(path, ["h-3"])
    pd.DataFrame({"constraint": ["h-3"], **{key: ["x"] for key in "bcdef"}}).to_csv(path)
    with pytest.raises(InputError, match=r"data row 1 \(line 2\): a value of b..f is not a number"):
        load_truth(path, ["h-3"])
    pd.DataFrame({"constraint": ["h-3"], **{key: [0.0] for key in "bcdef"}}).to_csv(path)
    with pytest.raises(InputError, match=r"no row for constraint\(s\) b-10; add them"):
        load_truth(path, ["h-3", "b-10"])
    with pytest.raises(InputError, match="no such truth file"):
        load_truth(tmp_path / "nope.csv", ["h-3"])


def test_cli_report_errors_exit_2_with_one_line(tmp_path, capsys):
    problem = small_data(3)
    result = fit(problem, "tls")
    save_results(result, tmp_path / "R")
    (tmp_path / "R" / "demonstrations.csv").unlink()
    assert main(["report", str(tmp_path / "R")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has no demonstrations.csv" in err
    assert not (tmp_path / "R" / "report.html").exists()
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "no such results folder" in capsys.readouterr().err


@pytest.mark.slow
def test_write_report_replaces_its_own_file_whole_and_a_users_only_by_force(tmp_path):
    result = fit(small_data(3), "tls")
    results = result  # write_report takes the fit itself
    out = tmp_path / "report.html"
    write_report(results, out)
    first = out.read_text(encoding="utf-8")
    write_report(results, out)  # its own report: replaced
    assert out.read_text(encoding="utf-8").startswith("<!DOCTYPE html>") and first
    assert [p.name for p in tmp_path.iterdir()] == ["report.html"]
    mine = tmp_path / "mine.html"
    mine.write_text("my page")
    with pytest.raises(InputError, match="did not write it"):
        write_report(results, mine)
    assert mine.read_text() == "my page"
    write_report(results, mine, force=True)
    assert mine.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")


def test_results_without_an_estimate_of_a_fitted_constraint_are_refused():
    result = fit(small_data(3), "tls")
    summary = result.summary()
    partial = summary[summary.constraint != "b-10"]
    with pytest.raises(InputError, match="the results have no estimate of b-10, which the data"):
        FitResult.from_tables(result.problem, partial, result.flags)


def test_the_report_has_the_state_timeline_and_the_per_state_table(tmp_path):
    import warnings

    import cspace_bayes as cb
    from cspace_bayes.report import STATE_FIT_NOTE, report_html
    from cspace_bayes.simulate import example_problem

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cb.FitWarning)
        result = cb.fit(example_problem(), "map")
    page = report_html(result)
    timeline = page.split("<h2>Contact states over time</h2>")[1].split("<h2>")[0]
    assert len(IMG.findall(timeline)) == 1
    table = page.split("<h2>How well each state's data are explained</h2>")[1].split("<h2>")[0]
    rows = re.findall(r"<tr><td>([^<]+)</td><td>([^<]+)</td><td>(\d+)</td>", table)
    assert rows == [("8", "b-10", "150"), ("9", "b-8", "150")]
    assert table.count("<td>explained</td>") == 2 and "misfit" not in table
    loaded = cb.load_results(cb.save_results(result, tmp_path / "r"))
    assert STATE_FIT_NOTE in report_html(loaded)


@pytest.mark.slow
def test_contact_points_lie_on_the_true_edges_for_every_builtin_model(spindle):
    """At the true parameters, each true configuration's contact point is on the edge:
    n·p = b (φ = 0), for the spindle's four models."""
    from cspace_bayes import build_problem
    from cspace_bayes.data import demonstrations_from_frame
    from cspace_bayes.report import GEOMETRY_MODELS, contact_points

    frame = spindle.demonstrations.copy()
    frame[["y", "z", "theta", "delta"]] = spindle.true_q
    problem = build_problem(spindle.task, demonstrations_from_frame(frame, spindle.task))
    truth = spindle.truth.set_index("constraint")
    seen = set()
    for m, name in enumerate(problem.constraints):
        model, params = problem.models[m], truth.loc[name, list("bcdef")].to_numpy(dtype=float)
        seen.add(spindle.task.constraints[name].model.name)
        points = contact_points(model, problem.q[problem.data_set(m)], params)
        np.testing.assert_allclose(points @ params[3:5], params[0], atol=1e-9)
    assert seen == set(GEOMETRY_MODELS)


def test_phi_grid_pads_both_sets_of_rows_and_takes_empty_ones():
    from cspace_bayes.models import get_model
    from cspace_bayes.report import _phi_grid

    model = get_model("body_vertex_edge")
    q = np.random.default_rng(1).normal(size=(70, 4))
    params = np.array([[0.1, 0.2, -0.1, 0.6, 0.8], [0.0, 0.1, 0.3, 1.0, 0.0]])
    grid = _phi_grid(model, q, params)
    expected = [[float(model.phi(row, p)) for row in q] for p in params]
    np.testing.assert_allclose(grid, expected, rtol=1e-12, atol=1e-15)
    assert _phi_grid(model, q, params[:0]).shape == (0, 70)  # no draws
    assert _phi_grid(model, q[:0], params).shape == (2, 0)  # no data
