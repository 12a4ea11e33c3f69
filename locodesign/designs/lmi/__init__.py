"""LMI state-feedback designs with CVXPY + Clarabel: pole regions, H2, H-infinity,
nominal or robust over the whole [uncertainty] box.  With [sensors] and no observer,
``h2`` and ``hinf`` are full-order output feedback instead (:mod:`.output`).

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
is well conditioned (B ~ 0.02 in newtons); from 10 states on the states are balanced by a
diagonal ``x = T x~`` (:func:`.solve.state_scaling`: positions in units of velocity / omega),
an exact change of coordinates undone on K, Q, W and the multipliers.  Every block
is built symmetric with ``cp.bmat``.  Trains of 5 units and more (10 states) are
solved by the interior-point method of :mod:`.ipm`, whose Schur complement uses the
sparsity of the chain; a region solve that neither converges nor proves
infeasibility is settled on the bounded problem (``Q <= 1e4 Q_FLOOR``): "infeasible"
with its measure, or the bounded design.

The certificate never trusts the solver's status: the same blocks are
re-evaluated in numpy with the returned (Q, W) (largest eigenvalue of each),
and the closed-loop poles are computed at every vertex and on a dense sample
of the box.  "optimal_inaccurate" is accepted only when that check passes.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ...design import Design
from ...errors import ProblemError
from ...model.plant import Plant
from ...model.region import Region
from .blocks import region_blocks
from .._box_check import load_plants
from .certificate import _certificate, closed_loop_h2_squared, closed_loop_hinf_norm
from .solve import (HINF_RELAX, IPM_STATES, Q_FLOOR, LmiProblem, LmiResult, infeasibility_direct,
                    solve_lmi)

__all__ = ["closed_loop_h2_squared", "closed_loop_hinf_norm", "disturbance_matrix", "h2", "hinf", "lmi_region",
           "lqr_by_h2_lmi", "LmiProblem", "solve_lmi"]


def _vertices(plant: Plant, box, robust: bool) -> np.ndarray:
    """The vertex matrices the LMIs are imposed at: ``A(mu, k)`` at the box's corners, for the
    nominal train and for each load scenario (:meth:`Box.load_scenarios`: A is affine in mu and
    k, so each train is guaranteed over the whole box; loads between the scenarios are not)."""
    if robust and box is None:
        raise ProblemError("robust = true needs an [uncertainty] box", key="robust")
    if not robust:
        return np.asarray(plant.A)[None]
    v = box.vertices()
    return np.concatenate([p.A_at(v[:, 0], v[:, 1]) for p in load_plants(plant, box)])



def disturbance_matrix(plant: Plant, where: str) -> np.ndarray:
    """B1: forces from the track on every unit ("track"), on the cars only ("car"), or on the engine."""
    n = plant.n_units
    units = {"track": range(n), "car": range(1, n), "engine": [0]}[where]
    return np.asarray(plant.force_input)[:, list(units)]


def _to_design(spec, plant, box, result: LmiResult, region: Region, robust: bool, extra=None) -> Design:
    if result.status != "ok":
        details = dict(extra or {}, region=region.describe())
        if result.infeasibility is not None:
            details["infeasibility"] = result.infeasibility
        return Design(name=spec.name, method=spec.method, plant=plant, status=result.status, solver=result.solver,
                      message=result.message, details=details)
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
    n, m = problem.B.shape
    if design.details.get("infeasibility") is not None:
        value = design.details["infeasibility"]          # measured already by the direct path
    elif n >= IPM_STATES:
        value = infeasibility_direct(problem)
    else:
        value = _infeasibility_cvxpy(problem)
    details = dict(design.details, infeasibility=value)
    message = design.message + (f"; smallest achievable largest LMI eigenvalue {value:.3g} (> 0: infeasible)"
                                if value is not None else "")
    return replace(design, K=None, certificate=None, message=message, details=details)


def _infeasibility_cvxpy(problem: LmiProblem):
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
        return float(s.value) / Q_FLOOR if s.value is not None else None
    except cp.error.SolverError:
        return None


def _performance_problem(plant, spec, box, objective):
    from ..weights import lqr_weights

    Qx, R = lqr_weights(plant, spec)
    region = Region.from_spec(spec)
    B1 = disturbance_matrix(plant, spec.disturbance)
    return LmiProblem(_vertices(plant, box, spec.robust), np.asarray(plant.B), region, objective, B1, Qx, R), region


def _output_feedback(plant, spec) -> bool:
    """With [sensors] and no observer, h2 and hinf are full-order output feedback (:mod:`.output`)."""
    return getattr(plant, "sensors", None) is not None and getattr(spec, "observer", None) is None


def h2(plant: Plant, spec, box=None) -> Design:
    """H2 (guaranteed-cost) state feedback, optionally with a pole region and robust over the box;
    with ``plant.sensors`` and no observer, full-order output feedback (:func:`.output.output_feedback`)."""
    if _output_feedback(plant, spec):
        from .output import output_feedback

        return output_feedback(plant, spec, "h2")
    problem, region = _performance_problem(plant, spec, box, "h2")
    result = solve_lmi(problem, tol=1e-10)
    extra = {"robust": spec.robust}
    if result.status == "ok" and region.empty_spec and not spec.robust and result.lyapunov_dual is not None:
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
    """H-infinity state feedback (bounded real lemma), optionally with a region, robust over the box;
    with ``plant.sensors`` and no observer, full-order output feedback (:func:`.output.output_feedback`)."""
    if _output_feedback(plant, spec):
        from .output import output_feedback

        return output_feedback(plant, spec, "hinf")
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
    from .._riccati_check import kleinman_polish, riccati_certificate

    problem = LmiProblem(np.asarray(A)[None], np.asarray(B), Region(), "h2", np.eye(len(A)), Qx, R, backend="cvxpy")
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
    K, check, steps = kleinman_polish(A, B, Qx, R, K, check)
    return K, result.solver, {"h2_cost": result.cost, "primal_dual_gain_difference": primal_dual,
                              "newton_polish_steps": steps, "unpolished_gain_residual": unpolished,
                              "lmi_max_eig": max(result.block_max_eig.values()), "solver_tolerance": tol}
