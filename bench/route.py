"""Route runs on the nonlinear train (issue 14), and the integrator against CasADi's CVODES.

- every design of problems/route.toml (and, with ``--ten``, problems/route-10.toml) driven over
  its route: seconds, kink restarts, status;
- a free 4-unit train with slack couplers for 60 s (no force, no friction): scipy solve_ivp
  (DOP853) restarted at every kink, without the restarts, and CVODES on a compiled CasADi SX
  right-hand side, at rtol 1e-9 and 1e-11: seconds, momentum and energy drift.

Run:  python bench/route.py [--ten]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

import locodesign as ld
from locodesign.analysis.route_run import run_route
from locodesign.model.nonlinear import NonlinearTrain, simulate
from locodesign.model.plant import Plant
from locodesign.model.route import CouplerLaw, Davis
from locodesign.runner import design_all

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
MASSES = np.array([50.0, 25.0, 25.0, 40.0])
STIFFNESS = np.array([5.0, 8.0, 3.0])
SLACK = np.array([0.02, 0.05, 0.01])
X0 = np.array([0.0, 0.3, 0.0, -0.2, 0.0, 0.1, 0.0, 0.05])


def route_runs(files) -> dict:
    out = {}
    for name in files:
        problem = ld.load_problem(PROBLEMS / name)
        for design in design_all(problem):
            start = time.perf_counter()
            run = run_route(design, problem.train)
            seconds = time.perf_counter() - start
            key = f"{Path(name).stem}:{design.name}"
            out[key] = {"seconds": seconds, "restarts": run.restarts, "status": run.status,
                        "median_step_s": run.metrics.get("route_median_step_s")}
            print(f"{key:28s} {seconds:6.2f} s  {run.restarts:4d} restarts  {run.status}")
    return out


def drift(train, X) -> tuple[float, float]:
    momentum = X[:, 1::2] @ MASSES
    energy = train.energy(X)
    return float(np.abs(momentum - momentum[0]).max()), float(np.abs(energy - energy[0]).max() / energy[0])


def integrators() -> dict:
    import casadi as ca

    plant = Plant(tuple(MASSES), tuple(STIFFNESS), 0.0)
    train = NonlinearTrain(plant, Davis(np.zeros(4), np.zeros(4), np.zeros(4)),
                           CouplerLaw(STIFFNESS, np.zeros(3), SLACK, ()))
    grid = np.linspace(0.0, 60.0, 601)
    x = ca.SX.sym("x", 8)
    d = x[0:-2:2] - x[2::2]
    f = ca.sign(d) * STIFFNESS * ca.fmax(ca.fabs(d) - SLACK / 2, 0)
    force = ca.vertcat(-f[0], f[0] - f[1], f[1] - f[2], f[2])
    dx = ca.SX.zeros(8)
    dx[0::2] = x[1::2]
    dx[1::2] = force / MASSES
    out = {}
    for rtol in (1e-9, 1e-11):
        for label, events in (("solve_ivp_events", True), ("solve_ivp", False)):
            start = time.perf_counter()
            traj = simulate(train, X0, (0.0, 60.0), lambda t, x, z: (np.zeros(1), ()), t_eval=grid, rtol=rtol,
                            atol=rtol * 1e-2, events=events)
            seconds = time.perf_counter() - start
            out[f"{label}_{rtol:g}"] = (seconds,) + drift(train, traj.x)
        F = ca.integrator("F", "cvodes", {"x": x, "ode": dx}, 0.0, grid[1:],
                          {"abstol": rtol * 1e-2, "reltol": rtol, "max_num_steps": 100000})
        start = time.perf_counter()
        X = np.vstack([X0, np.array(F(x0=X0)["xf"]).T])
        out[f"cvodes_{rtol:g}"] = (time.perf_counter() - start,) + drift(train, X)
    for key, (seconds, momentum, energy) in out.items():
        print(f"{key:24s} {seconds:7.3f} s  momentum {momentum:.1e}  energy {energy:.1e}")
    return {key: {"seconds": s, "momentum_drift": m, "energy_drift": e} for key, (s, m, e) in out.items()}


def main() -> None:
    files = ["route.toml"] + (["route-10.toml"] if "--ten" in sys.argv else [])
    figures = {"route_runs": route_runs(files), "free_train_60s": integrators()}
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
