"""Building and solving the LMIs with Clarabel: directly for region designs (:mod:`.clarabel`),
through CVXPY for H2 and H-infinity (and region designs with ``modeler = "cvxpy"``, the reference),
and the numpy re-evaluation of every block with the solver's matrices."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ...design import Certificate, SolverInfo
from ...model.region import Region
from .blocks import NON_STRICT, h2_blocks, hinf_blocks, region_blocks

Q_FLOOR = 0.01       # Q >= Q_FLOOR I fixes the scale of the homogeneous LMIs (1 left Clarabel "inaccurate")
EPS = 1e-6 * Q_FLOOR # strictness margin of "< 0" LMIs, on the same scale
LMI_TOL = 1e-7       # largest eigenvalue a "<= 0" block may have in the numpy re-check
POLISH_STEPS = 3     # Kleinman steps that may polish the CVXPY LQR gain (quadratic convergence)
HINF_RELAX = 1.005   # H-infinity designs sit 0.5 % above the infimum gamma, as hinfsyn's suboptimal mode


@dataclass(frozen=True)
class LmiResult:
    """Raw result of one LMI solve (before it becomes a :class:`Design`)."""

    status: str
    K: np.ndarray | None
    Q: np.ndarray | None
    W: np.ndarray | None
    solver: SolverInfo
    cost: float | None = None
    message: str = ""
    certificate: Certificate | None = None
    block_max_eig: dict = field(default_factory=dict)
    lyapunov_dual: np.ndarray | None = None


@dataclass(frozen=True)
class LmiProblem:
    """What to solve: vertex matrices, the input matrix, and the pieces of the objective."""

    A_vertices: np.ndarray            # (v, n, n)
    B: np.ndarray                     # (n, m)
    region: Region = Region()
    objective: str = "gain"           # "gain" | "none" | "h2" | "hinf"
    B1: np.ndarray | None = None
    Qx: np.ndarray | None = None
    R: np.ndarray | None = None
    gamma: float | None = None        # hinf only: fix gamma and maximise min eig(Q) instead
    modeler: str = "direct"           # region designs: "direct" (Clarabel, lmi_direct) or "cvxpy"


def _performance_matrices(Qx, R, n, m):
    from scipy.linalg import sqrtm

    C1 = np.vstack([np.real(sqrtm(Qx)), np.zeros((m, n))])
    D12 = np.vstack([np.zeros((n, m)), np.real(sqrtm(R))])
    return C1, D12


def solve_lmi(problem: LmiProblem, tol: float = 1e-8) -> LmiResult:
    """Build and solve with Clarabel (directly for region designs, else through CVXPY); re-check in numpy."""
    if problem.objective in ("gain", "none") and problem.modeler == "direct":
        return _solve_region_direct(problem, tol)
    return _solve_with_cvxpy(problem, tol)


def _solve_region_direct(problem: LmiProblem, tol: float) -> LmiResult:
    """The region LMIs of :func:`region_blocks`, assembled for Clarabel by :mod:`.lmi_direct`."""
    from .clarabel import STATUS, AffineLmiProblem

    start = time.perf_counter()
    Av = np.asarray(problem.A_vertices)
    n, m = problem.B.shape
    scale = 1.0 / np.abs(problem.B).max()
    Bs = problem.B * scale
    gain = problem.objective == "gain"
    lp = AffineLmiProblem(n, m, with_t=gain)
    lp.add_psd(lambda Q, W, t: Q, shift=Q_FLOOR)
    if gain:
        lp.add_psd(lambda Q, W, t: np.block([[t * np.eye(m), W], [W.T, Q]]))
    for A in Av:
        for name in region_blocks(A, Bs, np.eye(n), np.zeros((m, n)), problem.region, np.block):
            lp.add_psd(lambda Q, W, t, A=A, name=name: -region_blocks(A, Bs, Q, W, problem.region, np.block)[name],
                       shift=EPS)
    cost = np.zeros(lp.n_x)
    if gain:
        cost[-1] = 1.0
    sol = lp.solve(cost, tol)
    build = time.perf_counter() - start - float(sol.solve_time)   # assembling the blocks + Clarabel's setup
    status = STATUS.get(str(sol.status), str(sol.status))
    solver = SolverInfo("CLARABEL (direct)", status, int(sol.iterations), float(sol.solve_time), build)
    if status.startswith("infeasible"):
        return LmiResult("infeasible", None, None, None, solver, message=f"Clarabel: {status}")
    if status not in ("optimal", "optimal_inaccurate"):
        return LmiResult("failed", None, None, None, solver, message=f"Clarabel: {status}")
    Qv, Wv, t = lp.unpack(np.asarray(sol.x))
    K = scale * np.linalg.solve(Qv, Wv.T).T
    cost_value = float(scale * np.sqrt(max(t, 0.0) / Q_FLOOR)) if gain else None

    return LmiResult("ok", K, Qv, Wv, solver, cost_value,
                     block_max_eig=_recheck_blocks(problem, Av, Bs, Qv, Wv, None, {}))


def _solve_with_cvxpy(problem: LmiProblem, tol: float) -> LmiResult:
    import cvxpy as cp

    start = time.perf_counter()
    Av = np.asarray(problem.A_vertices)
    n, m = problem.B.shape
    scale = 1.0 / np.abs(problem.B).max()   # u = scale * u': B' has unit entries
    Bs = problem.B * scale
    Q = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((m, n))
    eye = lambda k: np.eye(k)
    constraints = []
    cost_var = None
    perf = {}
    if problem.objective in ("h2", "hinf"):
        C1, D12 = _performance_matrices(problem.Qx, problem.R * scale**2, n, m)
        perf = dict(B1=problem.B1, C1=C1, D12=D12)
    if problem.objective == "h2":
        Z = cp.Variable((n + m, n + m), symmetric=True)
        cost_var = Z
        objective = cp.Minimize(cp.trace(Z))
        lyapunov = []
        for A in Av:
            blocks = h2_blocks(A, Bs, Q, W, Z, bmat=cp.bmat, **perf)
            lyapunov.append(blocks["lyapunov"] << 0)
            constraints += [lyapunov[-1], blocks["cost"] << 0]
        constraints.append(Q >> EPS * np.eye(n))
    elif problem.objective == "hinf":
        if problem.gamma is None:
            gamma = cp.Variable()
            cost_var = gamma
            objective = cp.Minimize(gamma)
            constraints.append(Q >> EPS * np.eye(n))
        else:
            # gamma fixed slightly above its infimum: spend the slack on a well-conditioned Q
            # (the infimum is often reached only as K -> infinity).
            gamma = cp.Constant(problem.gamma)
            cost_var = gamma
            floor = cp.Variable()
            objective = cp.Maximize(floor)
            constraints.append(Q >> floor * np.eye(n))
        for A in Av:
            block = hinf_blocks(A, Bs, Q, W, gamma, bmat=cp.bmat, eye=eye, **perf)["bounded-real"]
            constraints.append(block << -EPS * np.eye(block.shape[0]))
    else:
        constraints.append(Q >> Q_FLOOR * np.eye(n))
        if problem.objective == "gain":
            t = cp.Variable()
            cost_var = t
            objective = cp.Minimize(t)
            constraints.append(cp.bmat([[t * np.eye(m), W], [W.T, Q]]) >> 0)
        else:
            objective = cp.Minimize(0)
    if problem.objective in ("gain", "none") or not problem.region.empty_spec:
        for A in Av:
            for block in region_blocks(A, Bs, Q, W, problem.region, cp.bmat).values():
                constraints.append(block << -EPS * np.eye(block.shape[0]))
    prob = cp.Problem(objective, constraints)
    try:
        with warnings.catch_warnings():
            # "Solution may be inaccurate": we re-check every solution in numpy instead.
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol, max_iter=200)
    except cp.error.SolverError as e:
        return LmiResult("failed", None, None, None, SolverInfo("CLARABEL", "error"), message=str(e))
    stats = prob.solver_stats
    # Everything but the solver: building the expressions, CVXPY's compilation, unpacking.
    build = time.perf_counter() - start - (stats.solve_time or 0.0)
    solver = SolverInfo("CVXPY + CLARABEL", prob.status, stats.num_iters, stats.solve_time, build)
    if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return LmiResult("infeasible", None, None, None, solver, message=f"Clarabel: {prob.status}")
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or Q.value is None:
        return LmiResult("failed", None, None, None, solver, message=f"Clarabel: {prob.status}")
    Qv = 0.5 * (Q.value + Q.value.T)
    Wv = W.value
    K = scale * np.linalg.solve(Qv, Wv.T).T    # K = scale * W Q^-1
    if problem.objective == "h2":
        cost = float(np.trace(cost_var.value))
    elif problem.objective == "hinf":
        cost = float(cost_var.value)
    elif problem.objective == "gain":
        # [[t I, W], [W', Q]] >= 0 and Q >= c I give K'K <= (t / c) I.
        cost = float(scale * np.sqrt(max(cost_var.value, 0.0) / Q_FLOOR))   # bound on ||K||_2
    else:
        cost = None
    block_eigs = _recheck_blocks(problem, Av, Bs, Qv, Wv, cost_var, perf)
    dual = np.asarray(lyapunov[0].dual_value) if problem.objective == "h2" else None
    return LmiResult("ok", K, Qv, Wv, solver, cost, block_max_eig=block_eigs, lyapunov_dual=dual)




def _recheck_blocks(problem, Av, Bs, Qv, Wv, cost_var, perf) -> dict:
    """Largest eigenvalue of every LMI block, re-evaluated in numpy with the solver's matrices.

    Values are raw: a strict block ("< 0", including ``-Q``) must come out
    negative, a non-strict one ("<= 0") at most :data:`LMI_TOL`.
    """
    out = {"Q_positive": -float(np.linalg.eigvalsh(Qv).min())}
    for i, A in enumerate(Av):
        blocks = {}
        if problem.objective in ("gain", "none") or not problem.region.empty_spec:
            blocks.update(region_blocks(A, Bs, Qv, Wv, problem.region, np.block))
        if problem.objective == "h2":
            blocks.update(h2_blocks(A, Bs, Qv, Wv, cost_var.value, bmat=np.block, **perf))
        if problem.objective == "hinf":
            blocks.update(hinf_blocks(A, Bs, Qv, Wv, float(cost_var.value), bmat=np.block, eye=np.eye, **perf))
        for name, block in blocks.items():
            out[f"{name}@vertex{i}"] = float(np.linalg.eigvalsh(0.5 * (block + block.T)).max())
    return out


def blocks_hold(block_max_eig: dict) -> bool:
    """Strict blocks negative, non-strict ones within :data:`LMI_TOL`."""
    return all(v <= LMI_TOL if k.split("@")[0] in NON_STRICT else v < 0 for k, v in block_max_eig.items())
