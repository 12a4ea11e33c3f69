"""The report's figures and text say what they show (issue 15's "Found" list, one test each), and
``locodesign report DIR`` writes the same report again from results.json."""

import json
from pathlib import Path

import control
import matplotlib
import numpy as np
import pytest

import locodesign as ld
from locodesign.cli import main
from locodesign.report import figures
from locodesign.report.document import plant_rows, problem_dict
from locodesign.runner import run_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"


@pytest.fixture(scope="module")
def paper():
    result = run_problem(ld.load_problem(PROBLEMS / "paper.toml"))
    return [result.open_loop] + [ev for ev in result.evaluations if ev.status == "ok"]


@pytest.fixture(scope="module")
def speed_task():
    problem = ld.load_problem(PROBLEMS / "force-limited.toml")
    result = run_problem(problem, ["speed-mpc-robust", "lqr-clipped"])
    return [ev for ev in result.evaluations if ev.status == "ok"]


def legend_texts(fig) -> list[list[str]]:
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)
    return [[t.get_text() for t in legend.get_texts()] for legend in legends]


def inside(bbox, xy) -> np.ndarray:
    """Which display points ``xy`` lie in ``bbox``."""
    return (xy[:, 0] >= bbox.x0) & (xy[:, 0] <= bbox.x1) & (xy[:, 1] >= bbox.y0) & (xy[:, 1] <= bbox.y1)


def close(fig):
    """Nothing to close: the figures are made without pyplot (no registry keeps them)."""


def test_every_legend_lists_each_design_once_and_the_open_loop_once(paper):
    # The paper has a design named "open-loop" besides the baseline: one entry, not two.
    assert sum(ev.name == "open-loop" for ev in paper) == 2
    for fig in (figures.draw_response(paper, "impulse"), figures.draw_bode(paper), figures.draw_pole_map(paper),
                figures.draw_root_locus(paper)):
        texts = legend_texts(fig)
        assert texts
        for entries in texts:
            assert len(entries) == len(set(entries)), entries
            assert "open-loop" not in entries
        close(fig)
    fig = figures.draw_pole_map(paper)
    assert legend_texts(fig)[0].count(figures.BASELINE) == 1
    close(fig)


def test_one_colour_per_design_in_every_figure(paper):
    palette = figures.colors(paper)
    assert len({palette[ev.name] for ev in paper if ev.method != "open-loop"}) == len(paper) - 2
    for fig in (figures.draw_response(paper, "impulse"), figures.draw_pole_map(paper)):
        for line in fig.axes[0].get_lines():
            if line.get_label() in {figures.label(ev) for ev in paper}:
                ev = next(e for e in paper if figures.label(e) == line.get_label())
                assert matplotlib.colors.same_color(line.get_color(), palette[ev.name])
        close(fig)


def test_poles_are_x_and_the_legend_covers_no_pole(paper):
    fig = figures.draw_pole_map(paper)
    fig.draw_without_rendering()
    legend = fig.axes[1].get_legend().get_window_extent()
    poles = 0
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_marker() in ("", "None", None):
                continue
            assert line.get_marker() == "x", line.get_label()   # circles read as zeros
            xy = ax.transData.transform(np.column_stack(line.get_data()))
            inside_axes = inside(ax.get_window_extent(), xy)
            assert not np.any(inside(legend, xy[inside_axes])), line.get_label()
            poles += int(inside_axes.sum())
    # Every design's poles are drawn (5 designs + the baseline, 4 poles each, in two panels).
    assert poles >= len(paper) * 4
    close(fig)


def test_root_locus_marks_the_zeros_and_zooms_on_the_slow_branches(paper):
    plant = ld.load_problem(PROBLEMS / "paper.toml").plant
    # Reference: python-control's zeros of the loop from the engine force to v1.
    reference = np.sort_complex(control.zeros(control.ss(plant.A, plant.B, plant.C, 0)))
    fig = figures.draw_root_locus(paper)
    ax_all, ax_zoom = fig.axes[:2]
    zeros = [line for line in ax_zoom.get_lines() if line.get_marker() == "o"]
    assert len(zeros) == 1
    drawn = np.sort_complex(np.array(zeros[0].get_xdata()) + 1j * np.array(zeros[0].get_ydata()))
    np.testing.assert_allclose(drawn, reference, atol=1e-9)
    lo, hi = ax_zoom.get_xlim()
    assert -1.5 < lo < -0.5 and 0 < hi < 0.5          # not the -20..0 of the whole locus
    assert ax_zoom.get_ylim()[1] > 0.55 > 0.45        # the branches between +-0.447i and +-0.548i
    assert ax_all.get_xlim()[0] < -10                 # the wide view is kept in the first panel
    close(fig)


def test_each_design_draws_v1_with_v_ref_the_deflection_limit_and_the_force_limits(speed_task):
    fig = figures.draw_per_design(speed_task, "initial", "each design")
    rows = np.array(fig.axes[:3 * len(speed_task)]).reshape(len(speed_task), 3)
    for (ax_f, ax_d, ax_v), ev in zip(rows, speed_task):
        policy = ev.design.controller
        hlines = lambda ax: {round(float(line.get_ydata()[0]), 12) for line in ax.get_lines()
                             if len(set(line.get_ydata())) == 1 and line.get_linestyle() in ("--", ":")}
        assert {policy.F_min[0], policy.F_max[0]} <= hlines(ax_f)
        if policy.v_ref is not None:
            assert policy.v_ref in hlines(ax_v) and "v1" in ax_v.get_ylabel()
        if policy.settings.deflection_max is not None:
            limit = policy.settings.deflection_max
            assert {limit, -limit} <= hlines(ax_d)
    speed = next(ev for ev in speed_task if ev.name == "speed-mpc-robust")
    assert speed.design.controller.settings.deflection_max == 0.3   # the file's limit, drawn above
    close(fig)


