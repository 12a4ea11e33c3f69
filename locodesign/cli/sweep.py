"""``locodesign sweep``: run the robustness sweep and write sweep.json, sweep.npz and heatmaps."""

from __future__ import annotations

from ..report.sweep import write_sweep
from ..report.text import console_text

def run_sweep_command(args, problem, console) -> int:
    """Check, sweep with progress, publish into ``--out``, print the worst cases; the exit status."""
    from rich.table import Table

    from .progress import Progress

    from .output import publish
    from ..errors import ProblemError
    from ..sweep import check_scheduler, check_size, run_sweep

    if problem.sweep is None:
        raise ProblemError("the problem has no [sweep] section (mu = {min, max, n}, k = {min, max, n})",
                           key="sweep", file=problem.path)
    check_size(problem, [problem.design_spec(n) for n in args.design] if args.design else list(problem.designs))
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    with publish(args.out) as tmp:   # checked before any work; nothing is left behind on failure
        with Progress("sweep", unit="chunks") as progress:
            result = run_sweep(problem, args.design, args.workers, args.scheduler, progress=progress.update)
        written = write_sweep(result, problem, tmp)
    table = Table(title=f"worst case over the sweep grid ({len(result.mu)} x {len(result.k)} points)",
                  title_justify="left")
    for col in ("design", "max Re s", "at (mu, k)", "min damping", "all in region", "peak defl m", "peak F N"):
        table.add_column(col, justify="left" if col == "design" else "right")
    for name in result.designs:
        w = result.worst(name)
        get = lambda m: f"{w[m]['value']:.4g}" if m in w else "-"
        where = f"({w['spectral_abscissa']['mu']:.4g}, {w['spectral_abscissa']['k']:.4g})" \
            if "spectral_abscissa" in w else "-"
        inside = ("yes" if w["in_region"]["value"] == 1 else "no") if "in_region" in w else "-"
        table.add_row(console_text(name), get("spectral_abscissa"), where, get("min_damping"), inside, get("peak_deflection"),
                      get("peak_force"))
    console.print(table)
    for name in result.designs:
        failed, missed = result.failures.get(name, []), result.task_missed(name)
        if result.status.get(name) != "ok" or missed:
            first = f"; first: ({failed[0]['mu']:.4g}, {failed[0]['k']:.4g}): {console_text(failed[0]['reason'])}" if failed else ""
            console.print(f"[bold red]{console_text(name)}[/]: {result.status.get(name)}: {len(failed)} of {result.points} points "
                          f"failed{first}" + (f"; speed task missed at {missed} points where the limits allow it"
                                               if missed else ""))
    console.print(f"wrote {len(written)} files to {console_text(args.out)}")
    return 0 if result.all_ok else 1
