"""Solvers of the condensed QP: CasADi + DAQP (fast) and CVXPY + Clarabel (the reference).

Both take the state and the previous force and return the first move in
newtons.  Neither is trusted: every solution is checked for finiteness and
for bound / constraint violation before it is used, and a failed check is
reported as the step's status instead of a force.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from .qp import CondensedQP

BOUND_TOL = 1e-8       # force bounds, scaled (1 = F_max): 2e-7 N at F_max = 20 N (DAQP: ~1e-9)
ROW_TOL = 1e-6         # rate rows (N) and deflection rows (m), in their own units: the 1e-6 contract


@dataclass
class StepResult:
    """One solve: the move (N), the solver's word, iterations, time (s) and the checked violation."""

    F: np.ndarray | None
    status: str
    iterations: int
    solve_time: float
    violation: float
    ok: bool


# DAQP's exit flags (daqp/include/constants.h), which CasADi passes on as bare numbers.
DAQP_EXIT = {"1": "optimal", "2": "soft optimal", "-1": "infeasible", "-2": "cycling", "-3": "unbounded",
             "-4": "iteration limit", "-5": "nonconvex", "-6": "overdetermined initial active set"}


class CasadiController:
    """``conic`` with the DAQP plugin, built once; one compiled call per step.

    H and A are constant, converted to CasADi matrices once; per step only
    ``g``, ``lba``, ``uba`` (affine in the state, computed in numpy) change.
    Warm start: the previous step's multipliers select DAQP's initial active set.
    """

    name = "casadi"

    def __init__(self, qp: CondensedQP, warm_start: bool = True):
        import casadi as ca

        self.qp = qp
        self.warm_start = warm_start
        nw = qp.H.shape[0]
        self._H = ca.DM(qp.H)
        self._A = ca.DM(qp.A) if qp.A.size else ca.DM(0, nw)
        self._lbx = ca.DM(qp.lbx)
        self._ubx = ca.DM(qp.ubx)
        self._solver = ca.conic("mpc", "daqp", {"h": self._H.sparsity(), "a": self._A.sparsity()},
                                {"error_on_fail": False, "print_time": False,
                                 "daqp": {"primal_tol": 1e-12, "zero_tol": 1e-14}})
        self._lam_x = None
        self._lam_a = None

    def reset(self):
        self._lam_x = self._lam_a = None

    def step(self, x, F_prev) -> StepResult:
        qp = self.qp
        theta = qp.theta(x, F_prev)
        g = qp.G @ theta
        lba, uba = qp.bounds(theta)
        args = dict(h=self._H, g=g, a=self._A, lba=lba, uba=uba, lbx=self._lbx, ubx=self._ubx)
        if self.warm_start and self._lam_x is not None:
            args.update(lam_x0=self._lam_x, lam_a0=self._lam_a)
        start = time.perf_counter()
        sol = self._solver(**args)
        elapsed = time.perf_counter() - start
        stats = self._solver.stats()
        w = np.asarray(sol["x"]).ravel()
        if self.warm_start:
            self._lam_x, self._lam_a = sol["lam_x"], sol["lam_a"]
        code = str(stats.get("return_status", ""))
        words = f"daqp {code} ({DAQP_EXIT[code]})" if code in DAQP_EXIT else f"daqp {code}"
        return _checked(qp, w, theta, words, bool(stats.get("success", False)),
                        int(stats.get("iter_count", 0) or 0), elapsed)