def test_two_powered_units_get_two_force_traces():
    problem = ld.load_problem(PROBLEMS / "distributed-power.toml")
    result = run_problem(problem, ["lqr-clipped"])
    evs = [ev for ev in result.evaluations if ev.status == "ok"]
    fig = figures.draw_per_design(evs, "initial", "each design")
    ax_f = fig.axes[0]
    traces = [line for line in ax_f.get_lines() if len(set(line.get_ydata())) > 1]
    assert len(traces) == problem.plant.n_inputs == 2
    close(fig)
    assert plant_rows(problem_dict(problem)["plant"])[-1][1] == "powered = [0, 2]"   # as the file says


def test_a_constant_map_gets_a_unit_colour_range_and_the_panels_share_one_scale():
    mu, k = np.linspace(0.001, 0.01, 5), np.linspace(2.5, 10, 4)
    ones, ramp = np.ones((5, 4)), np.add.outer(np.arange(5.0), np.arange(4.0))
    fig = figures.draw_small_multiples(mu, k, {"a": ones}, "in region")
    assert fig.axes[0].collections[0].get_clim() == (0.5, 1.5)   # not a 0.9 .. 1.1 bar
    close(fig)
    fig = figures.draw_small_multiples(mu, k, {"a": ones, "b": ramp, "c": -ramp}, "metric",
                                       worst={"a": None, "b": (mu[-1], k[-1]), "c": (mu[0], k[0])})
    clims = {ax.collections[0].get_clim() for ax in fig.axes if ax.collections and ax.get_visible()
             and ax.get_title()}
    assert clims == {(-7.0, 7.0)}
    marks = [line for ax in fig.axes for line in ax.get_lines() if line.get_marker() == "o"]
    assert [(line.get_xdata()[0], line.get_ydata()[0]) for line in marks] == [(mu[-1], k[-1]), (mu[0], k[0])]
    close(fig)


def test_the_comparison_says_which_run_its_metrics_come_from(tmp_path):
    problem = tmp_path / "mixed.toml"
    text = (PROBLEMS / "force-limited.toml").read_text()
    problem.write_text(text)
    out = tmp_path / "out"
    assert main(["compare", str(problem), "--out", str(out), "--design", "lqr-clipped", "--design",
                 "speed-mpc-robust"]) == 0
    results = json.loads((out / "results.json").read_text())
    runs = {d["name"]: d["metrics_from"] for d in results["designs"]}
    assert runs == {"lqr-clipped": "impulse", "speed-mpc-robust": "rest to v_ref = 1 m/s"}
    report = (out / "report.md").read_text()
    assert "| response metrics from | impulse | rest to v\\_ref = 1 m/s |" in report   # _ escaped in Markdown


def test_report_dir_writes_the_same_report_again_from_results_json(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(out)]) == 0
    before = {name: (out / name).read_bytes() for name in ("report.md", "report.html")}
    for name in before:
        (out / name).unlink()
    assert main(["report", str(out)]) == 0
    assert {name: (out / name).read_bytes() for name in before} == before
    assert "nothing designed again" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []   # no staging left


@pytest.mark.parametrize("damage, key", [
    (lambda d: d.unlink(), "results.json"),
    (lambda d: d.write_text("{not json"), "results.json"),
    (lambda d: d.write_text(json.dumps({"open_loop": {"eigen": []}, "designs": []})), "problem"),
    (lambda d: d.write_text(json.dumps({"open_loop": {}, "designs": [], "problem": {}})), "results.json"),
])
def test_report_dir_refuses_a_bad_results_json_in_one_line_and_writes_nothing(tmp_path, capsys, damage, key):
    out = tmp_path / "paper"
    out.mkdir()
    (out / "results.json").write_text("{}")
    damage(out / "results.json")
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and key in err and "Traceback" not in err
    assert not (out / "report.md").exists() and not (out / "report.html").exists()
    assert sorted(p.name for p in out.iterdir()) == (["results.json"] if (out / "results.json").exists() else [])


def test_version():
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0


def test_every_file_the_docs_cite_is_in_the_repository():
    import re

    cited = set()
    for doc in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]:
        text = doc.read_text()
        cited |= {m for m in re.findall(r"(?<![\w/.-])((?:problems|docs|bench|tests)/[\w./-]+\.(?:toml|md|py|json|ipynb))",
                                        text)}
        for target in re.findall(r"\]\(([^)#\s]+)\)", text):   # relative Markdown links
            if "://" not in target:
                cited.add(str((doc.parent / target).resolve().relative_to(ROOT)))
    missing = sorted(c for c in cited if not (ROOT / c).exists())
    assert cited and not missing, missing


def test_every_report_figure_is_an_output_file_a_later_run_replaces():
    """A figure missing from OWN_FILES would survive into the next run's directory, mixing two runs."""
    from locodesign.cli.output import is_own_file
    from locodesign.report.write import FIGURES

    assert all(is_own_file(name) for name in FIGURES), [n for n in FIGURES if not is_own_file(n)]
