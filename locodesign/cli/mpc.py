"""``locodesign mpc``: run one MPC design in closed loop, print a summary, write the run as JSON."""

from __future__ import annotations

import json

import numpy as np

from ..errors import ProblemError
from ..mpc.closed_loop import LIMIT_TOL
from ..report.results import jsonable
from ..report.text import console_text


def run_mpc_command(args, problem, console) -> int:
    """Run the chosen MPC design in closed loop, print its summary, write ``--json``; the exit status."""
    from rich.table import Table

    from .progress import Progress

    from ..runner import safe_design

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
    sim = problem.simulation
    steps = int(round(sim.t_final / spec.dt)) + 1
    with Progress(f"closed loop {spec.name}", total=steps, unit="steps", interval=2.0) as progress:
        run = policy.simulate(plant, x0, sim.t_final, grade=sim.grade, progress=lambda k, n: progress.update(k + 1))

    limits = ", ".join(f"{lo:g} <= F{i + 1} <= {hi:g} N" if plant.n_inputs > 1 else f"{lo:g} <= F <= {hi:g} N"
                       for i, (lo, hi) in enumerate(zip(policy.F_min, policy.F_max)))
    table = Table(title=f"{console_text(spec.name)}: {spec.backend} MPC, dt = {spec.dt} s, horizon {spec.horizon}, {limits}, "
                        f"plant mu = {plant.mu:g}, k = {plant.k:g}" + (f", grade {sim.grade:g}" if sim.grade else ""),
                  title_justify="left")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    applied = run.applied
    times = run.solve_time[applied] * 1e3
    rows = [("steps", f"{len(run.status)}"),
            ("max |F| (N)", f"{np.abs(run.F[applied]).max():.6g}" if applied.any() else "-"),
            ("force limit exceeded by (N)", "none" if run.force_violation == 0 else f"{run.force_violation:.3g}"),
            ("max constraint violation (scaled)", f"{run.max_violation:.3g}"),
            ("steps recovered by a second solver", f"{run.recovered_steps}"),
            ("steps with the hard deflection limit softened", f"{run.softened_steps}"),
            ("steps on the shifted plan", f"{run.fallback_steps}")]
    if policy.settings.deflection_max is not None:
        rows.append(("deflection limit exceeded by (m), on the trajectory",
                     "none" if run.deflection_excess == 0 else f"{run.deflection_excess:.4g}"))
    if policy.settings.coupler_force_max is not None:
        rows.append(("coupler force limit exceeded by (N), on the trajectory",
                     "none" if run.coupler_excess == 0 else f"{run.coupler_excess:.4g}"))
        rows.append(("steps solved again with the coupler limits hard", f"{run.hardened_steps}"))
    if len(times):
        rows.append(("solve time median / max (ms)", f"{np.median(times):.4g} / {times.max():.4g}"))
    counted = run.iterations[applied]
    counted = counted[counted >= 0]   # CasADi's DAQP plugin reports no count (-1): say nothing rather than -1
    if spec.backend != "clipped-lqr" and len(counted):
        rows.append(("solver iterations median", f"{np.median(counted):g}"))
    if run.deflection is not None:
        rows.append(("peak coupler deflection (m)", f"{np.abs(run.deflection).max():.4g}"))
    rows.append(("final v1 (m/s)", f"{run.x[-1, 1]:.4g}"))
    for name, value in rows:
        table.add_row(name, value)
    console.print(table)
    task_missed, task = False, None
    if policy.v_ref is not None and run.ok:
        from ..evaluate import speed_task_result

        task = speed_task_result(policy, plant, run, sim.settling_band, sim.grade)
        task_missed = task.feasible and not task.met   # where the limits cannot, it is said, not held against it
        label = "task met: " if task.met else "[bold red]task missed[/]: " if task_missed else "task out of reach: "
        console.print(label + console_text(task.describe()))
    if not run.ok:
        console.print(f"[bold red]stopped[/]: {run.message}")
    coupler_exceeded = run.coupler_excess > LIMIT_TOL
    coupler_words = ""
    if coupler_exceeded:
        k, j = run.coupler_excess_at
        coupler_words = f"coupler limit exceeded by {run.coupler_excess:.3g} N (coupler {j + 1}, t = {run.t[k]:g} s)"
        console.print(f"[bold red]limit exceeded[/]: {coupler_words}")

    if args.json_file:
        F = run.F[:, 0] if plant.n_inputs == 1 else run.F
        data = {"design": spec.name, "backend": spec.backend, "t": run.t, "x": run.x, "F": F,
                "status": list(run.status), "source": list(run.source), "iterations": run.iterations,
                "solve_time": run.solve_time, "max_violation": run.force_violation,
                "max_constraint_violation_scaled": run.max_violation, "recovered_steps": run.recovered_steps,
                "fallback_steps": run.fallback_steps, "softened_steps": run.softened_steps,
                "deflection_excess": run.deflection_excess, "coupler_excess": run.coupler_excess,
                "hardened_steps": run.hardened_steps, "failed_step": run.failed_step,
                "message": "; ".join(filter(None, [run.message, coupler_words,
                                                   "" if task is None or task.met else task.describe()])),
                "task": None if task is None else task.as_dict(),
                "F_min": policy.F_min, "F_max": policy.F_max,
                "plant": {"mu": plant.mu, "k": plant.k, "grade": sim.grade}}
        from .output import write_file

        write_file(args.json_file, json.dumps(jsonable(data), allow_nan=False) + "\n", "--json")
        console.print(f"wrote {console_text(args.json_file)}")
    return 0 if run.ok and not task_missed and not coupler_exceeded else 1
