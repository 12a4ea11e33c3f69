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

import numpy as np

from ..analysis.modal import ModalTable
from .tables import (METRIC_LABELS, MODAL_HEADER, gain_text, markdown_table, metric_value, modal_header,
                     modal_rows)
from .text import markdown_text


def problem_dict(problem) -> dict:
    """What the report says of the problem, as results.json keeps it (``problem``): the file's
    name, the plant, the uncertainty box and the sweep grid, so that ``locodesign report`` can
    write the report again from results.json alone."""
    plant = problem.plant
    out = {"file": Path(problem.path).name if problem.path else None,
           "plant": {"masses": list(plant.masses), "stiffness": list(plant.stiffness),
                     "coupler_damping": list(plant.coupler_damping), "mu": plant.mu, "g": plant.g,
                     "powered": list(plant.powered), "state_names": list(plant.state_names)},
           "box": None, "sweep": None}
    if problem.box is not None:
        b = problem.box
        out["box"] = {"mu": [b.mu.low, b.mu.high], "k": [b.k.low, b.k.high]}
    if problem.sweep is not None:
        sw = problem.sweep
        out["sweep"] = {axis: {"min": r.min, "max": r.max, "n": r.n} for axis, r in (("mu", sw.mu), ("k", sw.k))}
    if getattr(problem, "train", None) is not None:
        out["route"] = problem.train.describe()
    return out


def plant_rows(plant: dict) -> list[list[str]]:
    """The plant table of the report: masses, stiffness, friction, gravity, powered units."""
    rows = [["masses (kg)", ", ".join(f"{m:g}" for m in plant["masses"])],
            ["coupler stiffness k (N/m)", ", ".join(f"{k:g}" for k in plant["stiffness"])],
            ["mu (s/m)", f"{plant['mu']:g}"], ["g (m/s^2)", f"{plant['g']:g}"],
            ["powered units (indices as in the file, from 0)", f"powered = {list(plant['powered'])}"]]
    if any(plant["coupler_damping"]):
        rows.insert(2, ["coupler damping (N s/m)", ", ".join(f"{c:g}" for c in plant["coupler_damping"])])
    return rows


def _number(value) -> float | None:
    return None if value is None else float(value)


def modal_from_rows(rows) -> ModalTable | None:
    """The modal table back from its results.json rows (``eigen``)."""
    if rows is None:
        return None
    origin = tuple(r["origin"] for r in rows) if rows and all("origin" in r for r in rows) else None
    return ModalTable(np.array([complex(r["real"], r["imag"]) for r in rows], dtype=complex),
                      np.array([np.nan if r["damping"] is None else r["damping"] for r in rows], dtype=float),
                      np.array([r["frequency"] for r in rows], dtype=float), tuple(r.get("kind", "") for r in rows),
                      origin=origin)


