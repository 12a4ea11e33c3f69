"""Building and solving the LMIs: assembled directly (:mod:`.clarabel`) for region designs and for
every design of a train (10 states and more), solved there by Clarabel or, from 10 states on, by
the Schur-complement interior-point method of :mod:`.ipm`; through CVXPY for small H2 and
H-infinity designs (and region designs with ``modeler = "cvxpy"``, the reference).  From 10 states
on every solver works in the balanced coordinates of :func:`state_scaling`; the numpy re-evaluation
of every block is done with the solver's matrices mapped back to the problem's own coordinates."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ...design import Certificate, SolverInfo
from ...model.region import Region
from .blocks import NON_STRICT, h2_blocks, hinf_blocks, region_blocks, stacked_block

Q_FLOOR = 0.01       # Q >= Q_FLOOR I fixes the scale of the homogeneous LMIs (1 left Clarabel "inaccurate")
EPS = 1e-6 * Q_FLOOR # strictness margin of "< 0" LMIs, on the same scale
LMI_TOL = 1e-7       # largest eigenvalue a "<= 0" block may have in the numpy re-check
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
    infeasibility: float | None = None   # the bounded-Q measure, when the direct path computed it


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
    scaling: bool = True              # 10 states and more: balanced coordinates (:func:`state_scaling`)
    backend: str = "auto"             # "auto" | "clarabel" (direct) | "ipm" (direct) | "cvxpy"


def state_scaling(A_vertices, enabled: bool = True) -> np.ndarray:
    """The diagonal ``T`` (as a vector) of the state change ``x = T x~`` the LMIs are solved in.

    A chain's position and velocity rows differ by its frequencies: ``A[x_i, v_i] = 1`` against
    ``A[v_i, x_i] = -sum k / M_i``, 0.2 for the paper's toy train and ~100 1/s^2 for a real one
    (1e5 kg, 1e7 N/m).  Balancing the mean ``|A_i|`` (LAPACK ``gebal``, no permutation) makes
    each state's row and column norms alike, which for a chain puts positions in units of
    velocity / omega_i (``T_pos ~ 1/omega_i``).  The factors are powers of 2, so ``T^-1 A T`` is
    exact in floating point, and every LMI keeps its meaning: the problem is only re-expressed
    (``Q = T Q~ T``, ``W = W~ T``, ``Q >= c I`` becomes ``Q~ >= c T^-2``), never changed.
    """
    from scipy.linalg import matrix_balance

    A = np.abs(np.asarray(A_vertices)).mean(axis=0)
    if not enabled or not np.any(A):
        return np.ones(A.shape[0])
    return np.asarray(matrix_balance(A, permute=False, separate=True)[1][0], dtype=float)


@dataclass(frozen=True)
class _Scaled:
    """The problem's matrices in the balanced coordinates ``x = T x~`` and the input scaled so that
    ``max |B~| = 1`` (``u = scale u~``)."""

    T: np.ndarray
    scale: float
    A_vertices: np.ndarray
    B: np.ndarray
    perf: dict

    @classmethod
    def of(cls, problem: "LmiProblem") -> "_Scaled":
        Av = np.asarray(problem.A_vertices, dtype=float)
        # Trains only: on the paper's 4 states the balancing ([2, 1, 2, 1]) buys nothing and moves
        # the robust H-infinity gain by ~2e-4 (the suboptimal solve's Q is not unique), which the
        # margins that test_margins.py quotes from python-control to 5 digits would see.
        T = state_scaling(Av, problem.scaling and Av.shape[-1] >= IPM_STATES)
        n, m = problem.B.shape
        Bt = problem.B / T[:, None]
        scale = 1.0 / np.abs(Bt).max()
        perf = {}
        if problem.objective in ("h2", "hinf"):
            C1, D12 = _performance_matrices(problem.Qx, problem.R * scale**2, n, m)
            perf = dict(B1=problem.B1 / T[:, None], C1=C1 * T[None, :], D12=D12)
        return cls(T, scale, Av / T[None, :, None] * T[None, None, :], Bt * scale, perf)

    def floor(self, c: float) -> np.ndarray:
        """``Q~ >= floor(c)`` is ``Q >= c I``."""
        return np.diag(c / self.T**2)

    def original(self, Qs, Ws):
        """``(Q, W, K)`` in the problem's coordinates and units from the scaled ``(Q~, W~)``."""
        Q = self.T[:, None] * Qs * self.T[None, :]
        Q = 0.5 * (Q + Q.T)
        W = Ws * self.T[None, :]
        return Q, W, self.scale * np.linalg.solve(Q, W.T).T

    def original_perf(self, problem: "LmiProblem") -> dict:
        """B1, C1, D12 of the problem's coordinates (input still scaled), for the re-check."""
        if not self.perf:
            return {}
        n, m = problem.B.shape
        C1, D12 = _performance_matrices(problem.Qx, problem.R * self.scale**2, n, m)
        return dict(B1=problem.B1, C1=C1, D12=D12)


