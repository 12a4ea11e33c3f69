"""``locodesign mpc``: run one MPC design in closed loop, print a summary, write the run as JSON."""

from __future__ import annotations

import json

import numpy as np

from .errors import ProblemError
from .report.results import jsonable
from .report.text import console_text


def run_mpc_command(args, problem, console) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
    from rich.table import Table

    from .runner import safe_design

    mpc_specs = [s for s in problem.designs if s.method == "mpc"]
    if args.design:
        spec = problem.design_spec(args.design)
        if spec.method != "mpc":
            raise ProblemError(f"design {args.design!r} is {spec.method!r}, not an MPC design", key="--design",
                               file=problem.path)
    elif mpc_specs:
        spec = mpc_specs[0]
    else:
        raise ProblemError("the problem has no design with method = \"mpc\"", key="design", file=problem.path)
    for value, name in ((args.mu, "--mu"), (args.k, "--k")):
        if value is not None and not value > 0:
            raise ProblemError(f"must be > 0, got {value}", key=name)
    if args.json_file is not None:
        from .output import check_file_target

        check_file_target(args.json_file, "--json")   # before the run, not after it

    design = safe_design(spec, problem)
    if design.status != "ok":
        console.print(f"[bold]{console_text(spec.name)}[/]: {design.status}: {console_text(design.message)}")
        return 1
    policy = design.controller
    plant = problem.plant.with_parameters(mu=args.mu, k=args.k)
    x0 = policy.task_start(problem.x0)
    t_final = problem.simulation.t_final
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} steps"),
                  TimeRemainingColumn(), console=console, transient=True) as bar:
        task = bar.add_task(f"closed loop {spec.name}", total=int(round(t_final / spec.dt)) + 1)
        run = policy.simulate(plant, x0, t_final, progress=lambda k, n: bar.update(task, completed=k))

    table = Table(title=f"{console_text(spec.name)}: {spec.backend} MPC, dt = {spec.dt} s, horizon {spec.horizon}, "
                        f"|F| <= {spec.F_max} N, plant mu = {plant.mu:g}, k = {plant.k:g}", title_justify="left")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    times = run.solve_time * 1e3
    rows = [("steps", f"{len(run.status)}"), ("max |F| (N)", f"{np.abs(run.F).max():.6g}"),
            ("force limit exceeded by (N)", f"{run.force_violation:.3g}"),
            ("max constraint violation (scaled)", f"{run.max_violation:.3g}"),
            ("solve time median / max (ms)", f"{np.median(times):.4g} / {times.max():.4g}"),
            ("iterations median", f"{np.median(run.iterations):g}")]
    if run.deflection is not None:
        rows.append(("peak coupler deflection (m)", f"{np.abs(run.deflection).max():.4g}"))
    rows.append(("final v1 (m/s)", f"{run.x[-1, 1]:.4g}"))
    for name, value in rows:
        table.add_row(name, value)
    console.print(table)
    if not run.ok:
        console.print(f"[bold red]stopped[/]: {run.message}")

    if args.json_file:
        data = {"design": spec.name, "backend": spec.backend, "t": run.t, "x": run.x, "F": run.F[:, 0],
                "status": list(run.status), "iterations": run.iterations, "solve_time": run.solve_time,
                "max_violation": run.force_violation, "max_constraint_violation_scaled": run.max_violation,
                "failed_step": run.failed_step, "message": run.message,
                "plant": {"mu": plant.mu, "k": plant.k}}
        from .output import write_file

        write_file(args.json_file, json.dumps(jsonable(data), allow_nan=False) + "\n", "--json")
        console.print(f"wrote {console_text(args.json_file)}")
    return 0 if run.ok else 1
