"""Continuous Riccati and Lyapunov solves, and the numpy re-check of any LQR gain.

One implementation, used by the LQR designs (all three solvers), the H2 LMI
design and the LQR polish of the CVXPY path: SLICOT (through slycot, as
python-control) when installed, else scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov

from ..design import Certificate
from .modal import matrix_modal_table

RICCATI_TOL = 1e-6      # relative residuals of the ARE and of K = R^-1 B'P that the certificate accepts
RICCATI_SOLVER = "SLICOT sb02md (slycot), else scipy"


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
    passed = gain_residual <= RICCATI_TOL and are_residual <= RICCATI_TOL
    return Certificate("riccati", bool(passed), {"riccati_residual": float(are_residual),
                                                 "gain_residual": float(gain_residual), "spectral_abscissa": sa},
                       RICCATI_TOL, "P from the closed-loop Lyapunov equation of K; residuals of the ARE and of "
                       f"K = R^-1 B'P, relative, each <= {RICCATI_TOL:g}")
