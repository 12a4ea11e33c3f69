"""results.json and ``eig --json``: the contract in DESIGN.md.

Strict JSON: a number that is not finite (a response that never settles, a
margin that does not exist) is written as ``null``; arrays are lists.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..evaluate import Evaluation
    from ..analysis.modal import ModalTable


def jsonable(value: Any) -> Any:
    """numpy, complex and non-finite values -> strict JSON values."""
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
        return float(value) if math.isfinite(value) else None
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
               "unconstrained_gain_check", "scenarios", "infeasibility", "F_min", "F_max", "offset_free")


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
    }
    if ev.task:
        out["task"] = [result.as_dict() for result in ev.task]
    if with_metrics:
        out["metrics"] = dict(ev.metrics)
    if design is not None:
        details = {k: v for k, v in design.details.items() if k in DETAIL_KEYS}
        if details:
            out["details"] = details
    return jsonable(out)


def results_dict(open_loop: Evaluation, evaluations: list[Evaluation], with_metrics: bool = True,
                 extra: dict | None = None) -> dict:
    """results.json: the open loop's modal table and every design (the contract in DESIGN.md)."""
    out = {"open_loop": {"eigen": eigen_rows(open_loop.modal)},
           "designs": [design_dict(ev, with_metrics) for ev in evaluations]}
    if extra:
        out.update(jsonable(extra))
    return out


def dumps(obj) -> str:
    """Strict JSON text of ``obj`` (non-finite numbers as null)."""
    return json.dumps(jsonable(obj), indent=2, allow_nan=False)
