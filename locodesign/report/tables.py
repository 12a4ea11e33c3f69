"""Plain-text and markdown tables: the modal table as the paper prints it, metrics.

Numbers are printed from the same arrays the JSON holds, in the paper's
``%.2e`` format by default; a rigid-body mode prints as ``0`` with damping
``-`` and its label, never with a made-up damping.
"""

from __future__ import annotations

import math

import numpy as np

from ..analysis.modal import RIGID_BODY, ModalTable

METRIC_LABELS = {
    "spectral_abscissa": ("spectral abscissa", "1/s"),
    "min_damping": ("min damping", ""),
    "settling_time_v1": ("settling time v1", "s"),
    "settling_time_deflection": ("settling time deflection", "s"),
    "peak_deflection": ("peak coupler deflection", "m"),
    "peak_force": ("peak force", "N"),
    "peak_tension": ("peak coupler tension", "N"),
    "peak_compression": ("peak coupler compression", "N"),
    "control_energy": ("control energy int F^2 dt", "N^2 s"),
    "gain_margin_db": ("gain margin", "dB"),
    "phase_margin_deg": ("phase margin", "deg"),
    "rigid_body_modes": ("rigid-body modes", ""),
    "max_force_violation": ("force limit exceeded by", "N"),
    "max_constraint_violation": ("QP row violation (rate N, deflection m)", ""),
    "noise_rms_force": ("RMS force from the sensor noise", "N"),
    "noise_rms_deflection": ("RMS deflection from the sensor noise", "m"),
    "recovered_steps": ("MPC steps recovered by a second solver", ""),
    "fallback_steps": ("MPC steps on the shifted plan", ""),
    "softened_steps": ("MPC steps with the hard deflection limit softened", ""),
    "deflection_excess": ("deflection limit exceeded by", "m"),
    "coupler_excess": ("coupler force limit exceeded by", "N"),
    "task_met": ("speed task met (1 = yes)", ""),
    "time_to_band": ("speed task: time to the band", "s"),
    "final_speed_error": ("speed task: final v1 - v_ref", "m/s"),
    # over the route, on the nonlinear train (docs/metrics.md, "Route")
    "route_time": ("route: time to the end", "s"),
    "route_traction_work": ("route: traction work", "J"),
    "route_braking_work": ("route: braking work", "J"),
    "route_peak_force": ("route: peak force", "N"),
    "route_peak_tension": ("route: peak coupler tension", "N"),
    "route_peak_compression": ("route: peak coupler compression", "N"),
    "route_max_speed_excess": ("route: over a speed limit by", "m/s"),
    "route_distance_over_limit": ("route: distance over a limit", "m"),
}


def metrics_run(ev) -> str:
    """Which run a design's response metrics come from: the unit impulse on the engine, or for a
    speed-task MPC the run from rest to v_ref (docs/metrics.md)."""
    policy = getattr(ev.design, "controller", None) if ev.design is not None else None
    v_ref = getattr(policy, "v_ref", None)
    return "impulse" if v_ref is None else f"rest to v_ref = {v_ref:g} m/s"


def fmt(x: float | None, digits: int = 3) -> str:
    """A number in ``%.{digits-1}e`` form; ``inf``, ``-`` for missing."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits - 1}e}"


def eigenvalue_text(s: complex, digits: int = 3) -> str:
    """``-6.43e-02 + 4.93e-01i`` as the paper prints a pole."""
    if s.imag == 0:
        return fmt(s.real, digits) if s != 0 else "0"
    sign = "+" if s.imag > 0 else "-"
    return f"{fmt(s.real, digits)} {sign} {fmt(abs(s.imag), digits)}i"


def modal_rows(table: ModalTable, digits: int = 3) -> list[list[str]]:
    """Rows ``[eigenvalue, damping, frequency, kind]`` as strings (``+ [origin]`` with a dynamic
    controller: whether the mode is the plant's or the controller's)."""
    rows = []
    for i, (s, z, w, kind) in enumerate(zip(table.poles, table.damping, table.frequency, table.kind)):
        row = [eigenvalue_text(complex(s), digits), "-" if kind == RIGID_BODY else fmt(float(z), digits),
               fmt(float(w), digits) if kind != RIGID_BODY else "0", kind]
        if table.origin is not None:
            row.append(table.origin[i])
        rows.append(row)
    return rows


MODAL_HEADER = ["Eigenvalue", "Damping", "Frequency (rad/s)", "Mode"]


def modal_header(table: ModalTable) -> list[str]:
    """The header of :func:`modal_rows` for ``table``."""
    return MODAL_HEADER + (["Origin"] if table.origin is not None else [])


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table; a literal ``|`` in a cell is escaped so it cannot split the cell."""
    cell = lambda c: str(c).replace("|", "\\|")   # a literal | (as in |s| <= 2) must not split the cell
    lines = ["| " + " | ".join(map(cell, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return "\n".join(lines)


def metric_value(name: str, value: float | None) -> str:
    """A metric as the tables print it (counts as integers, the rest in 4 significant digits)."""
    if name in ("rigid_body_modes", "recovered_steps", "fallback_steps", "softened_steps", "task_met"):
        return "-" if value is None else str(int(value))
    return fmt(value, 4)


def gain_text(K) -> str:
    """A gain matrix as ``[row]; [row]`` with 6 significant digits."""
    if K is None:
        return "-"
    K = np.atleast_2d(K)
    return "; ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in K)