def metric_rows(designs: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The comparison table: a header and one row per metric, one column per design."""
    metrics = [d.get("metrics") or {} for d in designs]
    names = [m for m in METRIC_LABELS if any(m in ms for ms in metrics)]
    header = ["metric"] + [markdown_text(d["name"]) for d in designs]
    rows = [["measures"] + [markdown_text(d.get("measures", "-")) for d in designs],
            ["response metrics from"] + [markdown_text(d.get("metrics_from", "-")) for d in designs]]
    for m in names:
        label, unit = METRIC_LABELS[m]
        rows.append([f"{label}" + (f" ({unit})" if unit else "")] +
                    [metric_value(m, _number(ms.get(m))) if d["status"] in ("ok", "speed-limit") else d["status"]
                     for d, ms in zip(designs, metrics)])
    return header, rows


def certificate_text(cert: dict | None) -> str:
    """A design's certificate (results.json's ``certificate``) in one line: PASSED or FAILED, the
    checks and what was checked."""
    if cert is None:
        return "no certificate"
    checks = ", ".join(f"{k} = -" if v is None else f"{k} = {float(v):.3g}" for k, v in cert["checks"].items())
    return f"{'PASSED' if cert['passed'] else 'FAILED'} ({cert['kind']}: {checks}). {cert['notes']}"


def markdown_report(results: dict, figures: dict[str, str], timings: dict | None = None) -> str:
    """report.md: :func:`markdown_body` and the figures (``title -> file name``) as images."""
    out = [markdown_body(results, timings), "## Figures", ""]
    for title, name in figures.items():
        out += [f"### {markdown_text(title)}", "", f"![{markdown_text(title)}]({name})", ""]
    return "\n".join(out)


def markdown_body(results: dict, timings: dict | None = None) -> str:
    """Everything of the report but the figures, as Markdown, from results.json's content (read
    back with :func:`~locodesign.report.results.from_json`) and timings.json's; problem-file text
    escaped."""
    problem = results["problem"]
    plant = problem["plant"]
    title = markdown_text(problem["file"]) if problem.get("file") else "problem"
    out = [f"# locodesign report: {title}", "",
           "Feedback convention: u = -K x. State x = [" + ", ".join(map(markdown_text, plant["state_names"])) + "].",
           "", "## Plant", "", markdown_table(["parameter", "value"], plant_rows(plant)), ""]
    if problem.get("box") is not None:
        b = problem["box"]
        out += [f"Uncertainty box: mu in [{b['mu'][0]:g}, {b['mu'][1]:g}], k in [{b['k'][0]:g}, {b['k'][1]:g}] N/m.",
                ""]
    out += ["## Open loop", "",
            markdown_table(MODAL_HEADER, modal_rows(modal_from_rows(results["open_loop"]["eigen"]))), ""]
    designs = results["designs"]
    header, rows = metric_rows(designs)
    out += ["## Comparison", "", "Response metrics of the unit force impulse on the engine (1 N s; the paper's "
            "Figs. 2 and 5), except for a speed-task MPC: its run from rest to v_ref (the row \"response metrics "
            "from\" says which).", "", markdown_table(header, rows), ""]
    out += route_section(problem.get("route"), designs)
    for d in designs:
        out += [f"## {markdown_text(d['name'])} ({markdown_text(d['method'])})", "", f"Status: **{d['status']}**"
                + (f": {markdown_text(d['message'])}" if d.get("message") else ""), ""]
        if d.get("task"):
            out += [markdown_table(["plant (mu, k)", "speed task", "v1 at the end (m/s)", "time to the band (s)"],
                                   [[f"({t['mu']:g}, {t['k']:g})", "met" if t["met"] else
                                     ("limits cannot" if not t["feasible"] else "MISSED"),
                                     _fmt4(t["final_speed"]), _fmt4(t["time_to_band"])] for t in d["task"]]), ""]
        if d.get("K") is not None:
            out += [f"K = {gain_text(np.array(d['K'], dtype=float))}", ""]
        s = d.get("solver")
        if s:
            solve_time = ((timings or {}).get(d["name"]) or {}).get("solve_time")
            out += [f"Solver: {markdown_text(s['name'])}, status {markdown_text(repr(s['status']))}"
                    + (f", {s['iterations']} iterations" if s.get("iterations") is not None else "")
                    + (f", {float(solve_time) * 1e3:.3g} ms" if solve_time else ""), ""]
        out += [f"Certificate: {markdown_text(certificate_text(d.get('certificate')))}", ""]
        table = modal_from_rows(d.get("eigen"))
        if table is not None:
            out += [markdown_table(modal_header(table), modal_rows(table)), ""]
    out += robustness_section(results.get("robustness") or [], problem.get("sweep"))
    return "\n".join(out)


def _pairs(pairs, unit: str) -> str:
    return ", ".join(f"from {p:g} m: {v:g}{unit}" for p, v in pairs) or "none"


def route_section(route: dict | None, designs: list[dict]) -> list[str]:
    """The report's route section (Markdown lines): the track, the real train, how the linear designs
    were linearised, and every design's run over the route (results.json's ``route`` entries)."""
    if route is None:
        return []
    r = route["resistance"]
    same = lambda values: f"{values[0]:g}" if len(set(values)) == 1 else ", ".join(f"{v:g}" for v in values)
    lines = ["## Route (nonlinear train)", "",
             f"Route {route['length']:g} m, cruise v_ref = {route['v_ref']:g} m/s; grade (rise/run) "
             f"{_pairs(route['grade'], '')}; speed limits {_pairs(route['speed_limit'], ' m/s')} (kept by the whole "
             f"train; the planned speed stays {route['margin']:g} m/s below, accelerates and brakes at "
             f"{route['accel']:g} m/s^2, looks {route['lookahead']:g} s ahead); units {route['unit_spacing']:g} m "
             f"apart; at most {route['t_max']:g} s.", "",
             f"Davis resistance per unit A + B v + C v^2: A = {same(r['A'])} N, B = {same(r['B'])} N s/m, "
             f"C = {same(r['C'])} N s^2/m^2. Coupler slack {same(route['slack']) if route['slack'] else '-'} m"
             + (", stiffening " + ", ".join(f"{k:g} N/m beyond {p:g} m" for p, k in route["stiffening"])
                if route["stiffening"] else "") + ".", "",
             f"**Linearisation:** every design was made on the linear model with mu = {route['linearised_mu']:.6g} "
             f"(the Davis law linearised at v_ref: sum(B + 2 C v_ref) / (g sum M)); the route runs are on the "
             "nonlinear train (docs/usage.md, \\[route\\]).", ""]
    rows = []
    for d in designs:
        run = d.get("route")
        if run is None:
            continue
        m = run["metrics"]
        rows.append([markdown_text(d["name"]), "**" + run["status"] + "**", _fmt4(m.get("route_time")),
                     _fmt4(m.get("route_traction_work")), _fmt4(m.get("route_braking_work")),
                     ", ".join(_fmt4(v) for v in run["peak_tension"]) or "-",
                     ", ".join(_fmt4(v) for v in run["peak_compression"]) or "-",
                     _fmt4(m.get("route_max_speed_excess")), _fmt4(m.get("route_distance_over_limit"))])
    if rows:
        lines += [markdown_table(["design", "route", "time (s)", "traction work (J)", "braking work (J)",
                                  "peak tension per coupler (N)", "peak compression per coupler (N)",
                                  "over a limit by (m/s)", "distance over (m)"], rows), ""]
        for d in designs:
            run = d.get("route")
            if run is not None and run["message"]:
                lines += [f"{markdown_text(d['name'])}: {markdown_text(run['message'])}.", ""]
    return lines


def _fmt4(value) -> str:
    return "-" if value is None else f"{float(value):.4g}"


def robustness_section(rows, sweep: dict | None) -> list[str]:
    """The report's ranking of the designs over the [sweep] grid (Markdown lines)."""
    if not rows or sweep is None:
        return []
    header = ["rank", "design", "worst max Re s (1/s)", "at (mu, k)", "worst min damping", "in its region everywhere"]
    body = [[str(r["rank"]), markdown_text(r["name"]), _sci(r["worst_spectral_abscissa"]),
             "-" if r["at"] is None else f"({r['at'][0]:.4g}, {r['at'][1]:.4g})", _sci(r["worst_min_damping"]),
             ("yes" if r["all_in_region"] else "no") + f" ({markdown_text(r['region'])})"]
            for r in rows]
    mu, k = sweep["mu"], sweep["k"]
    return ["## Robustness over the [sweep] grid", "",
            f"mu in [{mu['min']:g}, {mu['max']:g}] ({mu['n']} points), k in [{k['min']:g}, {k['max']:g}] "
            f"({k['n']} points); rigid-body modes excluded. Ranked by the worst spectral abscissa. "
            "`locodesign sweep` adds response metrics and one figure per metric (sweep.html).", "",
            markdown_table(header, body), ""]


def _sci(value) -> str:
    return "-" if value is None or value != value else f"{float(value):.4e}"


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