class CvxpyController:
    """The same QP in CVXPY with the state as a ``cp.Parameter`` (DPP: compiled once).

    Solved by OSQP with tight tolerances and solution polishing (an exact
    active-set refinement); the force is scaled to ``|u~| <= 1``, which is what
    OSQP needs here (in newtons, with B ~ 0.02, it takes thousands of iterations
    and can be off by newtons).  A step where OSQP does not reach "optimal"
    (it stalls on some problems with deflection slacks) is solved again by
    Clarabel, an interior-point method; the status then says so.
    """

    name = "cvxpy"
    OPTIONS = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20_000, "polishing": True, "warm_starting": True}
    # Tight: this QP is ill-conditioned when the deflection limit is active (1e-10 left the
    # first move 1e-4 N off DAQP's active-set answer; 1e-14 agrees to 1e-7 N).
    FALLBACK = {"tol_gap_abs": 1e-14, "tol_gap_rel": 1e-14, "tol_feas": 1e-14, "tol_ktratio": 1e-12, "max_iter": 500}

    def __init__(self, qp: CondensedQP):
        import cvxpy as cp

        self.qp = qp
        nw = qp.H.shape[0]
        self._theta = cp.Parameter(qp.G.shape[1])
        self._w = cp.Variable(nw)
        # 1/2 w'Hw as a sum of squares of a Cholesky factor keeps the problem DPP and quick to canonicalise.
        Lc = np.linalg.cholesky(qp.H)
        objective = 0.5 * cp.sum_squares(Lc.T @ self._w) + (qp.G @ self._theta) @ self._w
        finite_u = np.isfinite(qp.ubx)
        constraints = [self._w >= qp.lbx, self._w[finite_u] <= qp.ubx[finite_u]]
        if qp.A.size:
            lo = np.isfinite(qp.lba0)
            up = np.isfinite(qp.uba0)
            if lo.any():
                constraints.append(qp.A[lo] @ self._w >= qp.lba0[lo] + qp.La[lo] @ self._theta)
            if up.any():
                constraints.append(qp.A[up] @ self._w <= qp.uba0[up] + qp.Ua[up] @ self._theta)
        self._problem = cp.Problem(cp.Minimize(objective), constraints)
        self._theta.value = np.zeros(qp.G.shape[1])
        self._problem.solve(solver=cp.OSQP, **self.OPTIONS)   # compile once (DPP), warm up

    def reset(self):
        pass

    def _solve(self, solver, options) -> str:
        return _solve_with(self._problem, solver, options)

    def step(self, x, F_prev) -> StepResult:
        import cvxpy as cp

        qp = self.qp
        theta = qp.theta(x, F_prev)
        self._theta.value = theta
        start = time.perf_counter()
        status = self._solve(cp.OSQP, self.OPTIONS)
        if status != cp.OPTIMAL:
            status = self._solve(cp.CLARABEL, self.FALLBACK) + f" (Clarabel, after OSQP: {status})"
        elapsed = time.perf_counter() - start
        w = self._w.value
        ok = status.split(" ")[0] in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and w is not None
        w = np.full(qp.H.shape[0], np.nan) if w is None else np.asarray(w)
        iters = self._problem.solver_stats.num_iters if self._problem.solver_stats else 0
        return _checked(qp, w, theta, status, ok, int(iters or 0), elapsed)


def _solve_with(problem, solver, options) -> str:
    import cvxpy as cp

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # we check every solution ourselves
            problem.solve(solver=solver, **options)
        return problem.status
    except cp.error.SolverError as e:
        return f"error: {e}"


def _checked(qp: CondensedQP, w, theta, status, solver_ok, iterations, elapsed) -> StepResult:
    """Never trust the flag: finite, within bounds and constraints, or it is a failure."""
    if not np.all(np.isfinite(w)):
        return StepResult(None, f"{status}: NaN in the solution", iterations, elapsed, float("inf"), False)
    bound_violation, row_violation = qp.violations(w, theta)
    violation = max(bound_violation, row_violation)
    ok = solver_ok and bound_violation <= BOUND_TOL and row_violation <= ROW_TOL
    if solver_ok and not ok:
        status = (f"{status}, but it violates a bound by {bound_violation:.2g} (scaled) or a constraint by "
                  f"{row_violation:.2g}")
    F = qp.F_scale * w[: qp.n_inputs]
    return StepResult(F if ok else None, status, iterations, elapsed, violation, ok)


class ClippedLqrController:
    """The baseline: the discrete LQR gain of the same model and weights, clipped to +/- F_max.

    ``F = clip(F_ss - K (z - z_ss), -F_max, F_max)``, with the same task
    coordinates, sample time and weights as the MPC it is compared with.
    """

    name = "clipped-lqr"

    def __init__(self, K_task: np.ndarray, task, F_max: float):
        self.K = K_task
        self.task = task
        self.F_max = F_max

    def reset(self):
        pass

    def step(self, x, F_prev) -> StepResult:
        start = time.perf_counter()
        e = self.task.T @ np.asarray(x) - self.task.z_ss
        F = np.clip(self.task.F_ss - self.K @ e, -self.F_max, self.F_max)
        elapsed = time.perf_counter() - start
        ok = bool(np.all(np.isfinite(F)))
        return StepResult(F if ok else None, "clipped" if ok else "NaN", 0, elapsed, 0.0, ok)
