"""LQR, built three independent ways that check each other.

Minimise ``int x'Qx + u'Ru dt`` with ``u = -K x``:

- ``solver = "riccati"``: the stabilising solution P of
  ``A'P + PA - P B R^-1 B'P + Q = 0`` (scipy), ``K = R^-1 B'P``;
- ``solver = "cvxpy"``: the H2 / LMI form of DESIGN.md (Boyd et al. 1994) with
  ``B1 = I``, solved by Clarabel.  Its primal gives ``K = W Q^-1``; the
  multiplier of the Lyapunov inequality is the Riccati ``P`` itself (the dual
  of the H2 SDP is the Riccati inequality), and ``K = R^-1 B'P`` read from it
  is about 10^4 times more accurate at the same solver tolerance, so that is
  the K returned; the primal-dual difference is reported;
- ``solver = "casadi"``: Newton's method on the Riccati equation with CasADi's
  exact Jacobians (Kleinman's iteration), from a stabilising start that uses
  no Riccati solver (Bass's method, see :mod:`.lqr_casadi`).

Weights come from the problem file: ``Q`` (diagonal list or full matrix),
``R``, and ``output_weights = {v1 = w, coupler_deflection = w}`` which adds
``w C_y' C_y`` for each named output.  Every solver's certificate is the
Riccati residual of its own K re-evaluated in numpy.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov

from ...design import Certificate, Design, SolverInfo
from ...analysis.modal import matrix_modal_table
from ...model.plant import Plant
from ...problem import weight_matrix

RICCATI_TOL = 1e-8
RICCATI_SOLVER = "SLICOT sb02md (slycot), else scipy"


def lqr_weights(plant: Plant, spec) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, R)`` from a spec's ``Q``, ``R`` and ``output_weights``."""
    n, m = plant.n_states, plant.n_inputs
    Q = np.eye(n) if spec.Q is None and not getattr(spec, "output_weights", None) else np.zeros((n, n))
    if spec.Q is not None:
        Q = weight_matrix(spec.Q, n, "Q", positive=False)
    for output, w in (getattr(spec, "output_weights", None) or {}).items():
        C = plant.output_matrix(output)
        Q = Q + w * C.T @ C
    return Q, weight_matrix(spec.R, m, "R", positive=True)


def riccati_gain(A, B, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """``(K, P)`` of continuous-time LQR from the stabilising ARE solution.

    SLICOT's ``sb02md`` (Schur method, as python-control uses) when slycot is
    installed -- 3 to 7 times faster than scipy's ``solve_continuous_are`` here --
    else scipy.
    """
    try:
        from slycot import sb02md, sb02mt
    except ImportError:
        P = solve_continuous_are(A, B, Q, R)
    else:
        n, m = B.shape
        *_, G = sb02mt(n, m, np.array(B, dtype=float), np.array(R, dtype=float))
        P = sb02md(n, np.array(A, dtype=float), G, np.array(Q, dtype=float), "C", sort="S")[0]
    P = 0.5 * (P + P.T)
    return np.linalg.solve(R, B.T @ P), P


def lyapunov(A, Q) -> np.ndarray:
    """X with ``A'X + XA + Q = 0`` (SLICOT ``sb03md`` when available, else scipy)."""
    try:
        from slycot import sb03md57
    except ImportError:
        X = solve_continuous_lyapunov(A.T, -Q)
    else:
        n = len(A)
        # SB03MD with trana = "T" solves op(M)' X + X op(M) = C with op(M) = M': pass M = A'.
        X = sb03md57(np.array(A, dtype=float).T.copy(), np.eye(n), -np.array(Q, dtype=float), "C", "X", "N", "T")[2]
    return 0.5 * (X + X.T)


def riccati_certificate(A, B, Q, R, K) -> Certificate:
    """Re-check any K against LQR optimality, in numpy.

    P is recomputed from K alone (closed-loop Lyapunov equation), then
    ``K - R^-1 B'P`` (stationarity) and the ARE residual are measured,
    relative to ``|K|`` and ``|Q| + |P B R^-1 B' P|``.
    """
    Acl = A - B @ K
    table = matrix_modal_table(Acl)
    sa = table.spectral_abscissa
    if not sa < 0 or table.rigid_body_modes:
        return Certificate("riccati", False, {"spectral_abscissa": sa}, RICCATI_TOL,
                           "closed loop not asymptotically stable: K is not the stabilising LQR gain")
    P = lyapunov(Acl, Q + K.T @ R @ K)
    gain_residual = np.linalg.norm(K - np.linalg.solve(R, B.T @ P)) / max(np.linalg.norm(K), 1e-300)
    quad = P @ B @ np.linalg.solve(R, B.T @ P)
    are = A.T @ P + P @ A - quad + Q
    are_residual = np.linalg.norm(are) / max(np.linalg.norm(Q) + np.linalg.norm(quad), 1e-300)
    passed = gain_residual <= 1e-6 and are_residual <= 1e-6
    return Certificate("riccati", bool(passed), {"riccati_residual": float(are_residual),
                                                 "gain_residual": float(gain_residual), "spectral_abscissa": sa},
                       1e-6, "P from the closed-loop Lyapunov equation of K; residuals of the ARE and of "
                       "K = R^-1 B'P, relative")


def lqr(plant: Plant, spec, box=None) -> Design:
    """LQR state feedback by the solver the spec names."""
    Q, R = lqr_weights(plant, spec)
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    solve = {"riccati": _by_riccati, "cvxpy": _by_cvxpy, "casadi": _by_casadi}[spec.solver]
    try:
        K, solver, details = solve(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as e:
        return Design(spec.name, spec.method, plant, "failed", None, SolverInfo(spec.solver, "error"),
                      message=f"{type(e).__name__}: {e} (is every mode of (A, B) detectable through Q?)")
    if K is None:
        return Design(spec.name, spec.method, plant, "failed", None, solver, message=details.get("message", ""))
    cert = riccati_certificate(A, B, Q, R, K)
    status = "ok" if cert.passed else "failed"
    message = "" if cert.passed else "the returned gain fails the numpy Riccati re-check"
    return Design(spec.name, spec.method, plant, status, K, solver, cert, message,
                  details=dict(details, Q=Q, R=R))


def _by_riccati(A, B, Q, R):
    start = time.perf_counter()
    K, P = riccati_gain(A, B, Q, R)
    return K, SolverInfo(RICCATI_SOLVER, "solved", None, time.perf_counter() - start), {"P": P}


def _by_cvxpy(A, B, Q, R):
    from ..lmi import lqr_by_h2_lmi

    return lqr_by_h2_lmi(A, B, Q, R)


def _by_casadi(A, B, Q, R):
    from .casadi import lqr_by_newton

    return lqr_by_newton(A, B, Q, R)
