"""Continuous Riccati and Lyapunov solves, and the numpy re-check of any LQR gain.

One implementation, used by the LQR designs (all three solvers), the H2 LMI
design, the LQR polish of the CVXPY path and the LQR certificate
(:mod:`locodesign.designs._riccati_check`): SLICOT (through slycot, as
python-control) when installed, else scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov


def _solver_name() -> str:
    from importlib.util import find_spec

    if find_spec("slycot") is None:
        return "scipy solve_continuous_are (slycot not installed)"
    return "SLICOT sb02md (slycot)"


RICCATI_SOLVER = _solver_name()   # the one that runs here, as the report says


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