def _performance_matrices(Qx, R, n, m):
    from scipy.linalg import sqrtm

    C1 = np.vstack([np.real(sqrtm(Qx)), np.zeros((m, n))])
    D12 = np.vstack([np.zeros((n, m)), np.real(sqrtm(R))])
    return C1, D12


def solve_lmi(problem: LmiProblem, tol: float = 1e-8) -> LmiResult:
    """Build and solve; re-check in numpy.

    Region designs (``modeler = "direct"``) and every H2 / H-infinity design of :data:`IPM_STATES`
    states or more are assembled directly (:mod:`.clarabel`); small ones go to Clarabel, larger ones
    to the Schur-complement interior-point method of :mod:`.ipm` (``problem.backend`` forces one).
    Small H2 / H-infinity designs, and region designs with ``modeler = "cvxpy"`` (the reference),
    go through CVXPY.
    """
    n = problem.B.shape[0]
    if problem.backend == "cvxpy" or (problem.backend == "auto" and (
            problem.modeler == "cvxpy" or (n < IPM_STATES and problem.objective in ("h2", "hinf")))):
        return _solve_with_cvxpy(problem, tol)
    return _solve_direct(problem, tol)


IPM_STATES = 10    # from this many states on (a train of 5 units) the LMIs go to :mod:`.ipm`
GAIN_RANGE = 1e6   # ... and W~ by GAIN_RANGE times the ceiling of Q~ (balanced units)
Q_RANGE = 1e4      # the fallback bounds Q between the floor and Q_RANGE times it, as the small-n measure


def _use_ipm(problem: LmiProblem) -> bool:
    return problem.backend == "ipm" or (problem.backend == "auto" and problem.B.shape[0] >= IPM_STATES)


def _solve_direct(problem: LmiProblem, tol: float) -> LmiResult:
    """:func:`_solve_direct_once`; for a region design whose IPM solve neither converged nor proved
    infeasibility (a near-singular Q: the infimum of the gain is approached as cond Q grows), the
    honest answer comes from the bounded problem ``Q_FLOOR I <= Q <= Q_RANGE Q_FLOOR I``: its
    least largest block eigenvalue (:func:`infeasibility_direct`) is > 0 -- no certificate with
    cond Q <= Q_RANGE exists, status "infeasible" -- or the bounded design is solved instead."""
    result = _solve_direct_once(problem, tol)
    if result.status != "failed" or not _use_ipm(problem) or problem.objective not in ("gain", "none"):
        return result
    measure = infeasibility_direct(problem, Q_RANGE)
    if measure is not None and measure > 0:
        return replace(result, status="infeasible", infeasibility=measure,
                       message=f"{result.message}; with cond Q <= {Q_RANGE:g} (and ||W~|| <= {GAIN_RANGE:g} max Q~) "
                               f"some region block keeps an eigenvalue >= {measure:.3g} x Q_FLOOR: infeasible")
    bounded = _solve_direct_once(problem, tol, q_range=Q_RANGE)
    if bounded.status == "ok":
        return replace(bounded, message=f"solved with cond Q <= {Q_RANGE:g} after the unbounded solve ended in "
                                        f"{result.solver.status}")
    return replace(result, infeasibility=measure)


