"""Write the ``compare`` outputs: results.json, report.md, report.html and figures."""

from __future__ import annotations

from pathlib import Path

from . import figures
from .document import html_report, markdown_body, markdown_report
from .tables import markdown_table
from .results import dumps, results_dict, timings_dict
from .text import markdown_text


def robustness_section(rows, problem) -> list[str]:
    """The report's ranking of the designs over the [sweep] grid (Markdown lines)."""
    if not rows:
        return []
    sw = problem.sweep
    header = ["rank", "design", "worst max Re s (1/s)", "at (mu, k)", "worst min damping", "in its region everywhere"]
    body = [[str(r["rank"]), markdown_text(r["name"]), _number(r["worst_spectral_abscissa"]),
             "-" if r["at"] is None else f"({r['at'][0]:.4g}, {r['at'][1]:.4g})", _number(r["worst_min_damping"]),
             ("yes" if r["all_in_region"] else "no") + f" ({r['region']})"]
            for r in rows]
    return ["## Robustness over the [sweep] grid", "",
            f"mu in [{sw.mu.min:g}, {sw.mu.max:g}] ({sw.mu.n} points), k in [{sw.k.min:g}, {sw.k.max:g}] "
            f"({sw.k.n} points); rigid-body modes excluded. Ranked by the worst spectral abscissa. "
            "`locodesign sweep` adds response metrics and heatmaps.", "",
            markdown_table(header, body), ""]


def _number(value) -> str:
    return "-" if value is None or value != value else f"{value:.4e}"


def write_compare(result, out: Path, robustness=()) -> list[str]:
    """Write results.json, report.md, report.html, timings.json and the figures into ``out``.

    Every design is reported with its status and reason, also when none is
    ``"ok"``: the figures then show the open loop, and a figure with nothing
    to draw (one row per ok design) is left out.

    Returns
    -------
    list of str
        The names of the files written.
    """
    evaluations = [result.open_loop] + [ev for ev in result.evaluations if ev.status == "ok"]
    extra_sections = list(robustness_section(list(robustness), result.problem))
    extra_results = {"robustness": list(robustness)} if robustness else None
    drawn = {
        "Impulse responses (paper Figs. 2, 5 and 7)": figures.response_figure(
            evaluations, "impulse", out / "impulse.png", "Impulse response: unit force impulse on the engine"),
        "Initial-condition responses": figures.response_figure(
            evaluations, "initial", out / "initial.png", "Response from [simulation] x0"),
        "Step responses": figures.response_figure(
            evaluations, "step", out / "step.png", "Unit force step on the engine"),
        "Force and coupler deflection of each design, from [simulation] x0 (speed-task MPC: from rest)":
            figures.per_design_figure(evaluations[1:], "initial", out / "each_design.png",
                                      "Force and deflection of each design"),
        "Bode (paper Figs. 3 and 6)": figures.bode_figure(evaluations, out / "bode.png"),
        "Root locus (paper Fig. 4)": figures.root_locus_figure(evaluations, out / "root_locus.png"),
        "Pole map": figures.pole_map_figure(evaluations, out / "poles.png"),
    }
    drawn = {title: path for title, path in drawn.items() if path is not None}
    made = {title: path.name for title, path in drawn.items()}
    md = markdown_report(result, made, list(extra_sections))
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(html_report(markdown_body(result, list(extra_sections)), drawn))
    (out / "results.json").write_text(dumps(results_dict(result.open_loop, list(result.evaluations),
                                                         extra=extra_results)) + "\n")
    (out / "timings.json").write_text(dumps(timings_dict(result.evaluations)) + "\n")
    return ["results.json", "report.md", "report.html", "timings.json"] + list(made.values())
