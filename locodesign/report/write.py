"""Write the ``compare`` outputs: results.json, report.md, report.html and figures; and the report
again from results.json (``locodesign report DIR``)."""

from __future__ import annotations

from pathlib import Path

from . import figures
from .document import html_report, markdown_body, markdown_report, problem_dict
from .results import dumps, from_json, results_dict, timings_dict


# The figures of a report, in the report's order: file -> caption.
FIGURES = {
    "impulse.png": "Impulse responses (paper Figs. 2, 5 and 7)",
    "initial.png": "Initial-condition responses",
    "step.png": "Step responses",
    "each_design.png": "Force and coupler deflection of each design, from [simulation] x0 "
                       "(speed-task MPC: from rest)",
    "coupler_forces.png": "Peak tension and compression of every coupler along the train",
    "bode.png": "Bode (paper Figs. 3 and 6)",
    "root_locus.png": "Root locus (paper Fig. 4)",
    "poles.png": "Pole map",
    "route.png": "Along the route on the nonlinear train: engine speed and limits, traction, coupler force, grade",
    "route_each.png": "Each design along the route: every unit's speed, traction, every coupler's force",
}


def draw_figures(result, out: Path) -> list[Path]:
    """Draw the report's figures into ``out``; the files written (a figure with nothing to draw,
    one row per design that ran, is left out)."""
    # Every design that ran is drawn, also one that missed its task or exceeded a limit: the
    # figure is where a reader sees by how much (the status says that it did).
    evaluations = [result.open_loop] + [ev for ev in result.evaluations if ev.responses]
    drawn = [
        figures.response_figure(evaluations, "impulse", out / "impulse.png",
                                "Impulse response: unit force impulse on the engine"),
        figures.response_figure(evaluations, "initial", out / "initial.png", "Response from [simulation] x0"),
        figures.response_figure(evaluations, "step", out / "step.png", "Unit force step on the engine"),
        figures.per_design_figure(evaluations[1:], "initial", out / "each_design.png",
                                  "Force and deflection of each design"),
        figures.coupler_forces_figure(evaluations, out / "coupler_forces.png"),
        figures.bode_figure(evaluations, out / "bode.png"),
        figures.root_locus_figure(evaluations, out / "root_locus.png"),
        figures.pole_map_figure(evaluations, out / "poles.png"),
    ]
    train = getattr(result.problem, "train", None)
    if train is not None:
        route = train.describe()
        drawn += [figures.route_figure(evaluations, route, out / "route.png"),
                  figures.route_each_figure(evaluations, route, out / "route_each.png")]
    return [path for path in drawn if path is not None]


def render_report(out: Path, results: dict, timings: dict | None = None) -> list[str]:
    """Write report.md and report.html into ``out`` from results.json's content (as written) and
    timings.json's, with the figures of :data:`FIGURES` that are in ``out``; the files written.

    ``compare`` and ``locodesign report DIR`` both come here, so a report written again from
    results.json is the report ``compare`` wrote.
    """
    results = from_json(results)
    present = {title: out / name for name, title in FIGURES.items() if (out / name).is_file()}
    md = markdown_report(results, {title: path.name for title, path in present.items()}, timings)
    html = html_report(markdown_body(results, timings), present)
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(html)
    return ["report.md", "report.html"]


def write_compare(result, out: Path, robustness=()) -> list[str]:
    """Write results.json, report.md, report.html, timings.json and the figures into ``out``.

    Every design is reported with its status and reason, also when none is
    ``"ok"``: the figures then show the open loop.

    Returns
    -------
    list of str
        The names of the files written.
    """
    drawn = draw_figures(result, out)
    extra = {"robustness": list(robustness)} if robustness else None
    results = results_dict(result.open_loop, list(result.evaluations), extra=extra,
                           problem=problem_dict(result.problem))
    timings = timings_dict(result.evaluations)
    (out / "results.json").write_text(dumps(results) + "\n")
    (out / "timings.json").write_text(dumps(timings) + "\n")
    written = render_report(out, results, timings)
    return ["results.json"] + written + ["timings.json"] + [path.name for path in drawn]