def infeasibility_direct(problem: LmiProblem, q_range: float = 1e4):
    """The smallest s with every region block <= s Q_FLOOR I over ``Q_FLOOR I <= Q <= q_range Q_FLOOR I``,
    and ``||W~|| <= GAIN_RANGE max Q~``, assembled directly and solved by :mod:`.ipm` in the
    balanced coordinates (> 0: infeasible in that range; None if the solve failed)."""
    from .blocks import _t
    from .clarabel import AffineLmi

    n, m = problem.B.shape
    sc = _Scaled.of(problem)
    lp = AffineLmi({"Q": (n, n), "W": (m, n), "s": ()}, ("Q",), batched=True)
    low, high = sc.floor(Q_FLOOR), sc.floor(q_range * Q_FLOOR)
    lp.add_psd(lambda Q, W, s: Q - low)
    lp.add_psd(lambda Q, W, s: high - Q)
    # W bounded too (||W~|| <= GAIN_RANGE max Q~, so ||K~|| <= GAIN_RANGE q_range in the balanced units):
    # otherwise the least s may be approached only as W -> infinity, and the iterates diverge.
    w_max = GAIN_RANGE * float(np.diag(high).max())
    lp.add_psd(lambda Q, W, s: stacked_block([[w_max * np.eye(m), W], [_t(W), w_max * np.eye(n)]]))
    for A in sc.A_vertices:
        names = region_blocks(A, sc.B, np.eye(n), np.zeros((m, n)), problem.region, np.block)
        lp.add_psd_blocks(lambda Q, W, s, A=A: {k: s * np.eye(b.shape[-1]) - b for k, b in
                                                region_blocks(A, sc.B, Q, W, problem.region, stacked_block).items()},
                          dict.fromkeys(names, 0.0))
    sol = lp.solve_ipm(lp.linear(lambda s, **v: s))
    if sol.status not in ("Solved", "AlmostSolved"):
        return None
    return float(lp.unknowns(np.asarray(sol.x))["s"]) / Q_FLOOR


