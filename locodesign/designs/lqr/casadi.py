"""LQR by CasADi: Newton's method on the Riccati equation, Jacobians by automatic differentiation.

The unknowns are the ``n(n+1)/2`` entries of the symmetric P, and the
equations are ``A'P + PA - P B R^-1 B'P + Q = 0``; CasADi's ``rootfinder``
(plugin ``newton``) differentiates them exactly.  Started from a P whose gain
stabilises the plant, Newton's method on this equation *is* Kleinman's
iteration (IEEE TAC 1968), which converges monotonically and quadratically to
the stabilising solution, so the start decides the branch, not luck.

The start uses no Riccati solver: Bass's gain ``K0 = B' Z^-1`` with
``(A + b I) Z + Z (A + b I)' = 2 B B'`` stabilises ``A - B K0`` (all poles left
of ``-b``), and P0 is the cost of K0 from a Lyapunov equation.  The inputs
are scaled by ``1/max|B|``, P by its starting size and the residual by Q, so
the tolerance means the same for a 1 kg and a 10 t train (150 random trains
with masses 10 kg - 10 t: K within 2e-11 of scipy's).

(Minimising ``trace P(K)`` over K with IPOPT was tried first: on stiff random
plants IPOPT's first Newton step leaves the stabilising set, where the cost is
unbounded below, and it diverged on a quarter of them.)
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from ...design import SolverInfo

MAX_STATES = 60


def bass_gain(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A stabilising gain without Riccati (Bass 1961): poles of ``A - BK`` left of ``-b``."""
    lam = np.linalg.eigvals(A)
    b = max(0.0, float(-lam.real.min())) + 0.1 * max(1e-3, float(np.abs(lam).max()))
    Z = solve_continuous_lyapunov(A + b * np.eye(len(A)), 2 * B @ B.T)
    return B.T @ np.linalg.inv(0.5 * (Z + Z.T))


def lqr_by_newton(A, B, Q, R):
    """``(K, SolverInfo, details)``; K is None when Newton does not converge."""
    import casadi as ca

    n, m = B.shape
    if n > MAX_STATES:
        raise ValueError(f"the CasADi LQR is for plants with n <= {MAX_STATES} states; this one has n = {n}")
    start = time.perf_counter()
    scale = 1.0 / np.abs(B).max()
    Bs, Rs = B * scale, R * scale**2
    K0 = bass_gain(A, Bs)
    P0 = solve_continuous_lyapunov((A - Bs @ K0).T, -(Q + K0.T @ Rs @ K0))
    p_scale = float(np.abs(P0).max())

    upper = np.triu_indices(n)
    x = ca.SX.sym("p", len(upper[0]))
    P = ca.SX.zeros(n, n)
    for idx, (i, j) in enumerate(zip(*upper)):
        P[i, j] = x[idx] * p_scale
        P[j, i] = x[idx] * p_scale
    G = ca.DM(Bs @ np.linalg.solve(Rs, Bs.T))
    Ad = ca.DM(A)
    # Residual relative to the data (Q), unknowns relative to the start's size.
    residual = (Ad.T @ P + P @ Ad - P @ G @ P + ca.DM(Q)) / max(float(np.abs(Q).max()), 1e-300)
    equations = ca.vertcat(*[residual[i, j] for i, j in zip(*upper)])
    # Full Newton steps (no line search): that is Kleinman's iteration, monotone from a
    # stabilising start; a residual line search stalls it on stiff trains.
    solver = ca.rootfinder("are", "newton", {"x": x, "g": equations},
                           {"abstol": 1e-12, "abstolStep": 1e-12, "max_iter": 100, "error_on_fail": False,
                            "line_search": False})
    build = time.perf_counter() - start
    t0 = time.perf_counter()
    sol = solver(x0=ca.DM((0.5 * (P0 + P0.T))[upper] / p_scale))
    solve_time = time.perf_counter() - t0
    stats = solver.stats()
    info = SolverInfo("CasADi rootfinder (newton)", str(stats.get("return_status", "")),
                      stats.get("iter_count"), solve_time, build)
    if not stats.get("success", False):
        return None, info, {"message": f"Newton: {stats.get('return_status')}"}
    values = np.array(sol["x"]).ravel() * p_scale
    Pn = np.zeros((n, n))
    Pn[upper] = values
    Pn = Pn + np.triu(Pn, 1).T
    # P does not change under input scaling: K = R^-1 B' P in the original units.
    return np.linalg.solve(R, B.T @ Pn), info, {"P": Pn}
