"""Time per closed-loop MPC step on the paper plant (dt = 0.1 s, horizon 50, |F| <= 20 N, 200 steps),
every backend in one process, with the floor beside them: raw DAQP (its own Python package, no
wrapper) on the same condensed QP, and applying the unconstrained LQR gain.

Run:  python bench/mpc_step.py
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np

import locodesign as ld
from locodesign.mpc.closed_loop import simulate
from locodesign.problem import MpcSpec

X0 = np.array([0.5, 0.2, -0.5, -0.2])     # saturates |F| <= 20 N for the first samples
STEPS_T = 20.0                            # 200 steps of 0.1 s


def spec(**kw):
    return MpcSpec(name="m", method="mpc", dt=0.1, horizon=50, F_max=20.0, Q=[10.0, 1.0, 10.0, 1.0], R=0.01, **kw)


def step_times(design, plant):
    run = simulate(design.controller.controller, plant, plant, X0, STEPS_T, 0.1, F_max=20.0)
    assert run.ok, run.message
    return statistics.median(run.solve_time), run


def raw_daqp(qp, run):
    """The same QP straight into daqp's own Python interface: the floor under any wrapper."""
    import daqp
    from ctypes import c_int

    n = qp.H.shape[0]
    H = np.ascontiguousarray(qp.H)
    A = np.zeros((0, n))
    sense = np.zeros(n, dtype=c_int)
    times = []
    moves = []
    F_prev = np.zeros(1)
    for x, F in zip(run.x, run.F):
        f = qp.G @ qp.theta(x, F_prev)
        start = time.perf_counter()
        w, fval, flag, info = daqp.solve(H, f, A, qp.ubx.copy(), qp.lbx.copy(), sense)
        times.append(time.perf_counter() - start)
        assert flag == 1, flag
        moves.append(w[0] * qp.F_scale)
        F_prev = F
    return statistics.median(times), float(np.abs(np.array(moves) - run.F[:, 0]).max())


def main() -> None:
    import casadi  # noqa: F401  (import the libraries first: "build" times the controller, not the imports)
    import cvxpy  # noqa: F401

    plant = ld.Plant.paper()
    box = ld.Box.from_bounds((0.001, 0.01), (2.5, 10.0))
    out = {}
    start = time.perf_counter()
    mpc_casadi = ld.run_design(spec(backend="casadi"), plant)
    out["casadi_build_s"] = time.perf_counter() - start
    out["casadi_step_s"], run = step_times(mpc_casadi, plant)
    start = time.perf_counter()
    cvx = ld.run_design(spec(backend="cvxpy"), plant)
    out["cvxpy_build_s"] = time.perf_counter() - start
    out["cvxpy_step_s"], _ = step_times(cvx, plant)
    start = time.perf_counter()
    robust = ld.run_design(spec(backend="casadi", robust=True), plant, box)
    out["robust9_build_s"] = time.perf_counter() - start
    out["robust9_step_s"], _ = step_times(robust, plant)
    out["daqp_floor_step_s"], floor_diff = raw_daqp(mpc_casadi.controller.controller.qp, run)
    K = mpc_casadi.K
    start = time.perf_counter()
    for x in run.x:
        _ = -K @ x
    out["lqr_gain_step_s"] = (time.perf_counter() - start) / len(run.x)
    print(f"paper plant, dt = 0.1 s, horizon 50, |F| <= 20 N, {len(run.x)} steps from x0 = {X0.tolist()} "
          "(median time per step)")
    print(f"  CasADi conic + DAQP          {out['casadi_step_s'] * 1e3:8.4f} ms   (build {out['casadi_build_s']:.3f} s)")
    print(f"  CVXPY DPP + OSQP             {out['cvxpy_step_s'] * 1e3:8.4f} ms   (build {out['cvxpy_build_s']:.3f} s)")
    print(f"  robust multi-stage, 9 scen.  {out['robust9_step_s'] * 1e3:8.4f} ms   (build {out['robust9_build_s']:.3f} s)")
    print(f"  raw DAQP on the same QP      {out['daqp_floor_step_s'] * 1e3:8.4f} ms   (max move difference "
          f"{floor_diff:.1e} N)")
    print(f"  unconstrained LQR gain       {out['lqr_gain_step_s'] * 1e3:8.4f} ms")
    print(f"  ratios to the DAQP floor: casadi {out['casadi_step_s'] / out['daqp_floor_step_s']:.1f}, "
          f"cvxpy {out['cvxpy_step_s'] / out['daqp_floor_step_s']:.1f}, "
          f"robust9 {out['robust9_step_s'] / out['daqp_floor_step_s']:.1f}")
    print(json.dumps({k: round(v, 7) for k, v in out.items()}))


if __name__ == "__main__":
    main()