def _solve_direct_once(problem: LmiProblem, tol: float, q_range: float | None = None) -> LmiResult:
    """Every LMI of the objective and the region, built by the numpy builders of :mod:`.blocks`
    on stacks of basis unknowns (coefficients kept sparse, :class:`.clarabel.AffineLmi`), solved
    by Clarabel or by :mod:`.ipm`, in the balanced coordinates of :class:`_Scaled`."""
    from .blocks import _t, h2_split_blocks
    from .clarabel import STATUS, AffineLmi

    start = time.perf_counter()
    sc = _Scaled.of(problem)
    n, m = problem.B.shape
    Bs = sc.B
    objective = problem.objective
    shapes = {"Q": (n, n), "W": (m, n)}
    symmetric = ["Q"]
    if objective == "gain":
        shapes["t"] = ()
    elif objective == "h2":
        shapes["Y"] = (m, m)
        symmetric.append("Y")
    elif objective == "hinf":
        shapes["g"] = ()           # gamma, or the floor of Q when gamma is fixed
    lp = AffineLmi(shapes, symmetric, batched=True)
    eye = lambda k: np.eye(k)
    R_half = None
    if objective == "h2":
        R_half = sc.perf["D12"][n:]
    if objective in ("gain", "none"):
        floor = sc.floor(Q_FLOOR)
        lp.add_psd(lambda Q, W, **v: Q - floor)
        if q_range is not None:
            ceiling = sc.floor(q_range * Q_FLOOR)
            lp.add_psd(lambda Q, W, **v: ceiling - Q)
    elif objective == "hinf" and problem.gamma is not None:
        unit = sc.floor(1.0)
        lp.add_psd(lambda Q, W, g: Q - g * unit)
    else:
        floor = sc.floor(EPS)
        lp.add_psd(lambda Q, W, **v: Q - floor)
    if objective == "gain":
        lp.add_psd(lambda Q, W, t: stacked_block([[t * np.eye(m), W], [_t(W), Q]]))
    with_region = objective in ("gain", "none") or not problem.region.empty_spec
    for A in sc.A_vertices:
        def blocks(Q, W, A=A, **v):
            out = {}
            if with_region:
                out.update({k: -b for k, b in region_blocks(A, Bs, Q, W, problem.region, stacked_block).items()})
            if objective == "h2":
                out.update({k: -b for k, b in h2_split_blocks(A, Bs, Q, W, v["Y"], sc.perf["B1"], R_half,
                                                              stacked_block).items()})
            if objective == "hinf":
                gamma = problem.gamma if problem.gamma is not None else v["g"]
                out.update({k: -b for k, b in hinf_blocks(A, Bs, Q, W, gamma, bmat=stacked_block, eye=eye,
                                                          **sc.perf).items()})
            return out

        probe = blocks(np.eye(n), np.zeros((m, n)), Y=np.eye(m), g=1.0)
        lp.add_psd_blocks(blocks, {k: 0.0 if k in NON_STRICT else EPS for k in probe})
    if objective == "gain":
        cost = lp.linear(lambda t, **v: t)
    elif objective == "h2":
        Qx_scaled = sc.T[:, None] * problem.Qx * sc.T[None, :]
        cost = lp.linear(lambda Q, Y, **v: np.trace(Qx_scaled @ Q, axis1=-2, axis2=-1)
                         + np.trace(Y, axis1=-2, axis2=-1))
    elif objective == "hinf":
        cost = lp.linear(lambda g, **v: -g if problem.gamma is not None else g)
    else:
        cost = np.zeros(lp.n_x)
    use_ipm = _use_ipm(problem)
    sol = lp.solve_ipm(cost, tol) if use_ipm else lp.solve(cost, tol)
    build = time.perf_counter() - start - float(sol.solve_time)   # assembling the blocks + the solver's setup
    status = STATUS.get(str(sol.status), str(sol.status))
    name = "IPM (direct, Schur complement)" if use_ipm else "CLARABEL (direct)"
    solver = SolverInfo(name, status, int(sol.iterations), float(sol.solve_time), build)
    who = "IPM" if use_ipm else "Clarabel"
    if status.startswith("infeasible"):
        return LmiResult("infeasible", None, None, None, solver, message=f"{who}: {status}")
    if status not in ("optimal", "optimal_inaccurate"):
        return LmiResult("failed", None, None, None, solver, message=f"{who}: {status}")
    v = lp.unknowns(np.asarray(sol.x))
    Qv, Wv, K = sc.original(v["Q"], v["W"])
    dual = None
    if objective == "gain":
        cost_value = float(sc.scale * np.sqrt(max(float(v["t"]), 0.0) / Q_FLOOR))
        bound = None
    elif objective == "h2":
        bound = {"Y": v["Y"]}
        cost_value = float(np.trace(problem.Qx @ Qv) + np.trace(v["Y"]))
        if use_ipm:
            # The multiplier of the first vertex's Lyapunov block, T P T in the scaled coordinates.
            names = list(probe)
            index = 1 + names.index("lyapunov")
            dual = np.asarray(sol.Z[index]) / sc.T[:, None] / sc.T[None, :]
    elif objective == "hinf":
        cost_value = float(problem.gamma if problem.gamma is not None else v["g"])
        bound = cost_value
    else:
        cost_value = bound = None
    block_eigs = _recheck_blocks(problem, problem.A_vertices, problem.B * sc.scale, Qv, Wv, bound,
                                 sc.original_perf(problem))
    return LmiResult("ok", K, Qv, Wv, solver, cost_value, block_max_eig=block_eigs, lyapunov_dual=dual)


