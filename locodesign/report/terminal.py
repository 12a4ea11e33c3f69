"""Tables printed to the terminal with rich (the same rows as report.md).

Names and messages are escaped for rich's markup (:func:`~.text.console_text`);
a design that is not ok is printed with its status and its reason.
"""

from __future__ import annotations

from rich.table import Table

from .document import certificate_text
from .results import certificate_dict
from .tables import gain_text, modal_header, modal_rows
from .text import console_text


def _modal(title: str, table, digits: int = 3) -> Table:
    t = Table(title=title, title_justify="left")
    for h in modal_header(table):
        t.add_column(h, justify="right" if h not in ("Mode", "Origin") else "left")
    for row in modal_rows(table, digits):
        t.add_row(*row)
    return t


def print_modal_tables(console, result, digits: int = 3) -> None:
    """Print the open loop's and every design's modal table, status, gain and certificate."""
    console.print(_modal("open loop", result.open_loop.modal, digits))
    for ev in result.evaluations:
        title = f"{console_text(ev.name)} ({ev.method})"
        message = ev.reason
        if ev.modal is None:
            console.print(f"[bold]{title}[/]: {ev.status}" + (f": {console_text(message)}" if message else ""))
            continue
        console.print(_modal(title, ev.modal, digits))
        if ev.status != "ok" or ev.reason:
            console.print(f"  status: {ev.status}" + (f": {console_text(ev.reason)}" if ev.reason else ""))
        console.print(f"  K = {gain_text(ev.K)}")
        cert = certificate_dict(ev.design.certificate if ev.design else None)
        console.print(f"  certificate: {console_text(certificate_text(cert))}")


SHORT = {"spectral_abscissa": "max Re s", "min_damping": "min zeta", "settling_time_v1": "Ts v1 s",
         "settling_time_deflection": "Ts defl s", "peak_deflection": "defl m", "peak_force": "F N",
         "control_energy": "F^2 dt", "gain_margin_db": "GM dB", "phase_margin_deg": "PM deg",
         "rigid_body_modes": "rigid", "max_force_violation": "F over N", "recovered_steps": "recov",
         "fallback_steps": "plan", "coupler_excess": "coupler over N", "task_met": "task",
         "time_to_band": "T band s"}


def print_comparison(console, result) -> None:
    """Modal tables, then one row per design (the metrics of the report's comparison table)."""
    from .tables import metric_value, metrics_run

    print_modal_tables(console, result)
    names = [m for m in SHORT if any(m in ev.metrics for ev in result.evaluations)]
    t = Table(title="comparison: response metrics of the run in column 'run' (impulse: a unit force impulse "
                    "on the engine; v_ref: a speed-task MPC from rest to v_ref; 2 % settling)", title_justify="left")
    t.add_column("design", no_wrap=True)
    t.add_column("status")
    t.add_column("measures")
    t.add_column("run")   # "impulse", or "v_ref" for a speed-task MPC's run from rest
    for m in names:
        t.add_column(SHORT[m], justify="right")
    for ev in result.evaluations:
        cells = [metric_value(m, ev.metrics.get(m)) if ev.modal is not None else "" for m in names]
        t.add_row(console_text(ev.name), ev.status, console_text(ev.design.measures if ev.design else "-"),
                  "impulse" if metrics_run(ev) == "impulse" else "v_ref", *cells)
    console.print(t)
