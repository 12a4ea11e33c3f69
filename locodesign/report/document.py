"""report.md and a self-contained report.html (figures embedded as data URIs)."""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

from ..plant import Plant
from .tables import (METRIC_LABELS, MODAL_HEADER, gain_text, markdown_table, metric_value, modal_rows)


def plant_rows(plant: Plant) -> list[list[str]]:
    rows = [["masses (kg)", ", ".join(f"{m:g}" for m in plant.masses)],
            ["coupler stiffness k (N/m)", ", ".join(f"{k:g}" for k in plant.stiffness)],
            ["mu", f"{plant.mu:g}"], ["g (m/s^2)", f"{plant.g:g}"],
            ["powered units", ", ".join(str(i + 1) for i in plant.powered)]]
    if any(plant.coupler_damping):
        rows.insert(2, ["coupler damping (N s/m)", ", ".join(f"{c:g}" for c in plant.coupler_damping)])
    return rows


def metric_rows(evaluations) -> tuple[list[str], list[list[str]]]:
    names = [m for m in METRIC_LABELS if any(m in ev.metrics for ev in evaluations)]
    header = ["metric"] + [ev.name for ev in evaluations]
    rows = []
    for m in names:
        label, unit = METRIC_LABELS[m]
        rows.append([f"{label}" + (f" ({unit})" if unit else "")] +
                    [metric_value(m, ev.metrics.get(m)) if ev.status == "ok" else ev.status for ev in evaluations])
    return header, rows


def certificate_text(design) -> str:
    cert = design.certificate if design else None
    if cert is None:
        return "no certificate"
    checks = ", ".join(f"{k} = {v:.3g}" for k, v in cert.checks.items())
    return f"{'PASSED' if cert.passed else 'FAILED'} ({cert.kind}: {checks}). {cert.notes}"


def markdown_report(result, figures: dict[str, str], extra_sections: list[str] = ()) -> str:
    problem = result.problem
    out = [f"# locodesign report: {Path(problem.path).name if problem.path else 'problem'}", "",
           "Feedback convention: u = -K x. State x = [" + ", ".join(problem.plant.state_names) + "].", "",
           "## Plant", "", markdown_table(["parameter", "value"], plant_rows(problem.plant)), ""]
    if problem.box is not None:
        b = problem.box
        out += [f"Uncertainty box: mu in [{b.mu.low:g}, {b.mu.high:g}], k in [{b.k.low:g}, {b.k.high:g}] N/m.", ""]
    out += ["## Open loop", "", markdown_table(MODAL_HEADER, modal_rows(result.open_loop.modal)), ""]
    header, rows = metric_rows(result.evaluations)
    out += ["## Comparison", "", markdown_table(header, rows), ""]
    for ev in result.evaluations:
        out += [f"## {ev.name} ({ev.method})", "", f"Status: **{ev.status}**"
                + (f": {ev.reason}" if ev.reason else ""), ""]
        if ev.task:
            out += [markdown_table(["plant (mu, k)", "speed task", "v1 at the end (m/s)", "time to the band (s)"],
                                   [[f"({t.mu:g}, {t.k:g})", "met" if t.met else ("limits cannot" if not t.feasible
                                                                                else "MISSED"),
                                     f"{t.final_speed:.4g}", f"{t.time_to_band:.4g}"] for t in ev.task]), ""]
        if ev.K is not None:
            out += [f"K = {gain_text(ev.K)}", ""]
        if ev.design and ev.design.solver:
            s = ev.design.solver
            out += [f"Solver: {s.name}, status {s.status!r}"
                    + (f", {s.iterations} iterations" if s.iterations is not None else "")
                    + (f", {s.solve_time * 1e3:.3g} ms" if s.solve_time else ""), ""]
        out += [f"Certificate: {certificate_text(ev.design)}", ""]
        if ev.modal is not None:
            out += [markdown_table(MODAL_HEADER, modal_rows(ev.modal)), ""]
    out += list(extra_sections)
    out += ["## Figures", ""]
    for title, name in figures.items():
        out += [f"### {title}", "", f"![{title}]({name})", ""]
    return "\n".join(out)


def html_report(markdown: str, out_dir: Path) -> str:
    """A small markdown-to-HTML rendering of our own reports, figures inlined."""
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
            cells = [[html.escape(c.strip().replace("\\|", "|")) for c in re.split(r"(?<!\\)\|", row.strip()[1:-1])]
                     for row in block]
            head, rows = cells[0], cells[2:]
            body.append("<table><thead><tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr></thead><tbody>"
                        + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
                        + "</tbody></table>")
            continue
        m = re.match(r"!\[(.*)\]\((.*)\)", line)
        if m:
            data = base64.b64encode((out_dir / m.group(2)).read_bytes()).decode()
            body.append(f'<img alt="{html.escape(m.group(1))}" src="data:image/png;base64,{data}">')
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line[level:].strip())}</h{level}>")
        elif line.strip():
            text = html.escape(line)
            text = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", text)
            body.append(f"<p>{text}</p>")
        i += 1
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
             "table{border-collapse:collapse;margin:1em 0;font-size:0.9em}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}th{background:#f3f3f3}"
             "img{max-width:100%;display:block;margin:1em 0}")
    return ("<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>locodesign report</title>"
            f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