def _solve_with_cvxpy(problem: LmiProblem, tol: float) -> LmiResult:
    import cvxpy as cp

    start = time.perf_counter()
    sc = _Scaled.of(problem)
    Av = sc.A_vertices
    n, m = problem.B.shape
    scale = sc.scale   # u = scale * u': B' has unit entries
    Bs = sc.B
    Q = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((m, n))
    eye = lambda k: np.eye(k)
    constraints = []
    cost_var = None
    perf = sc.perf
    if problem.objective == "h2":
        Z = cp.Variable((n + m, n + m), symmetric=True)
        cost_var = Z
        objective = cp.Minimize(cp.trace(Z))
        lyapunov = []
        for A in Av:
            blocks = h2_blocks(A, Bs, Q, W, Z, bmat=cp.bmat, **perf)
            lyapunov.append(blocks["lyapunov"] << 0)
            constraints += [lyapunov[-1], blocks["cost"] << 0]
        constraints.append(Q >> sc.floor(EPS))
    elif problem.objective == "hinf":
        if problem.gamma is None:
            gamma = cp.Variable()
            cost_var = gamma
            objective = cp.Minimize(gamma)
            constraints.append(Q >> sc.floor(EPS))
        else:
            # gamma fixed slightly above its infimum: spend the slack on a well-conditioned Q
            # (the infimum is often reached only as K -> infinity).
            gamma = cp.Constant(problem.gamma)
            cost_var = gamma
            floor = cp.Variable()
            objective = cp.Maximize(floor)
            constraints.append(Q >> floor * sc.floor(1.0))
        for A in Av:
            block = hinf_blocks(A, Bs, Q, W, gamma, bmat=cp.bmat, eye=eye, **perf)["bounded-real"]
            constraints.append(block << -EPS * np.eye(block.shape[0]))
    else:
        constraints.append(Q >> sc.floor(Q_FLOOR))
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
    Qv, Wv, K = sc.original(0.5 * (Q.value + Q.value.T), W.value)   # K = scale * W Q^-1
    if problem.objective == "h2":
        cost = float(np.trace(cost_var.value))
    elif problem.objective == "hinf":
        cost = float(cost_var.value)
    elif problem.objective == "gain":
        # [[t I, W], [W', Q]] >= 0 and Q >= c I give K'K <= (t / c) I.
        cost = float(scale * np.sqrt(max(cost_var.value, 0.0) / Q_FLOOR))   # bound on ||K||_2
    else:
        cost = None
    # The re-check is in the problem's own coordinates, with the unscaled matrices.
    bound = {"Z": cost_var.value} if problem.objective == "h2" else (
        float(cost_var.value) if problem.objective == "hinf" else None)
    block_eigs = _recheck_blocks(problem, problem.A_vertices, problem.B * scale, Qv, Wv, bound,
                                 sc.original_perf(problem))
    # The multiplier of T^-1 (...) T^-1 <= 0 is T P T: P = T^-1 (T P T) T^-1.
    dual = (np.asarray(lyapunov[0].dual_value) / sc.T[:, None] / sc.T[None, :]
            if problem.objective == "h2" else None)
    return LmiResult("ok", K, Qv, Wv, solver, cost, block_max_eig=block_eigs, lyapunov_dual=dual)




def _recheck_blocks(problem, Av, Bs, Qv, Wv, bound, perf) -> dict:
    """Largest eigenvalue of every LMI block, re-evaluated in numpy with the solver's matrices
    (``bound``: ``{"Z": Z}`` or ``{"Y": Y}`` of an H2 design, gamma of an H-infinity one).

    Values are raw: a strict block ("< 0", including ``-Q``) must come out
    negative, a non-strict one ("<= 0") at most :data:`LMI_TOL`.
    """
    out = {"Q_positive": -float(np.linalg.eigvalsh(Qv).min())}
    for i, A in enumerate(Av):
        blocks = {}
        if problem.objective in ("gain", "none") or not problem.region.empty_spec:
            blocks.update(region_blocks(A, Bs, Qv, Wv, problem.region, np.block))
        if problem.objective == "h2" and "Z" in bound:
            blocks.update(h2_blocks(A, Bs, Qv, Wv, bound["Z"], bmat=np.block, **perf))
        elif problem.objective == "h2":
            from .blocks import h2_split_blocks

            R_half = perf["D12"][Qv.shape[0]:]
            blocks.update(h2_split_blocks(A, Bs, Qv, Wv, bound["Y"], perf["B1"], R_half, np.block))
        if problem.objective == "hinf":
            blocks.update(hinf_blocks(A, Bs, Qv, Wv, bound, bmat=np.block, eye=np.eye, **perf))
        for name, block in blocks.items():
            out[f"{name}@vertex{i}"] = float(np.linalg.eigvalsh(0.5 * (block + block.T)).max())
    return out


def blocks_hold(block_max_eig: dict) -> bool:
    """Strict blocks negative, non-strict ones within :data:`LMI_TOL`."""
    return all(v <= LMI_TOL if k.split("@")[0] in NON_STRICT else v < 0 for k, v in block_max_eig.items())
