"""The sweep's outputs: sweep.json (the contract in docs/usage.md), sweep.npz, the small-multiples
figures (one per metric, a panel per design) and the sweep report, sweep.md / sweep.html.

Report code: it formats a :class:`~locodesign.sweep.SweepResult`, never computes one.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from .document import html_report
from .results import jsonable
from .tables import markdown_table
from .text import markdown_text

SLUG_CHARS = 40   # of a design name in a file name (the file name stays short and unique)

LABELS = {"spectral_abscissa": "max Re s (1/s), rigid modes excluded", "min_damping": "min damping",
          "in_region": "poles in the design's region (1 = yes)", "settling_time_v1": "settling time of v1 (s)",
          "settling_time_deflection": "settling time of the deflection (s)",
          "peak_deflection": "peak coupler deflection (m)", "peak_force": "peak |F| (N)",
          "max_force_violation": "force limit exceeded by (N)",
          "task_met": "speed task met (1 = yes)", "task_feasible": "speed task possible within the limits (1 = yes)"}


def sweep_dict(result, problem) -> dict:
    """sweep.json: per design and metric an array ``[i_mu][i_k]``, the worst case, failures (docs/usage.md)."""
    out = {"mu": result.mu, "k": result.k, "designs": {}}
    for name, metrics in result.designs.items():
        out["designs"][name] = dict(metrics, status=result.status.get(name), worst=result.worst(name),
                                    failed_points=len(result.failures.get(name, [])),
                                    failures=result.failures.get(name, [])[:20],
                                    task_missed_points=result.task_missed(name))
    if result.samples is not None:
        out["samples"] = {"points": result.samples, "designs": result.sample_metrics}
    if result.trains is not None:
        out["trains"] = {"masses": result.trains["masses"], "mu": result.trains["mu"], "k": result.trains["k"],
                         "designs": {name: dict(metrics, report=result.train_report(name))
                                     for name, metrics in result.train_metrics.items()}}
    if problem.box is not None:
        b = problem.box
        out["box"] = {"mu": [b.mu.low, b.mu.high], "k": [b.k.low, b.k.high]}
    out["nominal"] = {"mu": problem.plant.mu, "k": problem.plant.k}
    return jsonable(out)


def ranking_rows(result) -> list[dict]:
    """The designs ranked by their worst spectral abscissa over the grid (the slowest decay anywhere);
    a design with none (every point failed) comes last."""
    rows = []
    for name in result.designs:
        w = result.worst(name)
        sa = w.get("spectral_abscissa")
        rows.append({"name": name, "worst": w,
                     "key": sa["value"] if sa is not None and np.isfinite(sa["value"]) else np.inf})
    rows.sort(key=lambda r: r["key"])
    return rows


def sweep_markdown(result, problem, figures: dict[str, str] | None = None) -> str:
    """sweep.md: the grid, each design's status and failure counts, the ranking and the worst cases;
    with ``figures`` (``title -> file name``) the figures as images."""
    title = markdown_text(Path(problem.path).name) if problem.path else "problem"
    mu, k = result.mu, result.k
    out = [f"# locodesign sweep: {title}", "",
           f"Grid: mu in [{mu.min():g}, {mu.max():g}] s/m ({len(mu)} points) x k in [{k.min():g}, {k.max():g}] N/m "
           f"({len(k)} points)" + (f", plus {len(result.samples)} random points in the box"
                                   if result.samples is not None else "")
           + f": {result.points} points per design. Rigid-body modes excluded.", ""]
    if problem.box is not None:
        b = problem.box
        out += [f"Design box ([uncertainty], dashed in the figures): mu in [{b.mu.low:g}, {b.mu.high:g}], "
                f"k in [{b.k.low:g}, {b.k.high:g}] N/m; nominal (star) mu = {problem.plant.mu:g}, "
                f"k = {problem.plant.k:g}.", ""]
    status = []
    for name in result.designs:
        failed = result.failures.get(name, [])
        first = "-" if not failed else (f"({failed[0]['mu']:.4g}, {failed[0]['k']:.4g}): "
                                        + markdown_text(failed[0]["reason"]))
        status.append([markdown_text(name), f"**{result.status.get(name, 'ok')}**", f"{len(failed)} of {result.points}",
                       str(result.task_missed(name)), first])
    out += ["## Status", "", markdown_table(["design", "status", "failed points", "speed task missed at",
                                             "first failure"], status), ""]
    metrics = [m for m in LABELS if any(m in result.worst(n) for n in result.designs)]
    header = ["rank", "design"] + [LABELS[m] for m in metrics]
    body = []
    for rank, row in enumerate(ranking_rows(result), 1):
        cells = [str(rank), markdown_text(row["name"])]
        for m in metrics:
            w = row["worst"].get(m)
            values = result.designs[row["name"]].get(m)
            cells.append("-" if w is None else f"{w['value']:.4g} everywhere" if _constant(values)
                         else f"{w['value']:.4g} at ({w['mu']:.4g}, {w['k']:.4g})")
        body.append(cells)
    out += ["## Worst case of each design, ranked by the worst spectral abscissa", "",
            "Each cell: the worst value over the grid and where it is, (mu, k).", "",
            markdown_table(header, body), ""]
    out += trains_section(result)
    if figures:
        out += ["## Figures", ""]
        for fig_title, name in figures.items():
            out += [f"### {markdown_text(fig_title)}", "", f"![{markdown_text(fig_title)}]({name})", ""]
    return "\n".join(out)


def trains_section(result) -> list[str]:
    """The sampled robustness report over uncertain loads (Markdown lines; none without trains)."""
    if result.trains is None:
        return []
    n = len(result.trains["mu"])
    masses = np.asarray(result.trains["masses"])
    rows = []
    for name in result.train_metrics:
        r = result.train_report(name)
        w = r["worst"]
        worst = "-" if w is None else (f"train {w['index']}: max Re s {w['spectral_abscissa']:.4g} "
                                       f"({'meets' if w['met'] else 'misses'}), (mu, k) = ({w['mu']:.4g}, "
                                       f"{w['k']:.4g}), masses {min(w['masses']):.4g} to {max(w['masses']):.4g} kg")
        rows.append([markdown_text(name), f"{r['met']} of {r['trains']}", f"{r['fraction']:.4f}",
                     f"{r['lower_bound_95']:.4f}", worst])
    epsilon = 1.0 - 0.05 ** (1.0 / n)
    return ["## Sampled trains (uncertain loads)", "",
            f"{n} trains sampled: each unit's mass from [uncertainty] mass (masses {masses.min():.4g} to "
            f"{masses.max():.4g} kg), (mu, k) uniform over the grid's box. A design meets a train when its "
            "closed-loop poles are in its region (stable without one) and, for MPC, its runs hold every force "
            "and deflection limit and meet the speed task where the limits allow it. The lower bound is the "
            "one-sided 95 % Clopper-Pearson bound on the fraction of all such trains the design meets; the "
            "masses are sampled, so nothing here is a guarantee over every load (A is not affine in the "
            f"masses). With all {n} met, P(miss) <= {epsilon:.3g} with 95 % confidence.", "",
            markdown_table(["design", "trains met", "fraction", "95 % lower bound", "worst train"], rows), ""]


def write_sweep(result, problem, out) -> list[str]:
    """Write sweep.json, sweep.npz, one small-multiples figure per metric, sweep.md and sweep.html
    into ``out``; the names of the files written."""
    from .figures import small_multiples_figure

    (out / "sweep.json").write_text(json.dumps(sweep_dict(result, problem), allow_nan=False) + "\n")
    arrays = {"mu": result.mu, "k": result.k}
    for name, metrics in result.designs.items():
        for metric, values in metrics.items():
            arrays[f"{name}/{metric}"] = np.asarray(values, dtype=float)
    np.savez_compressed(out / "sweep.npz", **arrays)
    nominal = (problem.plant.mu, problem.plant.k)
    drawn = {}
    for metric in sweep_metrics(result):
        maps = {name: np.asarray(m[metric], dtype=float) for name, m in result.designs.items()
                if metric in m and not np.all(np.isnan(np.asarray(m[metric], dtype=float)))}
        if not maps:
            continue
        worst = {}
        for name, values in maps.items():
            w = result.worst(name).get(metric)   # a constant map has no worst point to mark
            worst[name] = None if w is None or _constant(values) else (w["mu"], w["k"])
        text = LABELS.get(metric, metric)
        drawn[text] = small_multiples_figure(result.mu, result.k, maps, out / f"sweep_{metric}.png", text,
                                             problem.box, nominal, worst, text)
    (out / "sweep.md").write_text(sweep_markdown(result, problem, {t: p.name for t, p in drawn.items()}))
    (out / "sweep.html").write_text(html_report(sweep_markdown(result, problem), drawn, title="locodesign sweep"))
    return ["sweep.json", "sweep.npz", "sweep.md", "sweep.html"] + [p.name for p in drawn.values()]


def _constant(values) -> bool:
    """A map with one value at every point (nan where a point failed does not count)."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    return v.size > 0 and bool(np.all(v == v[0]))


