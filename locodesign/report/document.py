"""report.md and a self-contained report.html (figures embedded as data URIs).

Text from the problem file is escaped (:mod:`.text`) wherever it enters the
Markdown, and the HTML writer embeds only the figure files it is handed: it
never reads a path out of the Markdown text.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

from ..model.plant import Plant
from .tables import (METRIC_LABELS, MODAL_HEADER, gain_text, markdown_table, metric_value, metrics_run,
                     modal_header, modal_rows)
from .text import markdown_text


def plant_rows(plant: Plant) -> list[list[str]]:
    """The plant table of the report: masses, stiffness, friction, gravity, powered units."""
    rows = [["masses (kg)", ", ".join(f"{m:g}" for m in plant.masses)],
            ["coupler stiffness k (N/m)", ", ".join(f"{k:g}" for k in plant.stiffness)],
            ["mu", f"{plant.mu:g}"], ["g (m/s^2)", f"{plant.g:g}"],
            ["powered units (indices as in the file, from 0)", f"powered = {list(plant.powered)}"]]
    if any(plant.coupler_damping):
        rows.insert(2, ["coupler damping (N s/m)", ", ".join(f"{c:g}" for c in plant.coupler_damping)])
    return rows


def metric_rows(evaluations) -> tuple[list[str], list[list[str]]]:
    """The comparison table: a header and one row per metric, one column per design."""
    names = [m for m in METRIC_LABELS if any(m in ev.metrics for ev in evaluations)]
    header = ["metric"] + [markdown_text(ev.name) for ev in evaluations]
    rows = [["measures"] + [markdown_text(ev.design.measures) if ev.design is not None else "-" for ev in evaluations],
            ["response metrics from"] + [metrics_run(ev) for ev in evaluations]]
    for m in names:
        label, unit = METRIC_LABELS[m]
        rows.append([f"{label}" + (f" ({unit})" if unit else "")] +
                    [metric_value(m, ev.metrics.get(m)) if ev.status == "ok" else ev.status for ev in evaluations])
    return header, rows


def certificate_text(design) -> str:
    """A design's certificate in one line: PASSED or FAILED, the checks and what was checked."""
    cert = design.certificate if design else None
    if cert is None:
        return "no certificate"
    checks = ", ".join(f"{k} = {v:.3g}" for k, v in cert.checks.items())
    return f"{'PASSED' if cert.passed else 'FAILED'} ({cert.kind}: {checks}). {cert.notes}"


def markdown_report(result, figures: dict[str, str], extra_sections: list[str] = ()) -> str:
    """report.md: :func:`markdown_body` and the figures (``title -> file name``) as images."""
    out = [markdown_body(result, extra_sections), "## Figures", ""]
    for title, name in figures.items():
        out += [f"### {markdown_text(title)}", "", f"![{markdown_text(title)}]({name})", ""]
    return "\n".join(out)


