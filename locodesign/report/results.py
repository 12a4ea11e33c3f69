"""results.json and ``eig --json``: the contract in DESIGN.md.

Strict JSON, one way for every file (results.json, sweep.json, ``mpc --json``,
``eig --json``): an infinite number (a response that never settles, a gain margin
that does not exist because the phase never crosses -180 deg) is the string
``"inf"`` or ``"-inf"``; ``null`` is a value that was not computed (NaN: a failed
sweep point, a step that applied no move); arrays are lists.  :func:`from_json`
reads the strings back as floats.  The schemas are in docs/schemas/.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from typing import TYPE_CHECKING

from .tables import metrics_run

if TYPE_CHECKING:
    from ..evaluate import Evaluation
    from ..analysis.modal import ModalTable


INFINITY = {math.inf: "inf", -math.inf: "-inf"}


def jsonable(value: Any) -> Any:
    """numpy, complex and non-finite values -> strict JSON values (``inf`` -> ``"inf"``, NaN -> null).

    Examples
    --------
    >>> jsonable({"margin": float("inf"), "failed": float("nan"), "K": np.array([[1.5, -np.inf]])})
    {'margin': 'inf', 'failed': None, 'K': [[1.5, '-inf']]}
    """
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (complex, np.complexfloating)):
        return {"real": jsonable(value.real), "imag": jsonable(value.imag)}
    if isinstance(value, (float, np.floating)):
        if math.isfinite(value):
            return float(value)
        return None if math.isnan(value) else INFINITY[float(value)]
    return value


# Fields that hold text (a design may be named "inf"): never read as numbers.
TEXT_KEYS = frozenset({"name", "method", "status", "message", "design", "backend", "kind", "notes", "reason",
                       "region", "measures", "source"})


def from_json(value: Any) -> Any:
    """The inverse of :func:`jsonable` for numbers: ``"inf"`` / ``"-inf"`` back to floats (text
    fields, :data:`TEXT_KEYS`, untouched), so that a file read back compares with the values written.

    Examples
    --------
    >>> from_json({"margin": "inf", "name": "inf", "x": [1, "-inf", None]})
    {'margin': inf, 'name': 'inf', 'x': [1, -inf, None]}
    """
    if isinstance(value, dict):
        return {k: v if k in TEXT_KEYS else from_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_json(v) for v in value]
    if value == "inf" or value == "-inf":
        return float(value)
    return value


def eigen_rows(table: ModalTable | None) -> list[dict] | None:
    """The modal table as JSON rows (``real, imag, damping, frequency, kind``), or None."""
    return None if table is None else table.rows()


def certificate_dict(cert) -> dict | None:
    """A certificate as JSON: kind, passed, checks, tolerance, notes."""
    if cert is None:
        return None
    return {"kind": cert.kind, "passed": cert.passed, "checks": dict(cert.checks), "tolerance": cert.tolerance,
            "notes": cert.notes}


def solver_dict(solver) -> dict | None:
    """The solver's name, words and iterations; times go to timings.json so that
    results.json is the same on every run of the same problem."""
    if solver is None:
        return None
    return {"name": solver.name, "status": solver.status, "iterations": solver.iterations}


def timings_dict(evaluations) -> dict:
    """Solver and closed-loop step times per design (they differ on every run, so not in results.json)."""
    out = {}
    for ev in evaluations:
        entry = dict(ev.timings)
        if ev.design is not None and ev.design.solver is not None:
            entry.update(solve_time=ev.design.solver.solve_time, build_time=ev.design.solver.build_time)
        if entry:
            out[ev.name] = entry
    return jsonable(out)


# The details every method reports in the same words (docs/metrics.md, "Details").
DETAIL_KEYS = ("gain", "damping", "requested_poles", "achieved_poles", "relative_pole_error", "eigenvector_condition",
               "worst_case", "gain_bound", "h2_cost", "h2_bound", "hinf_bound", "hinf_norm", "region",
               "unconstrained_gain_check", "scenarios", "infeasibility", "F_min", "F_max", "offset_free",
               "measured", "objective", "rounds", "gain_norm", "alpha", "load_scenarios", "newton_polish_steps")


def design_dict(ev: Evaluation, with_metrics: bool = True) -> dict:
    """One design of results.json (the contract in DESIGN.md)."""
    design = ev.design
    out = {
        "name": ev.name,
        "method": ev.method,
        "status": ev.status,
        "K": None if ev.K is None else np.asarray(ev.K).tolist(),
        "eigen": eigen_rows(ev.modal),
        "certificate": certificate_dict(design.certificate if design else None),
        "solver": solver_dict(design.solver if design else None),
        "message": ev.reason,
        "measures": design.measures if design is not None else "-",
        "metrics_from": metrics_run(ev),
    }
    if ev.coupler_forces is not None:
        out["coupler_forces"] = ev.coupler_forces.as_dict()
    if ev.task:
        out["task"] = [result.as_dict() for result in ev.task]
    if getattr(ev, "route", None) is not None:
        out["route"] = ev.route.as_dict()
    if with_metrics:
        out["metrics"] = dict(ev.metrics)
    if design is not None:
        details = {k: v for k, v in design.details.items() if k in DETAIL_KEYS}
        if details:
            out["details"] = details
    return jsonable(out)


def results_dict(open_loop: Evaluation, evaluations: list[Evaluation], with_metrics: bool = True,
                 extra: dict | None = None, problem: dict | None = None) -> dict:
    """results.json: the open loop's modal table and every design (the contract in DESIGN.md);
    with ``problem`` (:func:`~locodesign.report.document.problem_dict`) what the report needs to be
    written again from this file alone."""
    out = {"open_loop": {"eigen": eigen_rows(open_loop.modal)},
           "designs": [design_dict(ev, with_metrics) for ev in evaluations]}
    if problem is not None:
        out["problem"] = jsonable(problem)
    if extra:
        out.update(jsonable(extra))
    return out


def dumps(obj) -> str:
    """Strict JSON text of ``obj`` (infinite numbers as ``"inf"``, NaN as null)."""
    return json.dumps(jsonable(obj), indent=2, allow_nan=False)
