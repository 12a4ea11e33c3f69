"""Time per step of the nonlinear MPC against the linear MPC, the paper's train over problems/route.toml.

Both designs of problems/route.toml (``nmpc``: CasADi + IPOPT, horizon 50, the nonlinear train with
its grade and limits ahead; ``mpc``: the linear speed-task QP, daqp, horizon 50) drive the whole
route on the nonlinear train; the step times are the controllers' (solver and Python around it),
not the train's integration.  Also checked on every step: |F| <= F_max (the issue's 1e-6).

Run:  python bench/nmpc.py
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import locodesign as ld
from locodesign.analysis.route_run import run_route
from locodesign.runner import design_all

PROBLEM = Path(__file__).resolve().parents[1] / "problems" / "route.toml"


class Timed:
    """A policy whose controllers record the wall time of every step."""

    def __init__(self, policy, times):
        self._policy, self._times = policy, times

    def __getattr__(self, name):
        return getattr(self._policy, name)

    def for_train(self, train):
        return Timed(self._policy.for_train(train), self._times)

    def new_controller(self, solvers=None):
        inner, times = self._policy.new_controller(), self._times

        class Controller:
            def step(self, x):
                start = time.perf_counter()
                result = inner.step(x)
                times.append(time.perf_counter() - start)
                return result

        return Controller()


def main() -> None:
    problem = ld.load_problem(PROBLEM)
    out = {}
    for design in design_all(problem, ["nmpc", "mpc"]):
        times = []
        timed = replace(design, controller=Timed(design.controller, times))
        start = time.perf_counter()
        run = run_route(timed, problem.train)
        total = time.perf_counter() - start
        F_max, F_min = design.controller.F_max, design.controller.F_min
        excess = float(max(np.nanmax(run.F - F_max), np.nanmax(F_min - run.F), 0.0))
        out[design.name] = {"median_step_s": float(np.median(times)), "max_step_s": float(np.max(times)),
                            "steps": len(times), "route_s": total, "status": run.status,
                            "force_limit_excess": excess, "route_time": run.metrics["route_time"]}
        print(f"{design.name:6s} median {np.median(times) * 1e3:6.2f} ms  max {np.max(times) * 1e3:6.1f} ms  "
              f"{len(times)} steps  route {total:5.1f} s  {run.status}  |F| over the limit by {excess:.1e} N")
    print(json.dumps({"nmpc_step_s": out["nmpc"]["median_step_s"], "linear_mpc_step_s": out["mpc"]["median_step_s"],
                      "nmpc_max_step_s": out["nmpc"]["max_step_s"], "linear_mpc_max_step_s": out["mpc"]["max_step_s"],
                      "nmpc_force_limit_excess": out["nmpc"]["force_limit_excess"],
                      "nmpc_route_s": out["nmpc"]["route_s"], "linear_mpc_route_s": out["mpc"]["route_s"]}))


if __name__ == "__main__":
    main()
