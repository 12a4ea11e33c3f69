"""LQR, built three independent ways that check each other.

Minimise ``int x'Qx + u'Ru dt`` with ``u = -K x``:

- ``solver = "riccati"``: the stabilising solution P of
  ``A'P + PA - P B R^-1 B'P + Q = 0`` (SLICOT sb02md, or scipy), ``K = R^-1 B'P``; from
  100 states first from the stable eigenvectors of the Hamiltonian, kept only when the
  certificate passes (0.8 of sb02md's time at 200 states), else sb02md;
- ``solver = "cvxpy"``: the H2 / LMI form of DESIGN.md (Boyd et al. 1994) with
  ``B1 = I``, solved by Clarabel.  Its primal gives ``K = W Q^-1``; the
  multiplier of the Lyapunov inequality is the Riccati ``P`` itself (the dual
  of the H2 SDP is the Riccati inequality), and ``K = R^-1 B'P`` read from it
  is about 10^4 times more accurate at the same solver tolerance, so that is
  the K returned; the primal-dual difference is reported;
- ``solver = "casadi"``: Newton's method on the Riccati equation with CasADi's
  exact Jacobians (Kleinman's iteration), from a stabilising start that uses
  no Riccati solver (Bass's method, see :mod:`.casadi`).

Weights come from the problem file: ``Q`` (diagonal list or full matrix),
``R``, and ``output_weights = {v1 = w, coupler_deflection = w}`` which adds
``w C_y' C_y`` for each named output.  Every solver's certificate is the
Riccati residual of its own K re-evaluated in numpy.
"""

from __future__ import annotations

import time

import numpy as np

from ...analysis.riccati import (EIGENVECTOR_SOLVER, EIGENVECTOR_STATES, RICCATI_SOLVER, riccati_by_eigenvectors,
                                 riccati_gain)
from .._riccati_check import kleinman_polish, riccati_certificate
from ...design import Design, SolverInfo
from ...model.plant import Plant
from ..weights import lqr_weights


def lqr(plant: Plant, spec, box=None) -> Design:
    """LQR state feedback by the solver the spec names."""
    Q, R = lqr_weights(plant, spec)
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    solve = {"riccati": _by_riccati, "cvxpy": _by_cvxpy, "casadi": _by_casadi}[spec.solver]
    try:
        K, solver, details = solve(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as e:
        return Design(name=spec.name, method=spec.method, plant=plant, status="failed",
                      solver=SolverInfo(spec.solver, "error"),
                      message=f"{type(e).__name__}: {e} (is every mode of (A, B) detectable through Q?)")
    if K is None:
        return Design(name=spec.name, method=spec.method, plant=plant, status="failed", solver=solver,
                      message=details.get("message", ""))
    cert = details.pop("certificate", None) or riccati_certificate(A, B, Q, R, K)
    K, cert, steps = kleinman_polish(A, B, Q, R, K, cert)
    if steps:   # said: the solver's own gain missed the check, the polished one is what is returned
        details = dict(details, newton_polish_steps=steps)
    status = "ok" if cert.passed else "failed"
    message = "" if cert.passed else "the returned gain fails the numpy Riccati re-check"
    return Design(name=spec.name, method=spec.method, plant=plant, status=status, K=K, solver=solver, certificate=cert,
                  message=message,
                  details=dict(details, Q=Q, R=R))


def _by_riccati(A, B, Q, R):
    start = time.perf_counter()
    if len(A) >= EIGENVECTOR_STATES:   # long trains: the eigenvector path, kept only if it certifies
        found = riccati_by_eigenvectors(A, B, Q, R)
        if found is not None:
            K, P, basis = found
            cert = riccati_certificate(A, B, Q, R, K, basis)
            if cert.passed:
                return K, SolverInfo(EIGENVECTOR_SOLVER, "solved", None, time.perf_counter() - start), \
                    {"P": P, "certificate": cert}
    K, P = riccati_gain(A, B, Q, R)
    return K, SolverInfo(RICCATI_SOLVER, "solved", None, time.perf_counter() - start), {"P": P}


def _by_cvxpy(A, B, Q, R):
    from ..lmi import lqr_by_h2_lmi

    return lqr_by_h2_lmi(A, B, Q, R)


def _by_casadi(A, B, Q, R):
    from .casadi import lqr_by_newton

    return lqr_by_newton(A, B, Q, R)
