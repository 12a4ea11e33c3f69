"""Time per closed-loop MPC step on a 20-unit train with in-train (coupler) force limits.

The train: 20 units, powered at the head (unit 0) and in the middle (unit 10), heterogeneous
masses (locomotives 50 kg, cars alternating 20 and 40 kg, the paper's units), couplers
k = 5 N/m with 0.5 N s/m of damping, mu = 0.002.  The speed task from rest to v_ref = 1 m/s,
dt = 0.1 s, horizon 50, |F| <= 8 N per locomotive (braking -4 N), |dF| <= 1 N per step, every
coupler force soft-limited to [-2, 2] N (unconstrained, the couplers pull up to 6.5 N), offset-free,
300 steps.  Move blocking 5 (``move_block``: the first move free, the later ones held for 5 steps):
the QP has 22 scaled moves and one coupler slack, 706 rows (the coupler rows on 18 of the 50
steps, :func:`locodesign.mpc.qp.coupler_checked_steps`, and the rate rows).  The same train
without move blocking (101 variables) is timed beside it: CasADi's DAQP plugin starts cold
every step, and cold that QP takes hundreds of active-set iterations.

Every backend (casadi, cvxpy, daqp) runs the closed loop in this process, with one BLAS
thread; the floor is raw DAQP (``daqp.solve``, its own Python package, set up afresh per call
as CasADi's plugin does) on the very QP of each step of the casadi run.

Run:  python bench/mpc_trains.py
"""

from __future__ import annotations

import json
import statistics
import time
from ctypes import c_int

import numpy as np

import locodesign as ld
from locodesign.problem import MpcSpec
from locodesign.threads import one_blas_thread

N_UNITS = 20
POWERED = (0, 10)
T_FINAL = 30.0
SPEC = dict(dt=0.1, horizon=50, v_ref=1.0, F_max=8.0, F_min=-4.0, dF_max=1.0, R=0.01, coupler_force_max=2.0,
            move_block=5)


def train() -> ld.Plant:
    """The bench's 20-unit train (see the module doc)."""
    masses = [50.0 if i in POWERED else (20.0 if i % 2 else 40.0) for i in range(N_UNITS)]
    return ld.Plant(tuple(masses), (5.0,) * (N_UNITS - 1), 0.002, coupler_damping=(0.5,) * (N_UNITS - 1),
                    powered=POWERED)


def build(backend: str, **kw):
    spec = MpcSpec(name="train", method="mpc", backend=backend, **{**SPEC, **kw})
    start = time.perf_counter()
    design = ld.run_design(train(), spec)
    assert design.status == "ok", design.message
    return design.controller, time.perf_counter() - start


def raw_daqp(policy, run) -> float:
    """Median time of ``daqp.solve`` on the QP of every step of ``run`` (same states, same estimates)."""
    import daqp

    from locodesign.mpc.backends import DAQP_SETTINGS, _daqp_bounds

    qp = policy.qp
    H, A = np.ascontiguousarray(qp.H), np.ascontiguousarray(qp.A)
    sense = np.zeros(len(qp.lbx) + len(qp.lba0), dtype=c_int)
    controller = policy.new_controller()      # replays the observer along the run
    times = []
    for k, x in enumerate(run.x):
        d = None if controller.observer is None else controller.observer.update(x)[1]
        theta = qp.theta(x, run.F[k - 1] if k else np.zeros(qp.n_inputs), d)
        lba, uba = qp.bounds(theta)
        upper, lower = _daqp_bounds(qp, lba, uba)
        g = qp.G @ theta
        t0 = time.perf_counter()
        daqp.solve(H, g, A, upper, lower, sense.copy(), **DAQP_SETTINGS)
        times.append(time.perf_counter() - t0)
        if controller.observer is not None:
            controller.observer.applied(run.F[k])
    return statistics.median(times)


def same_state_difference(run_a, policy_b) -> tuple[float, int]:
    """Largest difference (N) of the first moves of ``policy_b`` from ``run_a``'s, stepped on ``run_a``'s states
    (the same QPs: same states, same disturbance estimates, same previous moves), and on how many steps
    it is above 1e-6 N."""
    other = policy_b.new_controller()
    differences = []
    for x, F in zip(run_a.x, run_a.F):
        step = other.step(x)
        differences.append(float(np.abs(step.F - F).max()))
        other.F_prev = F
        if other.observer is not None:
            other.observer.applied(F)
    return max(differences), sum(d > 1e-6 for d in differences)


