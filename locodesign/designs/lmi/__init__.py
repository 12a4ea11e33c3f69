"""LMI state-feedback designs with CVXPY + Clarabel: pole regions, H2, H-infinity,
nominal or robust over the whole [uncertainty] box.

Change of variables (DESIGN.md): ``Q = P^-1 > 0``, ``W = K Q``, ``K = W Q^-1``,
``u = -K x``, ``M_i = A_i Q - B W``.  For a region (Chilali & Gahinet, IEEE TAC
41(3), 1996) every eigenvalue of ``A - BK`` lies in

- the half-plane ``Re s < -alpha`` iff ``M + M' + 2 alpha Q < 0``;
- the disk ``|s + q| < r`` iff ``[[-rQ, qQ + M], [qQ + M', -rQ]] < 0``;
- the sector ``damping > cos(theta)`` iff
  ``[[sin(theta)(M + M'), cos(theta)(M - M')], [cos(theta)(M' - M), sin(theta)(M + M')]] < 0``.

H2 (guaranteed cost, Boyd, El Ghaoui, Feron & Balakrishnan 1994, sec. 7.2):
``min trace(Z)`` s.t. ``M + M' + B1 B1' <= 0``, ``[[Z, C1 Q - D12 W], [., Q]] >= 0``
with ``C1 = [Qx^1/2; 0]``, ``D12 = [0; R^1/2]``.  H-infinity (bounded real lemma,
same book sec. 7.5): ``min gamma`` s.t.
``[[M + M', B1, (C1 Q - D12 W)'], [B1', -gamma I, 0], [C1 Q - D12 W, 0, -gamma I]] < 0``.

A is affine in (mu, k), so imposing every LMI at the four vertex matrices with
one (Q, W) makes it hold on the whole box (quadratic D-stability / guaranteed
cost).  Strict inequalities are imposed as ``<= -eps I`` with ``Q >= I``
fixing the scale, and the input is scaled by ``1/max|B|`` so that the problem
is well conditioned (B ~ 0.02 in newtons).  Every block is built symmetric
with ``cp.bmat``.

The certificate never trusts the solver's status: the same blocks are
re-evaluated in numpy with the returned (Q, W) (largest eigenvalue of each),
and the closed-loop poles are computed at every vertex and on a dense sample
of the box.  "optimal_inaccurate" is accepted only when that check passes.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ...design import Certificate, Design, SolverInfo
from ...errors import ProblemError
from ...model.plant import Plant
from ...model.region import REGION_TOL, Region
from .._box_check import dense_box_check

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


# -- LMI blocks, written once for cvxpy expressions and numpy arrays ------------------------
def region_blocks(A, B, Q, W, region: Region, bmat) -> dict:
    """The region LMIs ``name -> block`` (each must be negative definite)."""
    M = A @ Q - B @ W
    Mt = M.T
    blocks = {}
    if region.alpha is not None or region.empty_spec:
        blocks["half-plane"] = M + Mt + 2 * (region.alpha or 0.0) * Q
    if region.max_frequency is not None:
        r, q = region.max_frequency, region.disk_center
        blocks["disk"] = bmat([[-r * Q, q * Q + M], [q * Q + Mt, -r * Q]])
    if region.min_damping is not None:
        theta = np.arccos(region.min_damping)
        s, c = np.sin(theta), np.cos(theta)
        blocks["sector"] = bmat([[s * (M + Mt), c * (M - Mt)], [c * (Mt - M), s * (M + Mt)]])
    return blocks


def h2_blocks(A, B, Q, W, Z, B1, C1, D12, bmat) -> dict:
    """``lyapunov`` must be <= 0, ``-cost`` (the Schur block) <= 0."""
    M = A @ Q - B @ W
    CQ = C1 @ Q - D12 @ W
    return {"lyapunov": M + M.T + B1 @ B1.T, "cost": -bmat([[Z, CQ], [CQ.T, Q]])}


def hinf_blocks(A, B, Q, W, gamma, B1, C1, D12, bmat, eye) -> dict:
    """The bounded-real LMI ``name -> block`` (must be negative definite): ``||T_zw||_inf < gamma``."""
    M = A @ Q - B @ W
    CQ = C1 @ Q - D12 @ W
    nw, nz = B1.shape[1], C1.shape[0]
    zeros = np.zeros((nw, nz))
    return {"bounded-real": bmat([[M + M.T, B1, CQ.T], [B1.T, -gamma * eye(nw), zeros],
                                  [CQ, zeros.T, -gamma * eye(nz)]])}


# -- the solve ----------------------------------------------------------------------------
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


NON_STRICT = ("lyapunov", "cost")   # the H2 blocks are "<= 0"; every other block is "< 0"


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


# -- certificates over the box ------------------------------------------------------------------
def _certificate(result: LmiResult, plant: Plant, box, region: Region, robust: bool) -> tuple[Certificate, dict]:
    checks = {"max_strict_lmi_eig": max((v for k, v in result.block_max_eig.items()
                                         if k.split("@")[0] not in NON_STRICT), default=float("nan"))}
    checks.update(result.block_max_eig)
    nominal_margin = float(region.margin(np.linalg.eigvals(plant.A - plant.B @ result.K)).max())
    checks["nominal_region_margin"] = nominal_margin
    details = {}
    passed = blocks_hold(result.block_max_eig) and nominal_margin <= REGION_TOL
    checked = None
    if box is not None:
        checked = dense_box_check(plant, result.K, box, lambda eig: region.margin(eig).max(axis=1))
        checks["box_worst_region_margin"] = checked.worst
        details["worst_case"] = checked.as_dict("region_margin")
        if robust:
            passed = passed and checked.worst <= REGION_TOL
    notes = ("LMI blocks re-evaluated in numpy with the returned Q, W (largest eigenvalue: < 0 for strict "
             f"blocks, <= {LMI_TOL:g} for the H2 ones); "
             f"closed-loop poles checked against the region ({region.describe()}, margin <= {REGION_TOL:g}) at "
             "the nominal plant" + (f" and at {checked.described}" if checked is not None else ""))
    return Certificate("lmi", bool(passed), checks, LMI_TOL, notes), details


# -- design functions ----------------------------------------------------------------------------
def _vertices(plant: Plant, box, robust: bool) -> np.ndarray:
    if robust and box is None:
        raise ProblemError("robust = true needs an [uncertainty] box", key="robust")
    if robust:
        v = box.vertices()
        return plant.A_at(v[:, 0], v[:, 1])
    return np.asarray(plant.A)[None]


def disturbance_matrix(plant: Plant, where: str) -> np.ndarray:
    """B1: forces from the track on every unit ("track"), on the cars only ("car"), or on the engine."""
    n = plant.n_units
    units = {"track": range(n), "car": range(1, n), "engine": [0]}[where]
    cols = []
    for i in units:
        col = np.zeros(plant.n_states)
        col[2 * i + 1] = 1.0 / plant.masses[i]
        cols.append(col)
    return np.column_stack(cols)


def _to_design(spec, plant, box, result: LmiResult, region: Region, robust: bool, extra=None) -> Design:
    if result.status != "ok":
        return Design(name=spec.name, method=spec.method, plant=plant, status=result.status, solver=result.solver,
                      message=result.message, details=dict(extra or {}, region=region.describe()))
    cert, details = _certificate(result, plant, box, region, robust)
    details.update(extra or {}, region=region.describe())
    if spec.method == "lmi-region" and result.cost is not None:
        details["gain_bound"] = result.cost
    status = "ok"
    message = ""
    if not cert.passed:
        status = "failed"
        message = f"solver said {result.solver.status!r} but the numpy re-check failed"
    return Design(name=spec.name, method=spec.method, plant=plant, status=status, K=result.K, solver=result.solver,
                  certificate=cert, message=message, details=details)


def lmi_region(plant: Plant, spec, box=None) -> Design:
    """Poles of ``A - BK`` in the region, for the nominal plant or the whole box."""
    region = Region.from_spec(spec)
    problem = LmiProblem(_vertices(plant, box, spec.robust), np.asarray(plant.B), region, spec.objective,
                         modeler=spec.modeler)
    result = solve_lmi(problem)
    design = _to_design(spec, plant, box, result, region, spec.robust, {"robust": spec.robust})
    if design.status == "infeasible":
        design = _with_infeasibility(design, problem)
    return design


def _with_infeasibility(design: Design, problem: LmiProblem) -> Design:
    """How far from feasible: the smallest s with every region block <= s I (Q between the
    floor and 1e4 times it), reported relative to the floor."""
    import cvxpy as cp

    n, m = problem.B.shape
    Bs = problem.B / np.abs(problem.B).max()
    Q = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((m, n))
    s = cp.Variable()
    cons = [Q >> Q_FLOOR * np.eye(n), Q << 1e4 * Q_FLOOR * np.eye(n)]
    for A in problem.A_vertices:
        for block in region_blocks(A, Bs, Q, W, problem.region, cp.bmat).values():
            cons.append(block << s * np.eye(block.shape[0]))
    try:
        prob = cp.Problem(cp.Minimize(s), cons)
        prob.solve(solver=cp.CLARABEL)
        value = float(s.value) / Q_FLOOR if s.value is not None else None
    except cp.error.SolverError:
        value = None
    details = dict(design.details, infeasibility=value)
    message = design.message + (f"; smallest achievable largest LMI eigenvalue {value:.3g} (> 0: infeasible)"
                                if value is not None else "")
    return replace(design, K=None, certificate=None, message=message, details=details)


def _performance_problem(plant, spec, box, objective):
    from ..weights import lqr_weights

    Qx, R = lqr_weights(plant, spec)
    region = Region.from_spec(spec)
    B1 = disturbance_matrix(plant, spec.disturbance)
    return LmiProblem(_vertices(plant, box, spec.robust), np.asarray(plant.B), region, objective, B1, Qx, R), region


def h2(plant: Plant, spec, box=None) -> Design:
    """H2 (guaranteed-cost) state feedback, optionally with a pole region and robust over the box."""
    problem, region = _performance_problem(plant, spec, box, "h2")
    result = solve_lmi(problem, tol=1e-10)
    extra = {"robust": spec.robust}
    if result.status == "ok" and region.empty_spec and not spec.robust:
        # Pure nominal H2: the optimal gain is R^-1 B'P with P the multiplier of the
        # Lyapunov inequality, 1e3-1e4 times more accurate than the primal W Q^-1.
        K_dual = np.linalg.solve(problem.R, plant.B.T @ result.lyapunov_dual)
        extra["primal_dual_gain_difference"] = float(np.abs(K_dual - result.K).max() / np.abs(K_dual).max())
        result = replace(result, K=K_dual)
    design = _to_design(spec, plant, box, result, region, spec.robust, extra)
    if design.status != "ok":
        return design
    h2_cost = closed_loop_h2_squared(plant, design.K, problem.B1, problem.Qx, problem.R)
    cert = design.certificate
    checks = dict(cert.checks, h2_squared_numpy=h2_cost, h2_bound=result.cost)
    passed = cert.passed and h2_cost <= result.cost * (1 + 1e-6) + 1e-12
    cert = replace(cert, passed=bool(passed), checks=checks,
                   notes=cert.notes + "; the nominal H2 norm^2 from a numpy Lyapunov solve is <= the LMI bound")
    return replace(design, status="ok" if passed else "failed", certificate=cert,
                   details=dict(design.details, h2_cost=h2_cost, h2_bound=result.cost))


def hinf(plant: Plant, spec, box=None) -> Design:
    """H-infinity state feedback (bounded real lemma), optionally with a region, robust over the box."""
    problem, region = _performance_problem(plant, spec, box, "hinf")
    infimum = solve_lmi(problem)
    result = infimum
    if infimum.status == "ok":
        result = solve_lmi(replace(problem, gamma=HINF_RELAX * infimum.cost))
        if result.status != "ok":
            result = infimum
    design = _to_design(spec, plant, box, result, region, spec.robust, {"robust": spec.robust})
    if design.status != "ok":
        return design
    norm = closed_loop_hinf_norm(plant, design.K, problem.B1, problem.Qx, problem.R)
    cert = design.certificate
    checks = dict(cert.checks, hinf_norm_grid=norm, hinf_bound=result.cost)
    passed = cert.passed and norm <= result.cost * (1 + 1e-6)
    cert = replace(cert, passed=bool(passed), checks=checks,
                   notes=cert.notes + "; the nominal H-infinity norm on a refined frequency grid is <= the bound")
    return replace(design, status="ok" if passed else "failed", certificate=cert,
                   details=dict(design.details, hinf_bound=result.cost, hinf_norm=norm, hinf_infimum=infimum.cost))


# -- independent norms ---------------------------------------------------------------------------
def _performance_loop(plant, K, Qx, R):
    C1, D12 = _performance_matrices(Qx, R, plant.n_states, plant.n_inputs)
    return plant.A - plant.B @ K, C1 - D12 @ K


def closed_loop_h2_squared(plant: Plant, K, B1, Qx, R) -> float:
    """``||T_zw||_2^2 = trace(B1' P B1)``, ``Acl' P + P Acl + Ccl' Ccl = 0`` (numpy/scipy)."""
    from scipy.linalg import solve_continuous_lyapunov

    Acl, Ccl = _performance_loop(plant, K, Qx, R)
    P = solve_continuous_lyapunov(Acl.T, -Ccl.T @ Ccl)
    return float(np.trace(B1.T @ P @ B1))


def closed_loop_hinf_norm(plant: Plant, K, B1, Qx, R, n_grid: int = 4000) -> float:
    """``max_w sigma_max(Ccl (jw - Acl)^-1 B1)``: a log grid, then the best point refined."""
    from scipy.optimize import minimize_scalar

    from ...analysis.frequency import frequency_response

    Acl, Ccl = _performance_loop(plant, K, Qx, R)
    w = np.abs(np.linalg.eigvals(Acl))
    omega = np.concatenate([[0.0], np.logspace(np.log10(w.min()) - 3, np.log10(w.max()) + 3, n_grid)])
    sigma = lambda om: np.linalg.norm(frequency_response(Acl, B1, Ccl, np.atleast_1d(om)), ord=2, axis=(1, 2))
    values = sigma(omega)
    i = int(np.argmax(values))
    lo, hi = omega[max(i - 1, 0)], omega[min(i + 1, len(omega) - 1)]
    res = minimize_scalar(lambda om: -sigma(om)[0], bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    return float(max(values[i], -res.fun))


def lqr_by_h2_lmi(A, B, Qx, R):
    """LQR from the H2 LMI with ``B1 = I`` (nominal, no region): ``(K, SolverInfo, details)``.

    K is read from the multiplier of the Lyapunov inequality, which is the
    Riccati P (see :mod:`.lqr`); the primal ``W Q^-1`` is compared with it.
    Solved at gap tolerance 1e-10; if K is then further than 1e-8 from
    stationarity in the numpy Riccati check (an ill-conditioned P, cond > 1e4),
    solved once more at 1e-12, where Clarabel may say "optimal_inaccurate".
    If the check still fails (about 1 random plant in 400 of the test family:
    gain residual 4e-6), the interior-point answer is polished as OSQP polishes
    its own: Kleinman's Newton step (P from the closed-loop Lyapunov equation of
    K, then K = R^-1 B'P), at most ``POLISH_STEPS`` times; the steps taken and
    the unpolished residual are reported, and ``lqr`` keeps the answer only if
    it passes the check.
    """
    from ...analysis.riccati import lyapunov
    from .._riccati_check import riccati_certificate

    problem = LmiProblem(np.asarray(A)[None], np.asarray(B), Region(), "h2", np.eye(len(A)), Qx, R)
    for tol in (1e-10, 1e-12):
        result = solve_lmi(problem, tol=tol)
        if result.status != "ok":
            return None, result.solver, {"message": result.message}
        # P does not change under input scaling, so K = R^-1 B'P in the original units.
        K = np.linalg.solve(R, B.T @ result.lyapunov_dual)
        check = riccati_certificate(A, B, Qx, R, K)
        if check.passed and check.checks["gain_residual"] <= 1e-8:
            break
    primal_dual = float(np.abs(K - result.K).max() / max(np.abs(K).max(), 1e-300))
    unpolished = check.checks.get("gain_residual", float("nan"))
    steps = 0
    while not check.passed and steps < POLISH_STEPS and check.checks.get("spectral_abscissa", 1.0) < 0:
        Acl = A - B @ K
        K = np.linalg.solve(R, B.T @ lyapunov(Acl, Qx + K.T @ R @ K))
        check = riccati_certificate(A, B, Qx, R, K)
        steps += 1
    return K, result.solver, {"h2_cost": result.cost, "primal_dual_gain_difference": primal_dual,
                              "newton_polish_steps": steps, "unpolished_gain_residual": unpolished,
                              "lmi_max_eig": max(result.block_max_eig.values()), "solver_tolerance": tol}
