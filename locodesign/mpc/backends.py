"""Solvers of the condensed QP: DAQP's own workspace, CasADi ``conic`` + DAQP, CVXPY, Clarabel.

Each solver takes the step's data (``theta`` and the ``g``, ``lba``, ``uba`` it
gives) and returns an :class:`Attempt`: the raw decision vector and the
solver's own words.  None of them is trusted: :func:`check` tests every
attempt for finiteness and for bound and constraint violation before a move
is used (see :mod:`locodesign.mpc.controller`, which also recovers when an
attempt fails).

- ``daqp``: a DAQP workspace set up once (H and A never change), updated with
  ``g`` and the bounds each step and warm-started from the last active set;
- ``casadi``: CasADi's ``conic`` with the DAQP plugin, which sets the problem up
  afresh on every call (so it is always a cold start);
- ``cvxpy``: the same QP with ``theta`` as a ``cp.Parameter`` (DPP: compiled once),
  solved by DAQP through CVXPY;
- ``clarabel``: Clarabel's interior-point method on the same data, set up once
  and updated in place: the second solver of every backend.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from .qp import CondensedQP

BOUND_TOL = 1e-8       # force bounds, scaled (1 = the force scale): 2e-7 N at 20 N (DAQP: ~1e-9)
ROW_TOL = 1e-6         # rate rows (N) and deflection rows (m), in their own units: the 1e-6 contract
DAQP_INFINITY = 1e30   # DAQP's own "no bound"

# DAQP's exit flags (daqp/include/constants.h).
DAQP_EXIT = {1: "optimal", 2: "soft optimal", 3: "no freedom", 4: "optimal, inexact", -1: "infeasible", -2: "cycling", -3: "unbounded",
             -4: "iteration limit", -5: "nonconvex", -6: "overdetermined initial active set"}
DAQP_SETTINGS = {"primal_tol": 1e-10, "zero_tol": 1e-14, "cycle_tol": 50, "iter_limit": 5000}   # fewer cycling exits


@dataclass(frozen=True)
class Attempt:
    """One solver's answer: the decision vector (None when there is none) and its words."""

    w: np.ndarray | None
    words: str
    solver_ok: bool
    iterations: int
    seconds: float
    infeasible: bool = False     # the solver says no admissible move exists


@dataclass(frozen=True)
class Checked:
    """An attempt after the independent check: the move (N) or why it was refused."""

    F: np.ndarray | None
    w: np.ndarray | None
    words: str
    violation: float

    @property
    def ok(self) -> bool:
        return self.F is not None


def check(qp: CondensedQP, attempt: Attempt, theta) -> Checked:
    """Never trust the flag: finite, within bounds and constraints, or it is refused."""
    w = attempt.w
    if w is None or len(w) != qp.H.shape[0]:
        return Checked(None, None, f"{attempt.words}: no solution", float("inf"))
    if not np.all(np.isfinite(w)):
        return Checked(None, None, f"{attempt.words}: NaN in the solution", float("inf"))
    bound, row = qp.violations(w, theta)
    violation = max(bound, row)
    if not attempt.solver_ok:
        return Checked(None, None, attempt.words, violation)
    if bound > BOUND_TOL or row > ROW_TOL:
        return Checked(None, None, f"{attempt.words}, but it violates a bound by {bound:.2g} (scaled) or a "
                                   f"constraint by {row:.2g}", violation)
    # Within BOUND_TOL of the bounds: clip the roundoff so that an applied move is never above its limit.
    m = qp.n_inputs
    lower, upper = (qp.scale * qp.lbx[:m], qp.scale * qp.ubx[:m]) if qp.F_min is None else (qp.F_min, qp.F_max)
    F = np.clip(qp.first_move(w), lower, upper)
    return Checked(F, w, attempt.words, violation)


def _daqp_bounds(qp: CondensedQP, lba, uba):
    upper = np.concatenate([qp.ubx, uba])
    lower = np.concatenate([qp.lbx, lba])
    return np.minimum(upper, DAQP_INFINITY), np.maximum(lower, -DAQP_INFINITY)


