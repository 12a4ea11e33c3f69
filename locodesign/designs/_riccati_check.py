"""The numpy re-check of any LQR gain, shared by every LQR solver and the H2 LMI design."""

from __future__ import annotations

import numpy as np

from ..analysis.modal import matrix_modal_table
from ..analysis.riccati import lyapunov
from ..design import Certificate

RICCATI_TOL = 1e-6      # relative residuals of the ARE and of K = R^-1 B'P that the certificate accepts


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