def markdown_body(result, extra_sections: list[str] = ()) -> str:
    """Everything of the report but the figures, as Markdown; problem-file text escaped."""
    problem = result.problem
    title = markdown_text(Path(problem.path).name) if problem.path else "problem"
    out = [f"# locodesign report: {title}", "",
           "Feedback convention: u = -K x. State x = [" + ", ".join(problem.plant.state_names) + "].", "",
           "## Plant", "", markdown_table(["parameter", "value"], plant_rows(problem.plant)), ""]
    if problem.box is not None:
        b = problem.box
        out += [f"Uncertainty box: mu in [{b.mu.low:g}, {b.mu.high:g}], k in [{b.k.low:g}, {b.k.high:g}] N/m.", ""]
    out += ["## Open loop", "", markdown_table(MODAL_HEADER, modal_rows(result.open_loop.modal)), ""]
    header, rows = metric_rows(result.evaluations)
    out += ["## Comparison", "", "Response metrics of the unit force impulse on the engine (1 N s; the paper's "
            "Figs. 2 and 5), except for a speed-task MPC: its run from rest to v_ref (the row \"response metrics "
            "from\" says which).", "", markdown_table(header, rows), ""]
    for ev in result.evaluations:
        out += [f"## {markdown_text(ev.name)} ({ev.method})", "", f"Status: **{ev.status}**"
                + (f": {markdown_text(ev.reason)}" if ev.reason else ""), ""]
        if ev.task:
            out += [markdown_table(["plant (mu, k)", "speed task", "v1 at the end (m/s)", "time to the band (s)"],
                                   [[f"({t.mu:g}, {t.k:g})", "met" if t.met else ("limits cannot" if not t.feasible
                                                                                else "MISSED"),
                                     f"{t.final_speed:.4g}", f"{t.time_to_band:.4g}"] for t in ev.task]), ""]
        if ev.K is not None:
            out += [f"K = {gain_text(ev.K)}", ""]
        if ev.design and ev.design.solver:
            s = ev.design.solver
            out += [f"Solver: {markdown_text(s.name)}, status {markdown_text(repr(s.status))}"
                    + (f", {s.iterations} iterations" if s.iterations is not None else "")
                    + (f", {s.solve_time * 1e3:.3g} ms" if s.solve_time else ""), ""]
        out += [f"Certificate: {markdown_text(certificate_text(ev.design))}", ""]
        if ev.modal is not None:
            out += [markdown_table(modal_header(ev.modal), modal_rows(ev.modal)), ""]
    out += list(extra_sections)
    return "\n".join(out)


_ESCAPED = re.compile(r"\\([!-/:-@\[-`{-~])")   # a backslash before ASCII punctuation


def _inline(text: str) -> str:
    """One line of our Markdown as HTML: backslash escapes become the literal
    character, ``**bold**`` becomes strong, everything else is escaped text."""
    parts = _ESCAPED.split(text)   # [plain, escaped char, plain, escaped char, ...]
    out = []
    for i, part in enumerate(parts):
        if i % 2:
            out.append(html.escape(part))
        else:
            out.append(re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", html.escape(part)))
    return "".join(out)


def html_report(markdown: str, figures: dict[str, Path] | None = None, title: str = "locodesign report") -> str:
    """A small Markdown-to-HTML rendering of :func:`markdown_body`, then the figures inlined.

    Parameters
    ----------
    markdown : str
        Our own Markdown (headings, paragraphs, ``**bold**``, pipe tables).
        Image syntax in it is text: nothing is read from a path written there.
    figures : dict, optional
        ``title -> path`` of the figure files this run wrote; only these are embedded.
    title : str
        The page title (the browser tab).

    Returns
    -------
    str
        A self-contained HTML document.
    """
    body = []
    lines = markdown.split("\n")
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("|"):
            block = []
            while i < len(lines) and lines[i].startswith("|"):
                block.append(lines[i])
                i += 1
            cells = [[_inline(c.strip()) for c in re.split(r"(?<!\\)\|", row.strip()[1:-1])] for row in block]
            head, rows = cells[0], cells[2:]
            body.append("<table><thead><tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr></thead><tbody>"
                        + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
                        + "</tbody></table>")
            continue
        if line.startswith("#"):
            level = min(6, len(line) - len(line.lstrip("#")))
            body.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            body.append(f"<p>{_inline(line)}</p>")
        i += 1
    if figures:
        body.append("<h2>Figures</h2>")
        for caption, path in figures.items():
            data = base64.b64encode(Path(path).read_bytes()).decode()
            body += [f"<h3>{html.escape(caption)}</h3>",
                     f'<img alt="{html.escape(caption, quote=True)}" src="data:image/png;base64,{data}">']
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
             "table{border-collapse:collapse;margin:1em 0;font-size:0.9em}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}th{background:#f3f3f3}"
             "img{max-width:100%;display:block;margin:1em 0}")
    return ("<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>" + html.escape(title) + "</title>"
            f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