class DaqpSolver:
    """DAQP's workspace (``daqp.Model``): H and A set up once, g and the bounds updated per step.

    ``warm = True`` keeps the workspace, so each solve starts from the last active
    set; ``warm = False`` sets up afresh every time (the cold retry).
    """

    def __init__(self, qp: CondensedQP, warm: bool = True):
        from ctypes import c_int

        self.qp = qp
        self.warm = warm
        self.label = "daqp" if warm else "daqp (cold)"
        self._H = np.ascontiguousarray(qp.H)
        self._A = np.ascontiguousarray(qp.A)
        self._sense = np.zeros(len(qp.lbx) + len(qp.lba0), dtype=c_int)
        self._model = None

    def reset(self) -> None:
        self._model = None

    def solve(self, theta, g, lba, uba) -> Attempt:
        import daqp

        upper, lower = _daqp_bounds(self.qp, lba, uba)
        start = time.perf_counter()
        if self._model is None or not self.warm:
            model = daqp.Model()
            model.settings = DAQP_SETTINGS
            flag, _ = model.setup(self._H, g, self._A, upper, lower, self._sense.copy())
            if flag < 0:
                return Attempt(None, f"daqp setup {flag}", False, 0, time.perf_counter() - start)
            self._model = model if self.warm else None
        else:
            model = self._model
            model.update(f=g, bupper=upper, blower=lower)
        x, _, flag, info = model.solve()
        elapsed = time.perf_counter() - start
        words = f"daqp {flag} ({DAQP_EXIT.get(flag, 'unknown')})"
        if flag < 0:
            self._model = None   # do not warm-start the next step from a failed active set
        return Attempt(np.array(x, dtype=float), words, flag in (1, 4), int(info.get("iterations", 0)), elapsed,
                       infeasible=flag == -1)


class CasadiSolver:
    """CasADi's ``conic`` with the DAQP plugin, built once (the plugin sets DAQP up on every call)."""

    label = "casadi (daqp)"

    def __init__(self, qp: CondensedQP):
        import casadi as ca

        self.qp = qp
        nw = qp.H.shape[0]
        self._H = ca.DM(qp.H)
        self._A = ca.DM(qp.A) if qp.A.size else ca.DM(0, nw)
        self._lbx = ca.DM(qp.lbx)
        self._ubx = ca.DM(qp.ubx)
        self._solver = ca.conic("mpc", "daqp", {"h": self._H.sparsity(), "a": self._A.sparsity()},
                                {"error_on_fail": False, "print_time": False, "daqp": DAQP_SETTINGS})
        if self._solver.name_in() != ["h", "g", "a", "lba", "uba", "lbx", "ubx", "x0", "lam_x0", "lam_a0", "q", "p"]:
            raise RuntimeError(f"unexpected conic inputs {self._solver.name_in()}")
        self._x_index = self._solver.name_out().index("x")
        self._empty = ca.DM()

    def reset(self) -> None:
        pass

    def solve(self, theta, g, lba, uba) -> Attempt:
        empty = self._empty
        start = time.perf_counter()
        # Positional call with the constant inputs kept as DM: a quarter less overhead than keywords.
        out = self._solver.call([self._H, g, self._A, lba, uba, self._lbx, self._ubx, empty, empty, empty, empty,
                                 empty])
        elapsed = time.perf_counter() - start
        sol = {"x": out[self._x_index]}
        stats = self._solver.stats()
        code = stats.get("return_status", "")
        try:
            code = int(code)
        except (TypeError, ValueError):
            pass
        words = f"daqp {code} ({DAQP_EXIT[code]})" if code in DAQP_EXIT else f"daqp {code}"
        return Attempt(np.asarray(sol["x"]).ravel(), words, bool(stats.get("success", False)),
                       int(stats.get("iter_count", 0) or 0), elapsed, infeasible=code == -1)


