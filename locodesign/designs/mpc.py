"""MPC with force limits as a :class:`~locodesign.design.Design`.

The design builds the condensed QP once (:mod:`locodesign.mpc.qp`), the
policy of the chosen backend (:mod:`locodesign.mpc.policy`), and the *linear
equivalent*: the gain MPC applies to the state when no limit is active,
computed from the QP (``-H^-1 G``), not assumed.  Its certificate re-checks,
in numpy, that the terminal weight solves the discrete Riccati equation and
that this gain equals the discrete LQR gain (the unconstrained MPC with a
Riccati terminal cost *is* LQR); constraint violations along closed-loop runs
are checked step by step by the controller and reported by the evaluator.

Every powered unit has its own force, with its own limits ``F_min <= F <= F_max``
(braking and traction differ on real locomotives).  The speed task
(``v_ref``) is offset-free: a disturbance observer estimates the unknown
constant force on each unit (a grade, a wrong mu) and the target follows it.

``robust = true``: multi-stage MPC over a scenario tree (do-mpc's robust MPC
with robust horizon 1): one model per (mu, k) scenario -- the nominal first,
then the box's vertices (``scenarios = "vertices"``, 5) or the 3 x 3 grid of
{low, nominal, high} (``"grid"``, 9) -- one shared first move, limits imposed
on every scenario's prediction, one disturbance estimate per scenario.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..design import Certificate, Design, SolverInfo
from ..errors import ProblemError
from ..mpc.policy import MpcPolicy
from ..mpc.qp import MpcSettings, multi_stage, regulation_task, speed_task
from ..model.plant import Plant
from .weights import per_unit, weight_matrix

DARE_TOL = 1e-8          # relative residual of the discrete Riccati equation
GAIN_TOL = 1e-6          # unconstrained first move against the discrete LQR gain, relative
SOLVER_NAMES = {"daqp": "DAQP workspace (warm-started); daqp cold, Clarabel on failure",
                "casadi": "CasADi conic (daqp); Clarabel on failure",
                "cvxpy": "CVXPY (DPP) + DAQP; Clarabel on failure",
                "clipped-lqr": "discrete LQR, clipped"}


def scenario_parameters(plant: Plant, box, kind: str) -> list[tuple[float, float]]:
    """(mu, k) of each scenario, nominal first."""
    nominal = (plant.mu, plant.k)
    if kind == "vertices":
        return [nominal] + [tuple(v) for v in box.vertices()]
    mus = (box.mu.low, plant.mu, box.mu.high)
    ks = (box.k.low, plant.k, box.k.high)
    grid = [(m, k) for m in mus for k in ks]
    grid.remove(nominal)
    return [nominal] + grid


def settings_from_spec(plant: Plant, spec) -> MpcSettings:
    """The numbers of the QP: weights in task coordinates, limits per powered unit."""
    m = plant.n_inputs
    if spec.v_ref is not None:
        if spec.Q is not None:
            raise ProblemError("with v_ref the cost is set by velocity_weight and deflection_weight, not Q", key="Q")
        nd = plant.n_units - 1
        Q = np.diag([spec.deflection_weight] * nd + [spec.velocity_weight] * plant.n_units)
    else:
        Q = np.eye(plant.n_states) if spec.Q is None else weight_matrix(spec.Q, plant.n_states, "Q", positive=False)
    R = weight_matrix(spec.R, m, "R", positive=True)
    F_max = per_unit(spec.F_max, m, "F_max")
    F_min = -F_max if spec.F_min is None else per_unit(spec.F_min, m, "F_min")
    if np.any(F_min >= F_max):
        raise ProblemError(f"must be below F_max on every powered unit, got {F_min.tolist()} vs {F_max.tolist()}",
                           key="F_min")
    dF_max = None if spec.dF_max is None else per_unit(spec.dF_max, m, "dF_max")
    couplers = spec.coupler_limits(plant)
    f_min, f_max = (None, None) if couplers is None else couplers
    return MpcSettings(spec.dt, spec.horizon, F_min, F_max, Q, R, dF_max, spec.deflection_max,
                       spec.deflection_penalty, spec.deflection_soft, coupler_force_max=f_max,
                       coupler_force_min=f_min, coupler_penalty=spec.coupler_penalty, move_block=spec.move_block)


def mpc(plant: Plant, spec, box=None) -> Design:
    """Build the MPC of ``spec`` (backend daqp, casadi, cvxpy or clipped-lqr; robust multi-stage)."""
    start = time.perf_counter()
    settings = settings_from_spec(plant, spec)
    if spec.robust:
        if box is None:
            raise ProblemError("robust = true needs an [uncertainty] box", key="robust")
        if spec.backend == "clipped-lqr":
            raise ProblemError("clipped LQR has no scenarios: robust = true needs a QP backend", key="robust")
        params = scenario_parameters(plant, box, spec.scenarios)
    else:
        params = [(plant.mu, plant.k)]
    # The nominal scenario is the plant itself: with_parameters(k=...) gives every coupler one k (the
    # box's convention), which would flatten a train's own stiffnesses.
    plants = [plant] + [plant.with_parameters(mu=m, k=k) for m, k in params[1:]]
    tasks = [regulation_task(p) if spec.v_ref is None else speed_task(p, spec.v_ref, settings.R) for p in plants]
    try:
        qp, pieces = multi_stage(plants, tasks, settings, spec.branch_block)
    except (np.linalg.LinAlgError, ValueError) as e:
        return Design(name=spec.name, method=spec.method, plant=plant, status="failed",
                      solver=SolverInfo(spec.backend, "error"), message=f"building the QP failed: {e}")
    softened = None
    if settings.deflection_max is not None and not settings.deflection_soft and spec.backend != "clipped-lqr":
        softened = multi_stage(plants, tasks, replace(settings, deflection_soft=True), spec.branch_block)[0]
    pc = pieces[0]
    K_task = None
    if spec.backend == "clipped-lqr":
        S = settings.R + pc.Bd.T @ pc.P @ pc.Bd
        K_task = np.linalg.solve(S, pc.Bd.T @ pc.P @ pc.Ad)
    tau = spec.observer_time_constant if spec.v_ref is not None and spec.offset_free else None
    policy = MpcPolicy(spec.backend, qp, tuple(pieces), settings, plant, tau, K_task, softened, qp.hardened())
    if spec.backend != "clipped-lqr":
        policy.solver_chain()        # compile what the backend compiles (CVXPY) now, not in the first run
        policy.hardened_chain()
    build = time.perf_counter() - start

    gain = qp.unconstrained_first_move()          # F0 = gain @ theta when nothing is active
    K = -gain[:, : plant.n_states]                # u = -K x
    if K_task is not None:
        K = K_task @ pc.task.T
    # The unconstrained MPC is exactly the discrete LQR only with one scenario and every move free.
    cert = _certificate(pc, settings, K, nominal_only=len(plants) == 1 and settings.move_block == 1)
    details = {"scenarios": [list(p) for p in params], "horizon": spec.horizon, "dt": spec.dt,
               "unconstrained_gain_check": cert.checks.get("gain_vs_dlqr"), "qp_size": list(qp.A.shape),
               "n_variables": int(qp.H.shape[0]), "F_min": settings.F_min, "F_max": settings.F_max,
               "offset_free": tau is not None, "move_block": settings.move_block,
               "coupler_force_min": settings.coupler_force_min, "coupler_force_max": settings.coupler_force_max}
    solver = SolverInfo(SOLVER_NAMES[spec.backend], "built", None, None, build)
    return Design(name=spec.name, method=spec.method, plant=plant, status="ok" if cert.passed else "failed", K=K,
                  solver=solver, certificate=cert,
                  message="" if cert.passed else "the unconstrained MPC gain differs from the discrete LQR gain",
                  details=details, controller=policy, dt=spec.dt)


def _certificate(pieces, settings, K, nominal_only) -> Certificate:
    """DARE residual of P, and (nominal) the unconstrained gain against the discrete LQR gain."""
    Ad, Bd, P = pieces.Ad, pieces.Bd, pieces.P
    Q, R = settings.Q, settings.R
    S = R + Bd.T @ P @ Bd
    residual = Ad.T @ P @ Ad - P - Ad.T @ P @ Bd @ np.linalg.solve(S, Bd.T @ P @ Ad) + Q
    are = float(np.linalg.norm(residual) / max(np.linalg.norm(Q), 1e-300))
    Kd_task = np.linalg.solve(S, Bd.T @ P @ Ad)      # discrete LQR in task coordinates
    Kd = Kd_task @ pieces.task.T
    diff = float(np.abs(K - Kd).max() / max(np.abs(Kd).max(), 1e-300))
    checks = {"dare_residual": are, "gain_vs_dlqr": diff}
    passed = are <= DARE_TOL and (diff <= GAIN_TOL or not nominal_only)
    return Certificate("mpc", bool(passed), checks, GAIN_TOL,
                       f"terminal P against the discrete Riccati equation (relative residual <= {DARE_TOL:g}); "
                       f"the QP's unconstrained first move (-H^-1 G) against the discrete LQR gain of the "
                       f"nominal model (<= {GAIN_TOL:g}; multi-stage: the average over scenarios, and with move "
                       "blocking a coarser plan, so the check is informative only); force and constraint violations "
                       "are checked on every step of every closed-loop run")
