"""The sweep's outputs: sweep.json (the contract in docs/usage.md), sweep.npz and the heatmaps.

Report code: it formats a :class:`~locodesign.sweep.SweepResult`, never computes one.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from .results import jsonable
from .text import plot_label

SLUG_CHARS = 40   # of a design name in a heatmap's file name (the file name stays short and unique)

LABELS = {"spectral_abscissa": "max Re s (1/s), rigid modes excluded", "min_damping": "min damping",
          "in_region": "poles in the design's region (1 = yes)", "settling_time_v1": "settling time of v1 (s)",
          "settling_time_deflection": "settling time of the deflection (s)",
          "peak_deflection": "peak coupler deflection (m)", "peak_force": "peak |F| (N)",
          "max_force_violation": "force limit exceeded by (N)"}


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
    if problem.box is not None:
        b = problem.box
        out["box"] = {"mu": [b.mu.low, b.mu.high], "k": [b.k.low, b.k.high]}
    out["nominal"] = {"mu": problem.plant.mu, "k": problem.plant.k}
    return jsonable(out)


def write_sweep(result, problem, out) -> list[str]:
    """Write sweep.json, sweep.npz and the heatmaps into ``out``; the names of the files written."""
    from .figures import heatmap_figure

    (out / "sweep.json").write_text(json.dumps(sweep_dict(result, problem), allow_nan=False) + "\n")
    arrays = {"mu": result.mu, "k": result.k}
    for name, metrics in result.designs.items():
        for metric, values in metrics.items():
            arrays[f"{name}/{metric}"] = np.asarray(values, dtype=float)
    np.savez_compressed(out / "sweep.npz", **arrays)
    written = ["sweep.json", "sweep.npz"]
    nominal = (problem.plant.mu, problem.plant.k)
    stems = file_stems(list(result.designs))
    for name, metrics in result.designs.items():
        for metric, values in metrics.items():
            if np.all(np.isnan(np.asarray(values, dtype=float))):
                continue
            file = f"sweep_{stems[name]}_{metric}.png"
            heatmap_figure(result.mu, result.k, values, out / file, f"{plot_label(name)}: {LABELS.get(metric, metric)}",
                           problem.box, nominal, LABELS.get(metric, metric))
            written.append(file)
    return written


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