@one_blas_thread
def mpc_N20() -> dict:
    """Median seconds per closed-loop step at N = 20, horizon 50, with coupler limits: casadi, the raw DAQP
    floor on the casadi run's QPs, and cvxpy; the daqp backend, the sizes, the limit checks and the
    same train without move blocking beside them."""
    import casadi  # noqa: F401  (import the libraries first: "build" times the controller, not the imports)
    import cvxpy  # noqa: F401

    out, runs = {}, {}
    for backend in ("casadi", "cvxpy", "daqp"):
        policy, build_s = build(backend)
        run = policy.simulate(train(), np.zeros(2 * N_UNITS), T_FINAL)
        assert run.ok, run.message
        runs[backend] = (policy, run)
        key = "mpc_N20_step_s" if backend == "casadi" else f"mpc_N20_{backend}_step_s"
        out[key] = statistics.median(run.solve_time)
        out[f"mpc_N20_{backend}_max_step_s"] = float(run.solve_time.max())
        out[f"mpc_N20_{backend}_build_s"] = build_s
        out[f"mpc_N20_{backend}_coupler_excess_N"] = run.coupler_excess
        out[f"mpc_N20_{backend}_hardened_steps"] = run.hardened_steps
        out[f"mpc_N20_{backend}_recovered_steps"] = run.recovered_steps
    policy, run = runs["casadi"]
    out["mpc_N20_daqp_floor_s"] = raw_daqp(policy, run)
    out["mpc_N20_casadi_over_floor"] = out["mpc_N20_step_s"] / out["mpc_N20_daqp_floor_s"]
    out["mpc_N20_qp_rows"], out["mpc_N20_qp_variables"] = (int(n) for n in policy.qp.A.shape)
    for a, b in (("casadi", "cvxpy"), ("casadi", "daqp"), ("cvxpy", "daqp")):
        worst, over = same_state_difference(runs[a][1], runs[b][0])
        out[f"mpc_N20_{a}_vs_{b}_dF_N"], out[f"mpc_N20_{a}_vs_{b}_steps_over_1e-6"] = worst, over
    out["mpc_N20_steps"] = len(run.t)
    unlimited, _ = build("daqp", coupler_force_max=None)
    out["mpc_N20_unlimited_peak_coupler_N"] = float(
        np.abs(unlimited.simulate(train(), np.zeros(2 * N_UNITS), T_FINAL).coupler_force).max())
    # Without move blocking: 100 free moves, the QP a cold active-set solver needs hundreds of iterations for.
    for backend in ("casadi", "daqp"):
        free, _ = build(backend, move_block=1)
        free_run = free.simulate(train(), np.zeros(2 * N_UNITS), T_FINAL)
        out[f"mpc_N20_unblocked_{backend}_step_s"] = statistics.median(free_run.solve_time)
        out[f"mpc_N20_unblocked_{backend}_coupler_excess_N"] = free_run.coupler_excess
        if backend == "casadi":
            out["mpc_N20_unblocked_daqp_floor_s"] = raw_daqp(free, free_run)
            out["mpc_N20_unblocked_qp_variables"] = int(free.qp.H.shape[0])
    return out


def main() -> None:
    out = mpc_N20()
    print(f"{N_UNITS}-unit train, 2 powered units, dt = 0.1 s, horizon 50, move_block {SPEC['move_block']}, coupler "
          f"forces in [-2, 2] N; QP {out['mpc_N20_qp_variables']} variables, {out['mpc_N20_qp_rows']} rows")
    print(f"  casadi  median {out['mpc_N20_step_s'] * 1e3:.3f} ms (max {out['mpc_N20_casadi_max_step_s'] * 1e3:.2f}), "
          f"{out['mpc_N20_casadi_over_floor']:.2f} x the raw DAQP floor {out['mpc_N20_daqp_floor_s'] * 1e3:.3f} ms")
    print(f"  cvxpy   median {out['mpc_N20_cvxpy_step_s'] * 1e3:.3f} ms; daqp (warm workspace) "
          f"{out['mpc_N20_daqp_step_s'] * 1e3:.3f} ms")
    print(f"  coupler excess casadi {out['mpc_N20_casadi_coupler_excess_N']:.2g} N (unlimited peak "
          f"{out['mpc_N20_unlimited_peak_coupler_N']:.3g} N)")
    for a, b in (("casadi", "cvxpy"), ("casadi", "daqp"), ("cvxpy", "daqp")):
        print(f"  {a} vs {b} on the same states: within {out[f'mpc_N20_{a}_vs_{b}_dF_N']:.2g} N, above 1e-6 N on "
              f"{out[f'mpc_N20_{a}_vs_{b}_steps_over_1e-6']} of {out['mpc_N20_steps']} steps")
    print(f"  without move blocking ({out['mpc_N20_unblocked_qp_variables']} variables): casadi "
          f"{out['mpc_N20_unblocked_casadi_step_s'] * 1e3:.2f} ms, raw DAQP floor "
          f"{out['mpc_N20_unblocked_daqp_floor_s'] * 1e3:.2f} ms, daqp (warm) "
          f"{out['mpc_N20_unblocked_daqp_step_s'] * 1e3:.3f} ms")
    print(json.dumps({k: float(f"{v:.6g}") if isinstance(v, float) else v for k, v in out.items()}))


if __name__ == "__main__":
    main()