class CompiledCvxpy:
    """The QP in CVXPY with ``theta`` as a ``cp.Parameter`` (DPP: canonicalised once), shared by the
    CVXPY attempts of one design.

    ``1/2 w'Hw`` is a ``quad_form`` of the constant H (wrapped as PSD: it is positive definite by
    construction), which QP solvers receive as it is (a sum of squares of its Cholesky factor made
    CVXPY add a variable per row: three times as long per step).

    CVXPY's canonical form of a DPP problem is affine in the parameters, so it is read off once:
    ``q(theta) = q0 + Q1 theta``, ``G(theta) = G0 + G1 theta`` from the data CVXPY hands DAQP at
    ``theta = 0`` and at each unit vector, with P and F constant (checked).  Each step then costs two
    matrix-vector products and one DAQP call on exactly the data ``problem.solve`` would pass it,
    without CVXPY's per-solve Python work (about 1.5 ms here, 70 times the solver); the mapping back
    to ``w`` is checked against ``problem.solve`` at build.  The full ``problem.solve`` stays the
    path of the second solver (Clarabel).
    """

    def __init__(self, qp: CondensedQP):
        import cvxpy as cp

        nw = qp.H.shape[0]
        self.theta = cp.Parameter(qp.G.shape[1])
        self.w = cp.Variable(nw)
        objective = 0.5 * cp.quad_form(self.w, cp.psd_wrap(qp.H)) + (qp.G @ self.theta) @ self.w
        finite_u = np.isfinite(qp.ubx)
        constraints = [self.w >= qp.lbx, self.w[finite_u] <= qp.ubx[finite_u]]
        if qp.A.size:
            lo = np.isfinite(qp.lba0)
            up = np.isfinite(qp.uba0)
            if lo.any():
                constraints.append(qp.A[lo] @ self.w >= qp.lba0[lo] + qp.La[lo] @ self.theta)
            if up.any():
                constraints.append(qp.A[up] @ self.w <= qp.uba0[up] + qp.Ua[up] @ self.theta)
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        self.canonical = self._canonical_map(qp)

    def _canonical_map(self, qp: CondensedQP) -> dict | None:
        """CVXPY's DAQP data as affine maps of theta, or None if it is not of the expected form."""
        import cvxpy as cp

        n_theta = qp.G.shape[1]
        columns = []
        for i in range(n_theta + 1):
            self.theta.value = np.zeros(n_theta) if i == 0 else np.eye(n_theta)[i - 1]
            data = self.problem.get_problem_data(cp.DAQP)[0]
            columns.append(data)
        base = columns[0]
        if base["n_eq"] or base["n_var"] != qp.H.shape[0]:
            return None
        P, F = base["P"].toarray(), base["F"].toarray()
        if any(np.abs(c["P"].toarray() - P).max() > 0 or np.abs(c["F"].toarray() - F).max() > 0 for c in columns):
            return None
        q1 = np.column_stack([c["q"] - base["q"] for c in columns[1:]])
        g1 = np.column_stack([c["G"] - base["G"] for c in columns[1:]])
        canonical = {"P": np.ascontiguousarray(0.5 * (P + P.T)), "F": np.ascontiguousarray(F), "q0": base["q"].copy(),
                     "q1": q1, "g0": base["G"].copy(), "g1": g1}
        # The variable vector of the canonical problem must be w itself: compare with a real solve.
        theta = np.zeros(n_theta)
        theta[qp.n_states + qp.n_inputs] = 1.0
        self.theta.value = theta
        self.solve("DAQP", CvxpySolver.OPTIONS["DAQP"])
        w_direct = self._solve_canonical(canonical, theta)[0]
        if self.w.value is None or w_direct is None or np.abs(w_direct - self.w.value).max() > 1e-9:
            return None
        return canonical

    def _solve_canonical(self, c: dict, theta):
        import daqp
        from ctypes import c_int

        g = c["g0"] + c["g1"] @ theta
        x, _, flag, info = daqp.solve(c["P"], c["q0"] + c["q1"] @ theta, c["F"], g, np.full(len(g), -DAQP_INFINITY),
                                      np.zeros(len(g), dtype=c_int), **DAQP_SETTINGS)
        return (np.asarray(x, dtype=float) if flag in (1, 4) else None), flag, info

    def solve(self, solver: str, options: dict) -> str:
        import cvxpy as cp

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)   # every solution is checked anyway
                self.problem.solve(solver=solver, **options)
            return self.problem.status
        except cp.error.SolverError as e:
            return f"error: {e}"


