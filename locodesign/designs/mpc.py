"""MPC with force limits as a :class:`~locodesign.design.Design`.

The design builds the condensed QP once (:mod:`locodesign.mpc.qp`), the
controller of the chosen backend, and the *linear equivalent*: the gain MPC
applies when no limit is active, computed from the QP (``-H^-1 G``), not
assumed.  Its certificate re-checks, in numpy, that the terminal weight solves
the discrete Riccati equation and that this gain equals the discrete LQR gain
(the unconstrained MPC with a Riccati terminal cost *is* LQR); constraint
violations along closed-loop runs are checked step by step by the controller
and reported by the evaluator.

``robust = true``: multi-stage MPC over a scenario tree (do-mpc's robust MPC
with robust horizon 1): one model per (mu, k) scenario -- the nominal first,
then the box's vertices (``scenarios = "vertices"``, 5) or the 3 x 3 grid of
{low, nominal, high} (``"grid"``, 9) -- one shared first move, limits imposed
on every scenario's prediction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..design import Certificate, Design, SolverInfo
from ..errors import ProblemError
from ..mpc.closed_loop import simulate
from ..mpc.qp import MpcSettings, multi_stage, regulation_task, speed_task
from ..plant import Plant
from ..problem import weight_matrix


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


@dataclass
class MpcPolicy:
    """A built MPC: the controller and what the closed loop needs.

    ``v_ref`` is set for the speed task, whose runs start from rest and whose
    disturbance responses start from the cruise ``cruise_state``.
    """

    controller: object
    model_plant: Plant
    dt: float
    F_max: float
    v_ref: float | None = None
    cruise_state: np.ndarray | None = None

    def simulate(self, plant: Plant, x0, t_final: float, disturbance: float = 0.0, progress=None):
        return simulate(self.controller, self.model_plant, plant, x0, t_final, self.dt, disturbance, self.F_max,
                        progress=progress)

    def task_start(self, x0) -> np.ndarray:
        """Where the task's run starts: ``x0`` for regulation, rest for the speed task."""
        return np.zeros(self.model_plant.n_states) if self.v_ref is not None else np.asarray(x0, dtype=float)


def cruise_state(plant: Plant, task) -> np.ndarray:
    """A full state at the task's steady state: positions with the steady deflections, x_N = 0."""
    x = np.zeros(plant.n_states)
    x[1::2] = task.z_ss[plant.n_units - 1:]
    deflections = task.z_ss[: plant.n_units - 1]
    x[0::2] = np.concatenate([np.cumsum(deflections[::-1])[::-1], [0.0]])
    return x


def settings_from_spec(plant: Plant, spec) -> MpcSettings:
    n_task = plant.n_states if spec.v_ref is None else 2 * plant.n_units - 1
    if spec.v_ref is not None:
        if spec.Q is not None:
            raise ProblemError("with v_ref the cost is set by velocity_weight and deflection_weight, not Q", key="Q")
        nd = plant.n_units - 1
        Q = np.diag([spec.deflection_weight] * nd + [spec.velocity_weight] * plant.n_units)
    else:
        Q = np.eye(n_task) if spec.Q is None else weight_matrix(spec.Q, n_task, "Q", positive=False)
    R = weight_matrix(spec.R, plant.n_inputs, "R", positive=True)
    return MpcSettings(spec.dt, spec.horizon, spec.F_max, Q, R, spec.dF_max, spec.deflection_max,
                       spec.deflection_penalty, spec.deflection_soft)


def mpc(plant: Plant, spec, box=None) -> Design:
    """Build the MPC of ``spec`` (backend casadi or cvxpy; robust multi-stage in casadi)."""
    start = time.perf_counter()
    settings = settings_from_spec(plant, spec)
    task_of = (lambda p: regulation_task(p)) if spec.v_ref is None else (lambda p: speed_task(p, spec.v_ref))
    if spec.robust:
        if spec.backend != "casadi":
            raise ProblemError("robust (multi-stage) MPC is built in CasADi: use backend = \"casadi\"",
                               key="backend")
        params = scenario_parameters(plant, box, spec.scenarios)
    else:
        params = [(plant.mu, plant.k)]
    plants = [plant.with_parameters(mu=m, k=k) for m, k in params]
    try:
        qp, pieces = multi_stage(plants, [task_of(p) for p in plants], settings, spec.branch_block)
    except (np.linalg.LinAlgError, ValueError) as e:
        return Design(spec.name, spec.method, plant, "failed", None, SolverInfo(spec.backend, "error"),
                      message=f"building the QP failed: {e}")
    if spec.backend == "casadi":
        from ..mpc.backends import CasadiController

        controller = CasadiController(qp)
        solver_name = "CasADi conic (daqp)"
    elif spec.backend == "cvxpy":
        from ..mpc.backends import CvxpyController

        controller = CvxpyController(qp)
        solver_name = "CVXPY (DPP) + OSQP, Clarabel fallback"
    else:
        from ..mpc.backends import ClippedLqrController

        pc = pieces[0]
        S = settings.R + pc.Bd.T @ pc.P @ pc.Bd
        controller = ClippedLqrController(np.linalg.solve(S, pc.Bd.T @ pc.P @ pc.Ad), pc.task, spec.F_max)
        solver_name = "discrete LQR, clipped"
    build = time.perf_counter() - start

    gain = qp.unconstrained_first_move()          # F0 = gain @ theta when nothing is active
    K = -gain[:, : plant.n_states]                # u = -K x
    if spec.backend == "clipped-lqr":
        K = controller.K @ pieces[0].task.T
    cert = _certificate(plant, pieces[0], settings, K, nominal_only=len(plants) == 1)
    details = {"scenarios": [list(p) for p in params], "horizon": spec.horizon, "dt": spec.dt,
               "unconstrained_gain_check": cert.checks.get("gain_vs_dlqr"), "qp_size": list(qp.A.shape),
               "n_variables": int(qp.H.shape[0])}
    solver = SolverInfo(solver_name, "built", None, None, build)
    policy = MpcPolicy(controller, plant, spec.dt, spec.F_max, spec.v_ref,
                       None if spec.v_ref is None else cruise_state(plant, pieces[0].task))
    return Design(spec.name, spec.method, plant, "ok" if cert.passed else "failed", K, solver, cert,
                  "" if cert.passed else "the unconstrained MPC gain differs from the discrete LQR gain",
                  details, controller=policy, dt=spec.dt)


def _certificate(plant, pieces, settings, K, nominal_only) -> Certificate:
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
    passed = are <= 1e-8 and (diff <= 1e-6 or not nominal_only)
    return Certificate("mpc", bool(passed), checks, 1e-6,
                       "terminal P checked against the discrete Riccati equation; the QP's unconstrained first "
                       "move (-H^-1 G) against the discrete LQR gain of the nominal model (multi-stage: the "
                       "average over scenarios, so the check is informative only)")