def sweep_metrics(result) -> list[str]:
    """The metrics of any design, in the order of :data:`LABELS` (then any other, sorted)."""
    present = {m for metrics in result.designs.values() for m in metrics}
    return [m for m in LABELS if m in present] + sorted(present - set(LABELS))


def file_stems(names: list[str]) -> dict[str, str]:
    """A short file-name stem per design name, distinct for distinct names.

    A name made of letters, digits, ``-`` and ``_`` (at most ``SLUG_CHARS``) is its
    own stem; any other gets its slug plus 6 hex digits of its hash, so that
    ``"a b"`` and ``"a_b"`` never share a file.

    Examples
    --------
    >>> stems = file_stems(["lqr", "a b", "a_b"])
    >>> stems["lqr"], stems["a_b"], stems["a b"].startswith("a_b-")
    ('lqr', 'a_b', True)
    """
    stems = {}
    for name in names:
        slug = "".join(c if c.isascii() and (c.isalnum() or c in "-_") else "_" for c in name)[:SLUG_CHARS]
        if slug != name:
            slug += "-" + hashlib.sha1(name.encode()).hexdigest()[:6]
        stems[name] = slug
    if len(set(stems.values())) < len(stems):   # a plain name that looks like another's slug-hash
        stems = {name: f"{i:03d}-{stem}" for i, (name, stem) in enumerate(stems.items())}
    return stems