class CvxpySolver:
    """One CVXPY attempt: DAQP on CVXPY's canonical data (an exact active-set answer, as the other
    backends; see :class:`CompiledCvxpy`), or Clarabel through ``problem.solve``.

    Clarabel is tight, because this QP is ill-conditioned when the deflection limit is active
    (1e-10 left the first move 1e-4 N off DAQP's active-set answer; 1e-14 agrees to 1e-7 N).
    OSQP is not used: on the speed task it ran into its iteration limit on most steps (0.4 s each).
    """

    OPTIONS = {"DAQP": dict(DAQP_SETTINGS),
               "CLARABEL": {"tol_gap_abs": 1e-14, "tol_gap_rel": 1e-14, "tol_feas": 1e-14, "tol_ktratio": 1e-12,
                            "max_iter": 500}}

    def __init__(self, compiled: CompiledCvxpy, solver: str = "DAQP"):
        self.compiled = compiled
        self.solver = solver
        self.options = self.OPTIONS[solver]
        self.label = f"cvxpy {solver.lower()}"

    def reset(self) -> None:
        pass

    def solve(self, theta, g, lba, uba) -> Attempt:
        import cvxpy as cp

        c = self.compiled
        if self.solver == "DAQP" and c.canonical is not None:
            start = time.perf_counter()
            w, flag, info = c._solve_canonical(c.canonical, theta)
            elapsed = time.perf_counter() - start
            return Attempt(w, f"{self.label}: daqp {flag} ({DAQP_EXIT.get(flag, 'unknown')})", w is not None,
                           int(info.get("iterations", 0)), elapsed, infeasible=flag == -1)
        c.theta.value = theta
        start = time.perf_counter()
        status = c.solve(self.solver, self.options)
        elapsed = time.perf_counter() - start
        w = c.w.value
        stats = c.problem.solver_stats
        iterations = int(stats.num_iters or 0) if stats is not None and stats.num_iters is not None else 0
        return Attempt(None if w is None else np.asarray(w, dtype=float), f"{self.label}: {status}",
                       status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE), iterations, elapsed,
                       infeasible=status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE))


class ClarabelSolver:
    """Clarabel on the same QP (bounds and rows as one nonnegative cone), set up once, updated per step."""

    label = "clarabel"
    SETTINGS = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "max_iter": 200,
                "presolve_enable": False}

    def __init__(self, qp: CondensedQP):
        self.qp = qp
        self._up = np.isfinite(qp.uba0)
        self._lo = np.isfinite(qp.lba0)
        self._ub = np.isfinite(qp.ubx)
        self._lb = np.isfinite(qp.lbx)
        self._solver = None

    def reset(self) -> None:
        pass

    def _b(self, lba, uba):
        qp = self.qp
        return np.concatenate([uba[self._up], -lba[self._lo], qp.ubx[self._ub], -qp.lbx[self._lb]])

    def _build(self, g, b):
        import clarabel
        from scipy import sparse

        qp = self.qp
        nw = qp.H.shape[0]
        rows = np.vstack([qp.A[self._up], -qp.A[self._lo], np.eye(nw)[self._ub], -np.eye(nw)[self._lb]])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, value in self.SETTINGS.items():
            setattr(settings, key, value)
        return clarabel.DefaultSolver(sparse.triu(sparse.csc_matrix(qp.H)).tocsc(), np.asarray(g, dtype=float),
                                      sparse.csc_matrix(rows), b, [clarabel.NonnegativeConeT(len(b))], settings)

    def solve(self, theta, g, lba, uba) -> Attempt:
        b = self._b(lba, uba)
        start = time.perf_counter()
        if self._solver is None:
            self._solver = self._build(g, b)
        else:
            self._solver.update(q=np.asarray(g, dtype=float), b=b)
        result = self._solver.solve()
        elapsed = time.perf_counter() - start
        status = str(result.status)
        return Attempt(np.asarray(result.x, dtype=float), f"clarabel: {status}", status == "Solved",
                       int(result.iterations), elapsed, infeasible="Infeasible" in status)
