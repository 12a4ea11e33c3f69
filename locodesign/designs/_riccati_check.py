"""The numpy re-check of any LQR gain, shared by every LQR solver and the H2 LMI design."""

from __future__ import annotations

import numpy as np

from ..analysis.modal import matrix_modal_table
from ..analysis.riccati import lyapunov, lyapunov_in_basis
from ..design import Certificate

RICCATI_TOL = 1e-6      # relative residuals of the ARE and of K = R^-1 B'P that the certificate accepts
POLISH_STEPS = 3        # Kleinman steps that may polish a gain that fails the check (quadratic convergence)


def riccati_certificate(A, B, Q, R, K, basis=None) -> Certificate:
    """Re-check any K against LQR optimality, in numpy.

    P is recomputed from K alone (closed-loop Lyapunov equation), then
    ``K - R^-1 B'P`` (stationarity) and the ARE residual are measured,
    relative to ``|K|`` and ``|Q| + |P B R^-1 B' P|``.  ``A - BK`` is stable by
    Lyapunov's theorem when P > 0 and ``Q + K'RK - |E|_F I > 0`` (both by Cholesky; E the
    residual of the Lyapunov equation): two O(n^3 / 3) factorisations instead of the
    closed-loop eigenvalues (25 ms at 200 states), which are computed only when that
    proof fails (a singular Q, an unstable loop).  ``basis``, the closed loop's eigenvectors from
    :func:`~locodesign.analysis.riccati.riccati_by_eigenvectors`, makes the Lyapunov solve
    cheap; its X is kept only with the residual of a backward-stable solve, else Schur's.
    """
    Acl = A - B @ K
    W = Q + K.T @ R @ K
    try:
        P = _lyapunov_by_basis(Acl, W, basis) if basis is not None else None
        P = lyapunov(Acl, W) if P is None else P
        proof = _lyapunov_stability(Acl, P, W) if np.all(np.isfinite(P)) else None
    except (np.linalg.LinAlgError, ValueError, ArithmeticError):
        P, proof = None, None
    if proof is None:
        table = matrix_modal_table(Acl)
        sa = table.spectral_abscissa
        if not sa < 0 or table.rigid_body_modes or P is None:
            return Certificate("riccati", False, {"spectral_abscissa": sa}, RICCATI_TOL,
                               "closed loop not asymptotically stable: K is not the stabilising LQR gain")
        checks, how = {"spectral_abscissa": sa}, "A - BK stable by its eigenvalues"
    else:
        checks, how = {"lyapunov_residual": proof}, "A - BK stable by Lyapunov (P > 0, Q + K'RK - |E|_F I > 0)"
    gain_residual = np.linalg.norm(K - np.linalg.solve(R, B.T @ P)) / max(np.linalg.norm(K), 1e-300)
    quad = P @ B @ np.linalg.solve(R, B.T @ P)
    are = A.T @ P + P @ A - quad + Q
    are_residual = np.linalg.norm(are) / max(np.linalg.norm(Q) + np.linalg.norm(quad), 1e-300)
    passed = gain_residual <= RICCATI_TOL and are_residual <= RICCATI_TOL
    return Certificate("riccati", bool(passed), dict(checks, riccati_residual=float(are_residual),
                                                     gain_residual=float(gain_residual)), RICCATI_TOL,
                       f"P from the closed-loop Lyapunov equation of K, {how}; residuals of the ARE and of "
                       f"K = R^-1 B'P, relative, each <= {RICCATI_TOL:g}")


BACKWARD_TOL = 1e-13     # a Lyapunov solution counts when its residual is this small, relative


def _lyapunov_by_basis(Acl, W, basis, refinements: int = 2):
    """X of ``Acl'X + X Acl + W = 0`` in the eigenvector basis, refined against the residual
    (each step solves for the correction in the same basis); None unless the residual ends at
    ``BACKWARD_TOL`` of ``|W| + 2 |Acl| |X|`` -- what a backward-stable solver leaves."""
    X = lyapunov_in_basis(basis, W)
    for step in range(refinements + 1):
        E = Acl.T @ X + X @ Acl + W
        if np.linalg.norm(E) <= BACKWARD_TOL * (np.linalg.norm(W) + 2 * np.linalg.norm(Acl) * np.linalg.norm(X)):
            return X
        if step < refinements:
            X = X + lyapunov_in_basis(basis, E)
    return None


def _lyapunov_stability(Acl, P, W) -> float | None:
    """``|E|_F`` when P > 0 and ``W - |E|_F I > 0``, E = ``Acl'P + P Acl + W``: then
    ``Acl'P + P Acl = -W + E < 0`` and Acl is Hurwitz.  None when either Cholesky fails (with
    a margin of a few eps: a factorisation that only just succeeds proves nothing)."""
    E = Acl.T @ P + P @ Acl + W
    slack = 16 * len(W) * np.finfo(float).eps
    shift = float(np.linalg.norm(E)) + slack * float(np.linalg.norm(W))
    try:
        np.linalg.cholesky(P - slack * float(np.linalg.norm(P)) * np.eye(len(P)))
        np.linalg.cholesky(W - shift * np.eye(len(W)))
    except np.linalg.LinAlgError:
        return None
    return shift


def is_stabilising(check: Certificate) -> bool:
    """Whether a Riccati certificate found ``A - BK`` Hurwitz (by Lyapunov or by eigenvalues)."""
    return "lyapunov_residual" in check.checks or check.checks.get("spectral_abscissa", 1.0) < 0


def kleinman_polish(A, B, Q, R, K, check: Certificate) -> tuple[np.ndarray, Certificate, int]:
    """Polish a stabilising K that fails :func:`riccati_certificate` by Kleinman's Newton step
    (P from the closed-loop Lyapunov equation of K, then K = R^-1 B'P), at most ``POLISH_STEPS``
    times, while the gain residual falls: ``(K, its certificate, steps taken)``.

    A solver's gain can miss 1e-6 where the Riccati solution is ill-conditioned (a 14-unit
    freight train with Q = I, R = 1: Schur's gain residual 1.7e-4); one step from it reaches 4e-9.
    """
    steps = 0
    while not check.passed and steps < POLISH_STEPS and is_stabilising(check):
        Acl = A - B @ K
        K_new = np.linalg.solve(R, B.T @ lyapunov(Acl, Q + K.T @ R @ K))
        new = riccati_certificate(A, B, Q, R, K_new)
        if not new.checks.get("gain_residual", np.inf) < check.checks.get("gain_residual", np.inf):
            break
        K, check, steps = K_new, new, steps + 1
    return K, check, steps
