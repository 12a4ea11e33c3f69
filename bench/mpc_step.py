"""Time per closed-loop MPC step, every backend in one process, with the floor beside them.

Two tasks on the paper plant, dt = 0.1 s, horizon 50:
- regulation from x0 = [0.5, 0.2, -0.5, -0.2] with |F| <= 20 N (200 steps; the limit is active at first);
- the speed task from rest to v_ref = 1 m/s with |F| <= 5 N, |dF| <= 0.5 N per step and the coupler
  deflection soft-limited to 0.3 m (600 steps), offset-free;
each by the daqp, casadi and cvxpy backends and multi-stage over the 3 x 3 grid of the box (9 scenarios).
The floor is raw DAQP (``daqp.solve``, its own Python package, set up afresh per call as CasADi's
plugin does) on the very QP of each step of the daqp run; the ratios to it are the wrappers' cost.
Recovered and fallback steps (a second solver, the shifted plan) are counted per run.

Run:  python bench/mpc_step.py
"""

from __future__ import annotations

import json
import statistics
import time
from ctypes import c_int

import numpy as np

import locodesign as ld
from locodesign.problem import MpcSpec

X0 = np.array([0.5, 0.2, -0.5, -0.2])
BOX = ld.Box.from_bounds((0.001, 0.01), (2.5, 10.0))
REGULATION = dict(F_max=20.0, Q=[10.0, 1.0, 10.0, 1.0], R=0.01)
SPEED = dict(F_max=5.0, dF_max=0.5, deflection_max=0.3, v_ref=1.0, R=0.01)


def build(task: dict, **kw):
    spec = MpcSpec(name="m", method="mpc", dt=0.1, horizon=50, **task, **kw)
    start = time.perf_counter()
    design = ld.run_design(ld.Plant.paper(), spec, BOX)
    return design.controller, time.perf_counter() - start


def run(policy, t_final):
    start = np.zeros(4) if policy.v_ref is not None else X0
    result = policy.simulate(ld.Plant.paper(), start, t_final)
    assert result.ok, result.message
    return result


def raw_daqp(policy, result) -> float:
    """Median time of ``daqp.solve`` on the QP of every step of ``result`` (same states, same estimates)."""
    import daqp

    from locodesign.mpc.backends import DAQP_SETTINGS, _daqp_bounds

    qp = policy.qp
    H, A = np.ascontiguousarray(qp.H), np.ascontiguousarray(qp.A)
    sense = np.zeros(len(qp.lbx) + len(qp.lba0), dtype=c_int)
    controller = policy.new_controller()      # replays the observer along the run
    times = []
    for k, x in enumerate(result.x):
        d = None if controller.observer is None else controller.observer.update(x)[1]   # (state, estimates)
        theta = qp.theta(x, result.F[k - 1] if k else np.zeros(1), d)
        lba, uba = qp.bounds(theta)
        upper, lower = _daqp_bounds(qp, lba, uba)
        g = qp.G @ theta
        t0 = time.perf_counter()
        _, _, flag, _ = daqp.solve(H, g, A, upper, lower, sense.copy(), **DAQP_SETTINGS)
        times.append(time.perf_counter() - t0)
        if controller.observer is not None:
            controller.observer.applied(result.F[k])
    return statistics.median(times)


def main() -> None:
    import casadi  # noqa: F401  (import the libraries first: "build" times the controller, not the imports)
    import cvxpy  # noqa: F401

    out, rows = {}, []
    for task_name, task, t_final in (("regulation", REGULATION, 20.0), ("speed", SPEED, 60.0)):
        for label, kw in (("daqp", dict(backend="daqp")), ("casadi", dict(backend="casadi")),
                          ("cvxpy", dict(backend="cvxpy")), ("robust9_daqp", dict(backend="daqp", robust=True)),
                          ("robust9_casadi", dict(backend="casadi", robust=True))):
            policy, build_s = build(task, **kw)
            result = run(policy, t_final)
            key = f"{task_name}_{label}"
            out[f"{key}_step_s"] = statistics.median(result.solve_time)
            out[f"{key}_max_step_s"] = float(result.solve_time.max())
            out[f"{key}_recovered_steps"] = result.recovered_steps
            out[f"{key}_fallback_steps"] = result.fallback_steps
            out[f"{key}_build_s"] = build_s
            rows.append((key, out[f"{key}_step_s"], out[f"{key}_max_step_s"], result.recovered_steps,
                         result.fallback_steps, build_s, len(result.t)))
            if label in ("daqp", "robust9_daqp"):
                out[f"{task_name}_{'robust9_' if 'robust' in label else ''}daqp_floor_step_s"] = raw_daqp(policy, result)
        floor = out[f"{task_name}_daqp_floor_step_s"]
        for label in ("daqp", "casadi", "cvxpy"):
            out[f"{task_name}_{label}_over_floor"] = out[f"{task_name}_{label}_step_s"] / floor
        robust_floor = out[f"{task_name}_robust9_daqp_floor_step_s"]
        for label in ("robust9_daqp", "robust9_casadi"):
            out[f"{task_name}_{label}_over_floor"] = out[f"{task_name}_{label}_step_s"] / robust_floor
    print("paper plant, dt = 0.1 s, horizon 50; median and max time per closed-loop step")
    print(f"  {'design':24s} {'median ms':>10s} {'max ms':>9s} {'recovered':>9s} {'plan':>5s} {'build s':>8s} {'steps':>6s}")
    for key, med, mx, rec, fb, b, n in rows:
        print(f"  {key:24s} {med * 1e3:10.4f} {mx * 1e3:9.3f} {rec:9d} {fb:5d} {b:8.3f} {n:6d}")
    for task_name in ("regulation", "speed"):
        print(f"  {task_name}: raw DAQP floor {out[f'{task_name}_daqp_floor_step_s'] * 1e3:.4f} ms "
              f"(9 scenarios: {out[f'{task_name}_robust9_daqp_floor_step_s'] * 1e3:.4f} ms); ratios: "
              + ", ".join(f"{b} {out[f'{task_name}_{b}_over_floor']:.2f}"
                          for b in ("daqp", "casadi", "cvxpy", "robust9_daqp", "robust9_casadi")))
    print(json.dumps({k: round(v, 7) if isinstance(v, float) else v for k, v in out.items()}))


if __name__ == "__main__":
    main()
